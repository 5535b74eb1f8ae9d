"""The forward contract every klane network keeps: which batch keys an input kind needs (checked; numpy arrays and
one unbatched frame are accepted, see ``as_batch``), and the output dict in label orientation. Shared by LaneNet
and its fused copy (models/fuse.py)."""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

INPUT_KEYS = {"proj": ("proj",), "pillars": ("pillars", "pillar_indices")}


_EXPECTED = {  # what one frame and a batch of each input look like, for messages
    "proj": "{'proj': (3, S, S) or (B, 3, S, S) float}, e.g. klane.bev.project(points)",
    "pillars": "{'pillars': (P, 32, 7) or (B, P, 32, 7) float, 'pillar_indices': (P, 3) or (B, P, 3) int}, e.g. "
    "dict(zip(('pillars', 'pillar_indices'), klane.bev.pillarize(points)))",
}
_FRAME_DIMS = {"proj": 3, "pillars": 3, "pillar_indices": 2}  # the number of dimensions of one unbatched frame


def as_batch(batch: dict, input_kind: str, grid_size: int, like: Tensor | None = None) -> dict:
    """``batch`` as the network takes it: numpy arrays become tensors (float inputs in ``like``'s dtype, indices
    int64, on ``like``'s device), one unbatched frame gets a batch axis of 1, and the shapes are checked.

    Args:
        batch: {"proj": ...} or {"pillars": ..., "pillar_indices": ...}: tensors or numpy arrays, one frame or a batch.
        input_kind: "proj" or "pillars".
        grid_size: the network's grid side G (the projection image is 8G x 8G).
        like: a parameter of the network (its device and float dtype); None keeps numpy arrays on the CPU as
            float32.

    Raises:
        TypeError: ``batch`` is not a dict (the message says what the network takes).
        KeyError, ValueError: a missing input, or one of the wrong shape (one line saying what is expected).
    """
    _check_keys(batch, input_kind)
    keys = INPUT_KEYS[input_kind]
    values = {key: _as_tensor(key, batch[key], like) for key in keys}
    given = {key: tuple(value.shape) for key, value in values.items()}  # messages name the shapes as given
    if all(values[key].dim() == _FRAME_DIMS[key] for key in keys):  # one frame: a batch of one
        values = {key: value.unsqueeze(0) for key, value in values.items()}
    check_batch(values, input_kind, grid_size, given)
    return {**batch, **values}


def _check_keys(batch, input_kind: str) -> None:
    if not isinstance(batch, dict):
        raise TypeError(f"a {input_kind} network takes a dict {_EXPECTED[input_kind]}; got {type(batch).__name__}")
    for key in INPUT_KEYS[input_kind]:
        if key not in batch:
            raise KeyError(f"{input_kind} model needs batch[{key!r}]; batch has {sorted(batch)}")


def _as_tensor(key: str, value, like: Tensor | None) -> Tensor:
    if isinstance(value, Tensor):
        return value
    if not isinstance(value, np.ndarray):
        raise TypeError(f"batch[{key!r}] is a {type(value).__name__}; expected a torch tensor or a numpy array")
    if key == "pillar_indices":
        dtype = torch.int64
    else:
        dtype = like.dtype if like is not None and like.is_floating_point() else torch.float32
    return torch.as_tensor(value).to(device=like.device if like is not None else "cpu", dtype=dtype)


def check_batch(batch: dict, input_kind: str, grid_size: int, given: dict | None = None) -> None:
    """Raise KeyError/ValueError when ``batch`` lacks the inputs of ``input_kind`` or has the wrong shapes
    (``given``: the shapes to name in the message, when ``batch`` is a reshaped copy of the caller's)."""
    _check_keys(batch, input_kind)
    given = given or {key: tuple(batch[key].shape) for key in INPUT_KEYS[input_kind]}
    if input_kind == "proj":
        shape = tuple(batch["proj"].shape)
        side = 8 * grid_size
        if len(shape) != 4 or shape[1:] != (3, side, side):
            raise ValueError(
                f"batch['proj'] has shape {given['proj']}, expected (3, {side}, {side}) for one frame or "
                f"(B, 3, {side}, {side})"
            )
    else:
        ps, ids = tuple(batch["pillars"].shape), tuple(batch["pillar_indices"].shape)
        if len(ps) != 4 or ps[-1] != 7 or len(ids) != 3 or ids[-1] != 3 or ids[:2] != ps[:2]:
            raise ValueError(
                f"batch['pillars'] {given['pillars']} / batch['pillar_indices'] "
                f"{given['pillar_indices']}, expected (P, M, 7) / (P, 3) for one frame or "
                "(B, P, M, 7) / (B, P, 3)"
            )


def to_label_orientation(conf_logit: Tensor, cls_logits: Tensor) -> dict[str, Tensor]:
    """Projection-orientation logits (B, 1, G, G), (B, K, G, G) -> the public output dict in label orientation."""
    conf = torch.sigmoid(conf_logit[:, 0].flip(-2, -1))  # (B, G, G)
    return {"conf": conf, "cls_logits": cls_logits.flip(-2, -1)}
