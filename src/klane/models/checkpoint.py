"""klane checkpoints: a torch.save dict {"format": "klane-ckpt-1", "model": state_dict, "config": {...,
"model": {"name", "overrides"}}, "epoch": int, ...}, written atomically (temp file + rename)."""

from __future__ import annotations

import io
import os
from pathlib import Path

import torch
from torch import nn

from klane.io.atomic import atomic_write_bytes

CKPT_FORMAT = "klane-ckpt-1"


def save_checkpoint(
    path: str | os.PathLike,
    model: nn.Module,
    config: dict | None = None,
    epoch: int = 0,
    overwrite: bool = False,
    **extra,
) -> Path:
    """Write ``model``'s weights with ``config`` and ``epoch`` (plus ``extra`` entries, e.g. optimizer state).

    ``config["model"]`` defaults to {"name": model.name, "overrides": model.overrides}. Atomic: a crash never leaves
    a half-written file under ``path``. Raises FileExistsError if ``path`` exists and ``overwrite`` is False.
    """
    module = getattr(model, "module", model)  # unwrap DistributedDataParallel
    config = dict(config or {})
    if "model" not in config:
        if not hasattr(module, "name"):
            raise ValueError("config has no 'model' entry and the model has no .name to record")
        config["model"] = {"name": module.name, "overrides": dict(getattr(module, "overrides", {}))}
    ckpt = {"format": CKPT_FORMAT, "model": module.state_dict(), "config": config, "epoch": int(epoch), **extra}
    buffer = io.BytesIO()
    torch.save(ckpt, buffer)
    return atomic_write_bytes(path, buffer.getvalue(), overwrite=overwrite)


def read_checkpoint(path_or_dict, map_location="cpu") -> dict:
    """The checkpoint dict, validated (ValueError naming the file when it is not a klane checkpoint)."""
    where = "checkpoint"
    if isinstance(path_or_dict, (str, os.PathLike)):
        where = str(path_or_dict)
        if not Path(path_or_dict).is_file():
            raise FileNotFoundError(f"{where}: no such checkpoint file")
        ckpt = torch.load(path_or_dict, map_location=map_location, weights_only=False)
    else:
        ckpt = path_or_dict
    if not isinstance(ckpt, dict) or ckpt.get("format") != CKPT_FORMAT:
        found = ckpt.get("format") if isinstance(ckpt, dict) else type(ckpt).__name__
        hint = " (a published K-Lane checkpoint? use `klane convert-official`)" if isinstance(ckpt, dict) else ""
        raise ValueError(f"{where}: not a klane checkpoint: format {found!r}, expected {CKPT_FORMAT!r}{hint}")
    model_cfg = ckpt.get("config", {}).get("model")
    if not isinstance(model_cfg, dict) or "name" not in model_cfg or "model" not in ckpt:
        raise ValueError(f"{where}: checkpoint lacks 'model' weights or config['model']['name']")
    return ckpt


def load_checkpoint(path_or_dict, map_location="cpu") -> tuple[nn.Module, dict]:
    """(model with the checkpoint's weights, the checkpoint dict). The model is built from
    config["model"]["name"] and ["overrides"] and loaded strictly."""
    from klane.models.build import build

    ckpt = read_checkpoint(path_or_dict, map_location)
    model_cfg = ckpt["config"]["model"]
    with torch.device("meta"):  # every tensor comes from the checkpoint (strict), so skip the random init
        model = build(model_cfg["name"], **model_cfg.get("overrides", {}))
    state = ckpt["model"]
    for prefix in ("module.", "_orig_mod."):  # DistributedDataParallel, torch.compile wrappers
        state = {k.removeprefix(prefix): v for k, v in state.items()}
    model.load_state_dict(state, strict=True, assign=True)
    if map_location is not None and not callable(map_location) and not isinstance(map_location, dict):
        model.to(map_location)
    return model, ckpt
