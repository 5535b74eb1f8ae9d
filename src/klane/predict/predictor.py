"""One Predictor interface for everything that predicts lanes of a frame: a network, the heuristic, a folder of
prediction files. ``klane eval``, ``klane heuristic``, ``klane infer``, the demo, explain and the app all use it.
No torch here: the network predictor is klane.predict.network's.

A predictor has
- ``name``: what tables and the app call it;
- ``model``: the torch module (the Explain panel needs it), or None;
- ``loader``: a picklable callable ``record -> input`` (klane.io.FrameRecord -> one frame's input), run in
  worker processes or DataLoader workers; ``collate(inputs) -> batch``: the inputs of several frames as the one
  batch ``predict_batch`` takes (a list here; a network stacks them);
- ``predict_batch(batch) -> [Prediction, ...]``, the one batch method, and ``predict(record) -> Prediction``, a
  klane.io.prediction.Prediction in label orientation, decoded with klane.io.prediction's rule;
- ``feed``: how the frames of a split reach ``predict_batch`` (declared, never probed): ``feed_frames`` (here: each
  batch of frames a task that worker processes share, load and predict there; the heuristic, folders) or a
  network's ``feed_loader`` (a DataLoader collating in its workers, the forward here);
- ``warm_up(batch, iterations)``: untimed passes before FPS is measured (nothing for predictors without kernels);
- ``forward_s`` / ``frames``: time spent predicting (inputs loaded, outputs decoded) and frames predicted, for FPS.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from klane.heuristic import HeuristicDetector
from klane.io import FrameRecord, read_pcd
from klane.io.prediction import Prediction, read_prediction
from klane.workers import run_tasks

__all__ = ["FolderPredictor", "HeuristicPredictor", "Predictor", "feed_frames"]

# What a feed yields: (positions of the frames in ``records``, their predictions, seconds spent predicting them).
Fed = tuple[list[int], list[Prediction], float]


def _predict_frames(task: tuple[Predictor, list[FrameRecord]]) -> tuple[list[Prediction], float]:
    """One batch of frames in a worker (or here): load, collate, predict; returns (predictions, seconds)."""
    predictor, records = task
    before = predictor.forward_s
    preds = predictor.predict_batch(predictor.collate([predictor.loader(r) for r in records]))
    return preds, predictor.forward_s - before


def feed_frames(
    predictor: Predictor, records: Sequence[FrameRecord], batch_size: int = 1, workers: int = 0, warmup: int = 0
) -> Iterator[Fed]:
    """Batches of ``batch_size`` frames, each loaded and predicted in a worker process (``workers`` > 1; 0 and 1
    run here), in order. No torch: a worker forks from a process that holds none."""
    chunks = [list(range(i, min(i + batch_size, len(records)))) for i in range(0, len(records), batch_size)]
    if warmup and chunks:
        first = [predictor.loader(records[i]) for i in chunks[0]]
        predictor.warm_up(predictor.collate(first), warmup)
    tasks = [(predictor, [records[i] for i in chunk]) for chunk in chunks]
    for chunk, (preds, seconds) in zip(chunks, run_tasks(_predict_frames, tasks, workers=max(1, workers))):
        yield chunk, preds, seconds


class Predictor:
    """Base of the predictors (see the module docstring); subclasses set ``loader`` and ``predict_batch``."""

    name: str = "predictor"
    model: Any = None  # a torch module for networks
    needs: str = "a point cloud (pc/pc_<ts>.pcd)"  # what ``has_input`` looks for, for error messages
    feed: Callable[..., Iterator[Fed]] = staticmethod(feed_frames)

    def __init__(self) -> None:
        self.forward_s = 0.0
        self.frames = 0

    def loader(self, record: FrameRecord) -> Any:
        raise NotImplementedError

    def has_input(self, record: FrameRecord) -> bool:
        """Whether ``loader`` can load this frame (e.g. it has a point cloud)."""
        return record.has("pc")

    def collate(self, inputs: list) -> Any:
        """The batch ``predict_batch`` takes of the inputs of several frames (``loader`` outputs)."""
        return list(inputs)

    def predict_batch(self, batch: Any) -> list[Prediction]:
        raise NotImplementedError

    def warm_up(self, batch: Any, iterations: int) -> None:
        """Untimed passes over ``batch`` before FPS is measured: nothing to warm here."""

    def predict(self, record: FrameRecord) -> Prediction:
        """The prediction of one frame."""
        if not self.has_input(record):
            raise FileNotFoundError(f"frame {record.ts}: {self.name} needs {self.needs.replace('<ts>', record.ts)}")
        return self.predict_batch(self.collate([self.loader(record)]))[0]


def _read_points(record: FrameRecord) -> np.ndarray:
    return read_pcd(record.paths["pc"])


class HeuristicPredictor(Predictor):
    """klane.heuristic.HeuristicDetector over the frame's point cloud (no torch in the detector)."""

    name = "heuristic"
    loader = staticmethod(_read_points)

    def __init__(self, detector: HeuristicDetector | None = None, **params):
        super().__init__()
        self.detector = detector if detector is not None else HeuristicDetector(**params)

    def predict_batch(self, batch: list[np.ndarray]) -> list[Prediction]:
        preds = []
        for points in batch:
            start = time.perf_counter()
            det = self.detector.detect(points)
            self.forward_s += time.perf_counter() - start
            self.frames += 1
            preds.append(Prediction(np.asarray(det.conf, np.float32), np.asarray(det.cls, np.uint8)))
        return preds


@dataclass(frozen=True)
class _PredictionFile:
    folder: Path

    def __call__(self, record: FrameRecord) -> Prediction:
        arrays = read_prediction(self.folder / f"{record.ts}.npz")
        return Prediction(arrays["conf"], arrays["cls"], arrays.get("cls_logits"))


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

    def predict_batch(self, batch: list[Prediction]) -> list[Prediction]:
        self.frames += len(batch)
        return list(batch)
