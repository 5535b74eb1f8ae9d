"""Losses (docs/networks.md).

- ``lane_loss``, the grid-segmentation head's: soft dice on the confidence over the whole batch plus cross-entropy
  over the 7 classes at every cell (background = class 6).
- ``row_loss``, the row-wise head's (published ``RowSharNotReducRef.loss``): per lane and stage, cross-entropy of
  [lane, no lane] over every row plus cross-entropy of the lane's column in the rows where it exists.
- ``loss_for(model_or_name)``: the loss of any network, so the trainer calls one function for every head.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from klane.config.model import is_rowref
from klane.constants import BACKGROUND, NUM_CLASSES, NUM_LANES
from klane.models.heads.row_ref import RowRefHead


def as_label_batch(label, device: torch.device | str | None = None) -> Tensor:
    """A K-Lane label as the losses take it: a tensor (a numpy array is converted) of shape (B, G, G + 6); one
    frame's (G, G + 6) label gets a batch axis of 1 (as a network's output does for one unbatched frame)."""
    if isinstance(label, np.ndarray):
        label = torch.from_numpy(np.ascontiguousarray(label))
    if not isinstance(label, Tensor):
        raise TypeError(f"label is a {type(label).__name__}; expected a (B, G, G + 6) or (G, G + 6) tensor or array")
    if label.dim() == 2:
        label = label.unsqueeze(0)
    return label if device is None else label.to(device)


def targets_from_label(label, grid_cols: int = 144, device: torch.device | None = None) -> tuple[Tensor, Tensor]:
    """(B, G, G + 6) uint8 label (label orientation; 0..5 lane ids, 255 background; a numpy array or one frame's
    (G, G + 6) label is taken too) -> (conf target (B, G, G) float 0/1, class target (B, G, G) int64 with
    background = 6), on ``device`` (default: the label's).

    The ids are checked where the label is on the CPU (the trainer passes the loader's host labels), before it
    moves: no device-to-host sync in a training step. A label already on a GPU is not checked."""
    label = as_label_batch(label)
    if label.dim() != 3 or label.shape[-1] < grid_cols:
        raise ValueError(f"label has shape {tuple(label.shape)}, expected (B, {grid_cols}, {grid_cols + NUM_LANES})")
    grid = label[..., :grid_cols]  # (B, G, G)
    if grid.device.type == "cpu":
        ids = grid.long()
        bad = (ids != BACKGROUND) & ((ids < 0) | (ids >= NUM_LANES))
        if bool(bad.any()):
            raise ValueError(
                f"label holds values outside 0..{NUM_LANES - 1} and {BACKGROUND}: {ids[bad].unique().tolist()}"
            )
    grid = grid.to(device if device is not None else grid.device, non_blocking=True).long()  # moved as given (uint8)
    background = grid == BACKGROUND
    cls_target = torch.where(background, torch.full_like(grid, NUM_CLASSES - 1), grid)
    return (~background).to(torch.float32), cls_target


def soft_dice(prob: Tensor, target: Tensor, eps: float = 1e-6) -> Tensor:
    """1 - 2 sum(p y) / (sum(p^2) + sum(y^2) + eps), summed over the whole batch."""
    return 1.0 - 2.0 * (prob * target).sum() / ((prob * prob).sum() + (target * target).sum() + eps)


def lane_loss(out: dict[str, Tensor], label: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
    """Total loss = dice(conf) + CE(cls_logits).

    Args:
        out: model output, "conf" (B, G, G) probability and "cls_logits" (B, 7, G, G), label orientation.
        label: (B, G, G + 6) uint8 K-Lane labels (the first G columns are the grid); a numpy array, or one frame's
            (G, G + 6) label for an output with B = 1, is taken too.

    Returns:
        (total, {"dice": dice, "ce": ce}) scalar tensors.
    """
    conf, logits = out["conf"], out["cls_logits"]
    conf_t, cls_t = targets_from_label(label, conf.shape[-1], conf.device)
    if conf_t.shape != conf.shape:
        raise ValueError(f"label grid {tuple(conf_t.shape)} does not match the output {tuple(conf.shape)}")
    dice = soft_dice(conf.float(), conf_t)
    ce = F.cross_entropy(logits.float(), cls_t)
    return dice + ce, {"dice": dice.detach(), "ce": ce.detach()}


def row_targets(
    label: Tensor, grid_cols: int, num_lanes: int = NUM_LANES, device: torch.device | None = None
) -> tuple[Tensor, Tensor, Tensor]:
    """(B, G, G + 6) uint8 label (label orientation) -> per lane and row, as the published loss builds them:
    (lane_row (B, K, G) bool: exactly one cell of lane i in row r; empty_row (B, K, G) bool: none;
    column (B, K, G) int64: that cell's column where lane_row). Rows holding two or more cells of a lane are
    neither: the published one-hot ``ret_exist == 1`` / ``== 0`` leaves them out of both loss terms."""
    _, cls_t = targets_from_label(label, grid_cols, device)  # validates the ids (on the host)
    lanes = torch.arange(num_lanes, device=cls_t.device).view(1, -1, 1, 1)
    onehot = cls_t.unsqueeze(1) == lanes  # (B, K, G, G); background (class 6) matches no lane
    count = onehot.sum(-1)  # (B, K, G) cells of lane i in row r
    return count == 1, count == 0, onehot.to(torch.uint8).argmax(-1)


def row_loss(
    out: dict[str, Tensor], label: Tensor, lambda_cls: float = 1.0, eps: float = 1e-12
) -> tuple[Tensor, dict[str, Tensor]]:
    """The published row loss, both stages: total = ext + cls + ext2 + cls2, where per stage
    ext = -sum over lanes, frames and rows of log(P(target) + eps), divided by K * G (not by the batch size, as
    published), and cls = lambda_cls * -sum of log(P(column) + eps) over the rows where the lane has exactly one
    cell, divided by the number of such rows (0 when there is none; the published code divides by zero there and
    its trainer skips the step).

    Args:
        out: RowRefNet output (label orientation): "row_ext_logits" (B, K, G, 2), "row_cls_logits" (B, K, G, G)
            and the same with the "stage1_" prefix.
        label: (B, G, G + 6) uint8 K-Lane labels (or as ``lane_loss`` takes them).
    """
    logits = out["row_cls_logits"]
    k, g = logits.shape[1], logits.shape[-1]
    lane_row, empty_row, column = row_targets(label, g, k, logits.device)
    rows = lane_row.sum()
    parts = {}
    for name, prefix in (("", "stage1_"), ("2", "")):
        ext_p = out[prefix + "row_ext_logits"].float().softmax(-1)  # (B, K, G, 2)
        cls_p = out[prefix + "row_cls_logits"].float().softmax(-1)  # (B, K, G, G)
        ext_nll = -(lane_row * torch.log(ext_p[..., 0] + eps) + empty_row * torch.log(ext_p[..., 1] + eps))
        col_p = cls_p.gather(-1, column.unsqueeze(-1))[..., 0]  # (B, K, G) P(labelled column)
        cls_nll = -(lane_row * torch.log(col_p + eps)).sum()
        parts["ext" + name] = ext_nll.sum() / (k * g)
        parts["cls" + name] = lambda_cls * cls_nll / rows.clamp(min=1)
    total = parts["ext"] + parts["cls"] + parts["ext2"] + parts["cls2"]
    return total, {key: value.detach() for key, value in parts.items()}


LossFn = Callable[[dict[str, Tensor], Tensor], tuple[Tensor, dict[str, Tensor]]]
LOSSES: dict[str, LossFn] = {"grid": lane_loss, "row": row_loss}  # by head kind (``head_kind``)


def head_kind(model_or_name: nn.Module | str) -> str:
    """ "row" for a row-wise head (a ``-rowref`` name or a model with a RowRefHead), else "grid"."""
    if isinstance(model_or_name, str):
        return "row" if is_rowref(model_or_name) else "grid"
    model = model_or_name
    for attr in ("module", "_orig_mod"):  # DistributedDataParallel, torch.compile wrappers
        model = getattr(model, attr, model)
    return "row" if isinstance(getattr(model, "head", None), RowRefHead) else "grid"


def loss_for(model_or_name: nn.Module | str) -> LossFn:
    """The training loss of a network (a model, possibly wrapped, or a model name): ``loss(out, label) ->
    (total, parts)``. Grid-seg networks (and out-of-tree models) get ``lane_loss``, row-wise ones ``row_loss``."""
    return LOSSES[head_kind(model_or_name)]
