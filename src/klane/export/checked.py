"""``klane export --onnx``: the ONNX graph checked with onnxruntime before it is written.

``export_onnx_checked`` builds the ONNX bytes of the network (klane.export.onnx), runs them with onnxruntime on
a random batch of two frames (the batch axis is dynamic) and compares the decoded map with the torch module's, cell
for cell, with klane.io.prediction's one decode rule: lane cells (conf > 0.5) and class ids. A grid-seg network's
cells whose torch decision is within float rounding of a tie (conf within ``tol`` of 0.5, or the top two class
scores less than ``tol`` apart but not equal) are counted and left out; a RowRef network's map is 0/1 with exact
ties (two lanes in one cell: the lower id, in both), so every cell is compared. Only a graph that gives the same
map is written. Without onnxruntime (``pip install 'klane[onnx]'``) the graph is written unchecked and the result
says so.
"""

from __future__ import annotations

import importlib.util
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from klane.atomic import atomic_write_bytes
from klane.errors import KlaneError
from klane.export.onnx import onnx_bytes, onnx_inputs, onnx_outputs
from klane.io.prediction import CONF_THRESHOLD, class_ids, lane_cells
from klane.models.cost import dummy_batch


class OnnxMismatchError(KlaneError, ValueError):
    """onnxruntime's decoded map differs from the torch module's (nothing is written)."""


@dataclass
class OnnxCheck:
    """What the onnxruntime check compared: ``frames`` x ``cells`` cells per map, ``boundary`` of them left out
    (a torch decision within float rounding of a tie), the largest absolute difference of every output."""

    checked: bool
    frames: int = 0
    cells: int = 0
    boundary: int = 0
    max_abs_diff: dict[str, float] = field(default_factory=dict)

    def summary(self) -> str:
        if not self.checked:
            return "onnxruntime is not installed (pip install 'klane[onnx]'): the graph was written unchecked"
        diffs = ", ".join(f"{k} {v:.1e}" for k, v in self.max_abs_diff.items())
        near = f" ({self.boundary} at a decision boundary not compared)" if self.boundary else ""
        return (
            f"onnxruntime gives the same map on {self.frames} random frames, {self.cells} cells each{near}; "
            f"max |difference|: {diffs}"
        )


def _decided(conf: np.ndarray, logits: np.ndarray, tol: float) -> np.ndarray:
    """(B, G, G) bool: cells whose torch decisions are clear of float rounding (see the module docstring)."""
    top2 = np.sort(logits, axis=-3)[..., -2:, :, :]
    gap = top2[..., 1, :, :] - top2[..., 0, :, :]
    scale = np.maximum(1.0, np.abs(top2[..., 1, :, :]))
    near_tie = (gap > 0) & (gap < tol * scale)
    return (np.abs(conf - CONF_THRESHOLD) >= tol) & ~near_tie


def check_onnx(data: bytes, model: nn.Module, frames: int = 2, seed: int = 0, tol: float = 1e-4) -> OnnxCheck:
    """Run the ONNX ``data`` with onnxruntime and the torch ``model`` on ``frames`` random frames; OnnxMismatchError
    naming the differing cells when the decoded maps differ (see the module docstring)."""
    if importlib.util.find_spec("onnxruntime") is None:
        return OnnxCheck(checked=False)
    import onnxruntime as ort

    model = model.eval()
    device = next((p.device for p in model.parameters()), torch.device("cpu"))
    batch = dummy_batch(model, frames, device=device, seed=seed)  # on the model's device (a CUDA model too)
    names, outputs = onnx_inputs(model), onnx_outputs(model)
    options = ort.SessionOptions()
    options.log_severity_level = 3  # errors only: shape-inference notes on data-dependent sizes are not problems
    session = ort.InferenceSession(data, options, providers=["CPUExecutionProvider"])
    got = dict(zip(outputs, session.run(list(outputs), {k: batch[k].cpu().numpy() for k in names})))
    with torch.no_grad():
        ref = {k: v.float().cpu().numpy() for k, v in model(batch).items() if k in outputs}
    keep = _decided(ref["conf"], ref["cls_logits"], tol)
    same = (lane_cells(got["conf"]) == lane_cells(ref["conf"])) & (
        class_ids(got["cls_logits"]) == class_ids(ref["cls_logits"])
    )
    bad = ~same & keep
    if bad.any():
        b, r, c = (int(i[0]) for i in np.nonzero(bad))
        raise OnnxMismatchError(
            f"onnxruntime's map differs from torch's at {int(bad.sum())} of {bad.size} cells (first: frame {b}, "
            f"row {r}, col {c}); the ONNX file was not written"
        )
    diffs = {k: float(np.abs(got[k] - ref[k]).max()) for k in outputs}
    return OnnxCheck(True, frames, int(keep[0].size), int((~keep).sum()), diffs)


def export_onnx_checked(
    model: nn.Module, path: str | os.PathLike, opset: int = 17, overwrite: bool = False, check: bool = True
) -> tuple[Path, OnnxCheck]:
    """Build ``model``'s ONNX graph (e.g. of ``model.fuse()``), check it with onnxruntime (``check``) and write it
    to ``path`` atomically. FileExistsError before any work when ``path`` exists and ``overwrite`` is False."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path}: already exists; pass --overwrite to replace it")
    try:
        data = onnx_bytes(model, opset)
    except torch.onnx.errors.OnnxExporterError as exc:  # e.g. an operator the opset lacks: the user's choice
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"--opset {opset}: {first}") from None
    result = check_onnx(data, model) if check else OnnxCheck(checked=False)
    return atomic_write_bytes(path, data, overwrite=overwrite), result
