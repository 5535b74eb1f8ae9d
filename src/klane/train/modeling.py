"""Glue between configs and networks: build a model, feed it a batch, turn its outputs into predictions."""

from __future__ import annotations

import importlib
from typing import Any

import numpy as np
import torch
from torch import nn

INPUT_KEYS = ("proj", "pillars", "pillar_indices")
BACKGROUND_CLASS = 6


def build_model(model_cfg) -> nn.Module:
    """``klane.models.build(name, **overrides)``; a ``module:callable`` name builds an out-of-tree model."""
    if ":" in model_cfg.name:
        module_name, _, attr = model_cfg.name.partition(":")
        return getattr(importlib.import_module(module_name), attr)(**model_cfg.overrides)
    from klane import models

    return models.build(model_cfg.name, **model_cfg.overrides)


def input_kind(model: nn.Module, requested: str = "auto") -> str:
    if requested != "auto":
        return requested
    model = getattr(model, "module", model)
    kind = getattr(model, "input_kind", None)
    if kind not in ("proj", "pillars"):
        raise ValueError(f"model {type(model).__name__} has input_kind {kind!r}; set data.input to proj or pillars")
    return kind


def model_inputs(batch: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    """The model's part of a collated batch, on ``device``."""
    return {k: v.to(device, non_blocking=True) for k, v in batch.items() if k in INPUT_KEYS}


def outputs_to_predictions(out: dict[str, torch.Tensor]) -> list[dict[str, np.ndarray]]:
    """Per frame: ``conf`` (144, 144) float32 probability, ``cls`` (144, 144) uint8 ids 0..5 / 255 (argmax of the
    7 scores, background -> 255) and ``cls_logits`` (7, 144, 144) float32; label orientation."""
    conf = out["conf"].detach().float().cpu().numpy()
    logits = out["cls_logits"].detach().float().cpu().numpy()
    preds = []
    for c, lg in zip(conf, logits):
        ids = lg.argmax(axis=0).astype(np.uint8)
        ids[ids == BACKGROUND_CLASS] = 255
        preds.append({"conf": c.astype(np.float32), "cls": ids, "cls_logits": lg.astype(np.float32)})
    return preds


def lane_loss(out: dict[str, torch.Tensor], label: torch.Tensor) -> tuple[torch.Tensor, dict[str, Any]]:
    from klane.models.losses import lane_loss as _lane_loss

    return _lane_loss(out, label)


def load_model(path_or_dict, map_location: str = "cpu") -> tuple[nn.Module, dict]:
    """(model, checkpoint) from a klane checkpoint (best.pt, last.pt, convert-official output)."""
    from klane.train.checkpoint import load_state

    ckpt = load_state(path_or_dict) if not isinstance(path_or_dict, dict) else path_or_dict
    name = ckpt.get("config", {}).get("model", {}).get("name", "")
    if ":" not in name:
        from klane.models import load_checkpoint

        return load_checkpoint(ckpt, map_location=map_location)
    from klane.config import ModelConfig

    model = build_model(ModelConfig(name=name, overrides=ckpt["config"]["model"].get("overrides", {})))
    model.load_state_dict(ckpt["model"])
    return model.to(map_location), ckpt
