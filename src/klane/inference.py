"""The shared forward, one torch layer below training and prediction: what validation, ``klane eval``, ``klane
infer``, explain and the app run between a collated batch and the predictions.

- ``inference_net``: what runs: the fused network (``model.fuse()``) when asked and supported, channels-last on CUDA.
- ``run_batch``: the batched forward of a collated batch (sparse inputs made dense on the device,
  klane.models.runtime.forward in the given precision).
- ``predictions_from_outputs`` / ``predict_batch``: the outputs as klane.io.prediction.Prediction objects, the
  class ids decoded once (``cls_from_logits``: the benchmark does not decode the logits again).

klane.train (validation, sharded over DDP ranks) and klane.predict.network (NetworkPredictor) both call these; this
module imports neither.
"""

from __future__ import annotations

import copy

import numpy as np
import torch
from torch import nn

from klane.data.batches import model_inputs
from klane.io.prediction import Prediction, class_ids
from klane.models.runtime import forward, to_channels_last

__all__ = ["inference_net", "predict_batch", "predictions_from_outputs", "run_batch"]


def inference_net(model: nn.Module, device: torch.device, fuse: bool = True) -> nn.Module:
    """The network validation and ``klane eval`` run: an inference-only fused copy of ``model`` when ``fuse`` and
    the model has ``fuse()`` (else a copy of ``model``), on ``device`` in eval mode, channels-last weights on CUDA.
    The fused network equals the unfused one cell for cell in fp32 (tests/models). Either way it is a copy:
    ``model`` (a training model, say) keeps its mode, weights and memory format."""
    net = model.fuse() if fuse and hasattr(model, "fuse") else copy.deepcopy(model)
    net = net.to(device).eval()
    if device.type == "cuda":
        net = net.to(memory_format=torch.channels_last)
    return net


def run_batch(
    net: nn.Module, batch: dict[str, torch.Tensor], device: torch.device, precision: str = "fp32"
) -> dict[str, torch.Tensor]:
    """The batched forward: the model's part of ``batch`` on ``device`` (sparse inputs scattered there; channels-
    last images on CUDA), ``net`` under ``precision`` without autograd; float32 outputs on ``device``."""
    inputs = model_inputs(batch, device)
    if device.type == "cuda":
        inputs = to_channels_last(inputs)
    return forward(net, inputs, precision)


def predictions_from_outputs(out: dict[str, torch.Tensor]) -> list[Prediction]:
    """Per frame: ``conf`` (144, 144) float32 probability, ``cls`` (144, 144) uint8 ids 0..5 / 255 (the decode rule's
    class ids of the logits, decoded here once: ``cls_from_logits`` is True) and ``cls_logits`` (7, 144, 144)
    float32; label orientation."""
    conf = out["conf"].detach().float().cpu().numpy()  # (B, 144, 144)
    logits = out["cls_logits"].detach().float().cpu().numpy()  # (B, 7, 144, 144)
    ids = class_ids(logits)  # (B, 144, 144)
    return [
        Prediction(c.astype(np.float32, copy=False), i, lg.astype(np.float32, copy=False), cls_from_logits=True)
        for c, i, lg in zip(conf, ids, logits)
    ]


def predict_batch(
    net: nn.Module, batch: dict[str, torch.Tensor], device: torch.device, precision: str = "fp32"
) -> list[Prediction]:
    """Predictions of a collated batch (``predictions_from_outputs`` of ``run_batch``)."""
    return predictions_from_outputs(run_batch(net, batch, device, precision))
