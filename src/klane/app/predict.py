"""Optional inference for the app: a predictor turns a frame into conf/cls maps (label orientation).

A predictor is any object with ``name: str`` and ``predict(record) -> dict`` giving ``conf`` (144, 144) float32
probability and ``cls`` (144, 144) uint8 lane ids 0..5 / 255. ``model`` (a torch module or None) enables the
Explain panel. :func:`heuristic_predictor` and :func:`checkpoint_predictor` build the two the command offers;
torch is imported only by the checkpoint one.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from klane import constants as C

log = logging.getLogger(__name__)

CONF_THRESHOLD = 0.5


def _read_points(record) -> np.ndarray:
    import klane.io

    if not record.has("pc"):
        raise FileNotFoundError(f"frame {record.ts}: no point cloud (pc/pc_{record.ts}.pcd) to run the model on")
    return klane.io.read_pcd(record.paths["pc"])


@dataclass
class HeuristicPredictor:
    """The model-free lane detector of klane.heuristic."""

    name: str = "heuristic"
    model: Any = None
    params: dict = field(default_factory=dict)

    def predict(self, record) -> dict:
        from klane.heuristic import HeuristicDetector

        detection = HeuristicDetector(**self.params).detect(_read_points(record))
        return {"conf": np.asarray(detection.conf, np.float32), "cls": np.asarray(detection.cls, np.uint8)}


@dataclass
class CheckpointPredictor:
    """A trained klane network loaded from a checkpoint (CPU, eval mode)."""

    model: Any
    name: str

    def batch(self, record) -> dict:
        """The network input of one frame as a batch of one (the same loader as training and klane explain)."""
        from klane.explain import frame_batch

        return frame_batch(self.model, record)

    def predict(self, record) -> dict:
        import torch

        with torch.no_grad():
            out = self.model(self.batch(record))
        conf = out["conf"][0].float().cpu().numpy()  # (144, 144)
        logits = out["cls_logits"][0].float().cpu().numpy()  # (7, 144, 144)
        return {"conf": conf.astype(np.float32), "cls": decode_cls(conf, logits)}


def decode_cls(conf: np.ndarray, cls_logits: np.ndarray) -> np.ndarray:
    """Lane ids (144, 144) uint8 from the 7-class logits: argmax, the background class (last) -> 255."""
    ids = np.argmax(cls_logits, axis=0).astype(np.uint8)  # (144, 144)
    ids[ids >= C.NUM_LANES] = C.BACKGROUND
    return ids


def heuristic_predictor(**params) -> HeuristicPredictor:
    import klane.heuristic  # noqa: F401  (fail at start-up, not on the first frame)

    return HeuristicPredictor(params=params)


def checkpoint_predictor(path: str | Path) -> CheckpointPredictor:
    """Load a klane checkpoint for the app (FileNotFoundError / ValueError name the file)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: checkpoint not found")
    from klane.models import load_checkpoint

    model, ckpt = load_checkpoint(path, map_location="cpu")
    model.eval()
    name = ckpt.get("config", {}).get("model", {}).get("name", path.stem) if isinstance(ckpt, dict) else path.stem
    log.info("loaded %s (%s)", path, name)
    return CheckpointPredictor(model=model, name=f"{name} ({path.name})")


def check_prediction(pred: dict, who: str) -> tuple[np.ndarray, np.ndarray]:
    """Validate a predictor's output; returns (conf float32, cls uint8), both (144, 144)."""
    conf = np.asarray(pred["conf"], np.float32)
    cls = np.asarray(pred["cls"])
    shape = (C.GRID_ROWS, C.GRID_COLS)
    if conf.shape != shape or cls.shape != shape:
        raise ValueError(f"{who}: prediction conf {conf.shape} / cls {cls.shape}, expected {shape} each")
    return conf, cls.astype(np.uint8)


def grid_polylines(ids: np.ndarray) -> dict[int, list[list[float]]]:
    """Lane polylines (x, y metres; cell centres, one point per row, x ascending) of a (144, 144) id grid.

    A row holding several cells of one lane contributes their mean column.
    """
    out: dict[int, list[list[float]]] = {}
    for lane in range(C.NUM_LANES):
        rows, cols = np.nonzero(ids == lane)
        if rows.size == 0:
            continue
        points = []
        for row in np.unique(rows):
            col = cols[rows == row].mean()
            x = C.CELL_X_M * (C.GRID_ROWS - (row + 0.5))
            y = C.CELL_Y_M * (C.GRID_COLS / 2 - (col + 0.5))
            points.append([round(float(x), 4), round(float(y), 4)])
        points.sort()
        out[lane] = points
    return out
