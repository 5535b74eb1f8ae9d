"""One Predictor interface for everything that predicts lanes of a frame: a network, the heuristic, a folder of
prediction files. ``klane eval``, ``klane heuristic``, ``klane infer``, the demo, explain and the app all use it.

A predictor has
- ``name``: what tables and the app call it;
- ``model``: the torch module (the Explain panel needs it), or None;
- ``loader``: a picklable callable ``record -> input`` (klane.io.FrameRecord -> what ``predict_batch`` takes), run in
  DataLoader workers or worker processes;
- ``predict_batch(inputs) -> [prediction, ...]`` and ``predict(record) -> prediction``, a prediction being
  {"conf": (144, 144) float32 probability, "cls": (144, 144) uint8 ids 0..5 / 255[, "cls_logits"]}, label
  orientation, decoded with klane.io.prediction's rule;
- ``batched``: True when frames should be stacked into batches (a network), False when each frame is its own task
  that worker processes can share (the heuristic);
- ``forward_s`` / ``frames``: time spent predicting (inputs loaded, outputs decoded) and frames predicted, for FPS.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from klane.data import InputCache, collate, load_inputs
from klane.data.batches import frame_batch, input_kind, predictions_from_outputs
from klane.data.dataset import compact_pillars
from klane.heuristic import HeuristicDetector
from klane.io import FrameRecord, read_pcd
from klane.io.prediction import read_prediction
from klane.models.checkpoint import load_checkpoint
from klane.models.runtime import check_precision, pick_device, resolve_precision
from klane.train.validate import inference_net, run_batch

__all__ = ["FolderPredictor", "HeuristicPredictor", "InputLoader", "NetworkPredictor", "Predictor", "frame_batch"]
# frame_batch lives in klane.data.batches; the name stays importable from here for klane <= 0.2 callers.


class Predictor:
    """Base of the predictors (see the module docstring); subclasses set the attributes and ``predict_batch``."""

    name: str = "predictor"
    model: nn.Module | None = None
    batched: bool = False
    needs: str = "a point cloud (pc/pc_<ts>.pcd)"  # what ``has_input`` looks for, for error messages

    def __init__(self) -> None:
        self.forward_s = 0.0
        self.frames = 0

    def loader(self, record: FrameRecord) -> Any:
        raise NotImplementedError

    def has_input(self, record: FrameRecord) -> bool:
        """Whether ``loader`` can load this frame (e.g. it has a point cloud)."""
        return record.has("pc")

    def predict_batch(self, inputs: list) -> list[dict[str, np.ndarray]]:
        raise NotImplementedError

    def predict(self, record: FrameRecord) -> dict[str, np.ndarray]:
        """The prediction of one frame."""
        if not self.has_input(record):
            raise FileNotFoundError(f"frame {record.ts}: {self.name} needs {self.needs.replace('<ts>', record.ts)}")
        return self.predict_batch([self.loader(record)])[0]


@dataclass(frozen=True)
class InputLoader:
    """The network input arrays of a frame (klane.data.load_inputs), picklable for DataLoader workers; ``sparse``:
    as the cache's sparse pieces (klane.data.sparse), made dense on the predictor's device."""

    kind: str
    cache_dir: str | None = None
    compact: bool = False
    sparse: bool = False

    def __call__(self, record: FrameRecord) -> dict[str, np.ndarray]:
        cache = InputCache(self.cache_dir) if self.cache_dir else None
        if self.compact and self.kind == "pillars":
            return compact_pillars(load_inputs(record, self.kind, cache))
        return load_inputs(record, self.kind, cache, sparse=self.sparse)


class NetworkPredictor(Predictor):
    """A network (fused when it supports ``fuse()``, channels-last on CUDA) in ``precision`` ("fp32" by default: the
    published evaluation's numbers; "bf16" / "fp16" autocast changes decoded cells, see docs/gpu.md). Batches run
    through klane.train.validate's ``run_batch``, the forward training validation runs.

    ``model`` stays the unfused module (for explain and GFLOPs of what was trained); ``net`` is what runs.
    """

    batched = True

    def __init__(self, model: nn.Module, device: str | torch.device | None = None, fuse: bool = True,
                 precision: str | bool = "fp32", cache_dir: str | None = None, compact: bool = False,
                 name: str | None = None, *, amp: bool | None = None):  # fmt: skip
        super().__init__()
        self.device = pick_device(device)
        if amp is not None or isinstance(precision, bool):  # klane <= 0.2's amp: bf16 autocast on CUDA
            on = amp if amp is not None else precision
            precision = resolve_precision("auto" if on else "fp32", self.device)
        self.precision = check_precision(precision)
        self.model = model.eval()
        self.input_kind = input_kind(model)
        self.name = name or getattr(model, "name", None) or type(model).__name__
        self.net = inference_net(model, self.device, fuse)
        self.loader = InputLoader(self.input_kind, cache_dir, compact, sparse=True)

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | None = None, fuse: bool = True,
                        precision: str = "fp32") -> NetworkPredictor:  # fmt: skip
        """A klane checkpoint as a predictor named "<network> (<file name>)"."""
        model, ckpt = load_checkpoint(path)
        name = f"{ckpt['config']['model']['name']} ({Path(path).name})"
        return cls(model, device=device, fuse=fuse, precision=precision, name=name)

    def has_input(self, record: FrameRecord) -> bool:
        return record.has("pc") or (self.input_kind == "pillars" and record.has("bev_tensor"))

    def _sync(self) -> None:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)

    def warm_up(self, inputs: list | dict, iterations: int) -> None:
        """Run ``iterations`` untimed forwards (kernels compiled, caches warm) before FPS is measured; ``inputs``: a
        list of loaded inputs or a collated batch."""
        batch = inputs if isinstance(inputs, dict) else collate(inputs)
        for _ in range(iterations):
            run_batch(self.net, batch, self.device, self.precision)
        self._sync()

    def predict_collated(self, batch: dict[str, torch.Tensor]) -> list[dict[str, np.ndarray]]:
        """Predictions of a collated batch (klane.data.collate of ``loader`` outputs); the forward is timed."""
        self._sync()
        start = time.perf_counter()
        out = run_batch(self.net, batch, self.device, self.precision)
        self._sync()
        self.forward_s += time.perf_counter() - start
        self.frames += len(out["conf"])
        return predictions_from_outputs(out)

    def predict_batch(self, inputs: list[dict[str, np.ndarray]]) -> list[dict[str, np.ndarray]]:
        return self.predict_collated(collate(inputs))


def _read_points(record: FrameRecord) -> np.ndarray:
    return read_pcd(record.paths["pc"])


class HeuristicPredictor(Predictor):
    """klane.heuristic.HeuristicDetector over the frame's point cloud (no torch in the detector)."""

    name = "heuristic"
    loader = staticmethod(_read_points)

    def __init__(self, detector: HeuristicDetector | None = None, **params):
        super().__init__()
        self.detector = detector if detector is not None else HeuristicDetector(**params)

    def predict_batch(self, inputs: list[np.ndarray]) -> list[dict[str, np.ndarray]]:
        preds = []
        for points in inputs:
            start = time.perf_counter()
            det = self.detector.detect(points)
            self.forward_s += time.perf_counter() - start
            self.frames += 1
            preds.append({"conf": np.asarray(det.conf, np.float32), "cls": np.asarray(det.cls, np.uint8)})
        return preds


@dataclass(frozen=True)
class _PredictionFile:
    folder: Path

    def __call__(self, record: FrameRecord) -> dict[str, np.ndarray]:
        return read_prediction(self.folder / f"{record.ts}.npz")


class FolderPredictor(Predictor):
    """A folder of ``<ts>.npz`` prediction files (any method's, e.g. the published devkit's exported maps)."""

    def __init__(self, folder: str | Path, name: str | None = None):
        super().__init__()
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise FileNotFoundError(f"{self.folder}: prediction folder not found")
        self.name = name or self.folder.name
        self.needs = f"a prediction file {self.folder}/<ts>.npz"
        self.loader = _PredictionFile(self.folder)

    def has_input(self, record: FrameRecord) -> bool:
        return (self.folder / f"{record.ts}.npz").is_file()

    def predict_batch(self, inputs: list[dict[str, np.ndarray]]) -> list[dict[str, np.ndarray]]:
        self.frames += len(inputs)
        return list(inputs)
