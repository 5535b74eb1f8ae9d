"""Batches in and out of a network: which input a model takes, its part of a collated batch on the device (sparse
inputs made dense there), a frame's batch of one, and the outputs as numpy predictions (decoded once, with
klane.io.prediction's rule)."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from klane.data.dataset import collate, load_inputs
from klane.data.sparse import densify, sparse_names
from klane.io.prediction import class_ids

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


def predictions_from_outputs(out: dict[str, torch.Tensor]) -> list[dict[str, np.ndarray]]:
    """Per frame: ``conf`` (144, 144) float32 probability, ``cls`` (144, 144) uint8 ids 0..5 / 255 (the decode rule's
    class ids) and ``cls_logits`` (7, 144, 144) float32; label orientation. The class ids are decoded here, once:
    ``cls_idx`` is the same array, which tells the benchmark (klane.eval.evaluate.score_frame) that ``cls`` is the
    logits' argmax so it does not decode them again."""
    conf = out["conf"].detach().float().cpu().numpy()  # (B, 144, 144)
    logits = out["cls_logits"].detach().float().cpu().numpy()  # (B, 7, 144, 144)
    ids = class_ids(logits)  # (B, 144, 144)
    return [
        {
            "conf": c.astype(np.float32, copy=False),
            "cls": i,
            "cls_idx": i,
            "cls_logits": lg.astype(np.float32, copy=False),
        }
        for c, i, lg in zip(conf, ids, logits)
    ]
