"""ONNX export of a (fused) network: inputs "proj" or "pillars" + "pillar_indices", outputs "conf" and
"cls_logits" (label orientation, as ``model(batch)``), plus "row_ext" and "row_cls" for a RowRef network (its
stage-2 row outputs); dynamic batch axis. ``onnx_bytes`` builds the file in memory (so it can be checked before it
is written); ``export_onnx`` writes it."""

from __future__ import annotations

import io
import os
import warnings
from pathlib import Path

import torch
from torch import Tensor, nn

from klane.atomic import atomic_write_bytes
from klane.models.cost import dummy_batch
from klane.models.heads.row_ref import RowRefHead

GRID_OUTPUTS = ("conf", "cls_logits")
ROW_OUTPUTS = (*GRID_OUTPUTS, "row_ext", "row_cls")


def onnx_inputs(model: nn.Module) -> tuple[str, ...]:
    """The ONNX input names of ``model``: ("proj",) or ("pillars", "pillar_indices")."""
    return ("proj",) if model.input_kind == "proj" else ("pillars", "pillar_indices")


def onnx_outputs(model: nn.Module) -> tuple[str, ...]:
    """The ONNX output names of ``model``: conf, cls_logits (and row_ext, row_cls for a RowRef network)."""
    return ROW_OUTPUTS if isinstance(getattr(model, "head", None), RowRefHead) else GRID_OUTPUTS


class _TensorArgs(nn.Module):
    """Positional-tensor adapter around the dict contract (ONNX exporters want tensors, not a dict)."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model
        self.keys, self.outputs = onnx_inputs(model), onnx_outputs(model)

    def forward(self, *inputs: Tensor) -> tuple[Tensor, ...]:
        out = self.model(dict(zip(self.keys, inputs)))
        return tuple(out[k] for k in self.outputs)


def onnx_bytes(model: nn.Module, opset: int = 17) -> bytes:
    """``model`` (e.g. ``LaneNet.fuse()``, put in eval mode) as an ONNX file's bytes."""
    model = model.eval()
    wrapper = _TensorArgs(model).eval()
    batch = dummy_batch(model, 1, device="cpu")
    inputs = tuple(batch[k] for k in wrapper.keys)
    axes = {k: {0: "batch"} for k in (*wrapper.keys, *wrapper.outputs)}
    buffer = io.BytesIO()
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", torch.jit.TracerWarning)  # shape checks are constants for a fixed grid
        warnings.filterwarnings("ignore", message="Constant folding - Only steps=1")  # the orientation flips
        torch.onnx.export(
            wrapper,
            inputs,
            buffer,
            input_names=list(wrapper.keys),
            output_names=list(wrapper.outputs),
            dynamic_axes=axes,
            opset_version=opset,
            dynamo=False,
        )
    return buffer.getvalue()


def export_onnx(model: nn.Module, path: str | os.PathLike, opset: int = 17, overwrite: bool = False) -> Path:
    """Write ``model`` (e.g. ``LaneNet.fuse()``) as ONNX to ``path`` atomically (FileExistsError unless overwrite)."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path}: already exists; pass --overwrite to replace it")
    return atomic_write_bytes(path, onnx_bytes(model, opset), overwrite=overwrite)
