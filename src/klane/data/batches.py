"""Batches into a network: which input a model takes, its part of a collated batch on the device (sparse inputs
made dense there) and a frame's batch of one. The outputs as predictions: klane.inference."""

from __future__ import annotations

import torch
from torch import nn

from klane.data.dataset import collate, load_inputs
from klane.data.sparse import densify, sparse_names

INPUT_KEYS = ("proj", "pillars", "pillar_indices")
_LONG_KEYS = ("pillar_indices",)  # index inputs the models take as int64


def input_kind(model: nn.Module, requested: str = "auto") -> str:
    """ "proj" or "pillars": ``requested`` unless it is "auto", else the model's ``input_kind``."""
    if requested != "auto":
        return requested
    model = getattr(model, "module", model)
    kind = getattr(model, "input_kind", None)
    if kind not in ("proj", "pillars"):
        raise ValueError(f"model {type(model).__name__} has input_kind {kind!r}; set data.input to proj or pillars")
    return kind


def model_inputs(batch: dict[str, torch.Tensor], device: torch.device | str) -> dict[str, torch.Tensor]:
    """The model's part of a collated batch, on ``device``; sparse inputs (klane.data.sparse) are scattered into
    their dense tensors there (the same values as the host's dense arrays)."""
    device = torch.device(device)
    out = {k: v.to(device, non_blocking=True) for k, v in batch.items() if k in INPUT_KEYS}
    for name in sparse_names(batch):
        if name in INPUT_KEYS:
            out[name] = densify(batch, name, device)
    for key in _LONG_KEYS:
        if key in out:
            out[key] = out[key].long()
    return out


def frame_batch(model: nn.Module, record) -> dict[str, torch.Tensor]:
    """The model's input batch (batch of one) for a frame (a klane.io.FrameRecord), on the model's device: the same
    loading as every predictor and as training."""
    device = next(model.parameters()).device
    return model_inputs(collate([load_inputs(record, input_kind(model))]), device)
