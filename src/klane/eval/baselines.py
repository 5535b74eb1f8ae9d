"""Label-only baselines: predictors that never look at a point cloud, to show what a split rewards.

- ``neighbour``: each test frame predicted with the label of the nearest training frame (by time) of its own
  drive (sequence); where its drive has no training frame (a held-out-drive split), the nearest training frame of
  any drive. On K-Lane's interleaved split this is a near copy of the answer: a network that memorises its
  training roads scores like it.
- ``prior``: one fixed picture for every frame: the mean training lane map, thresholded to keep as many cells as
  the mean training label has lane cells (the most frequent ones), each with the lane id it carries most often.

Both return {ts: {"conf", "cls"}} in label orientation, for :func:`klane.eval.evaluate.score_frames`. No torch.
"""

from __future__ import annotations

import numpy as np

from klane import constants as C
from klane.io import DatasetIndex, FrameRecord, read_label

__all__ = ["BASELINES", "label_prediction", "neighbour_predictions", "prior_prediction", "score_baselines"]

BASELINES = {
    "neighbour": "nearest training label (same drive)",
    "prior": "fixed prior (mean training lane map)",
}


def label_prediction(label: np.ndarray) -> dict[str, np.ndarray]:
    """A label as a prediction: conf 1 on its lane cells, cls its lane ids."""
    grid = np.asarray(label)[:, : C.GRID_COLS]
    return {"conf": (grid != C.BACKGROUND).astype(np.float32), "cls": grid.astype(np.uint8)}


def _labelled(records: list[FrameRecord]) -> list[FrameRecord]:
    return [r for r in records if r.has("label")]


def neighbour_predictions(index: DatasetIndex, split: str = "test") -> dict[str, dict[str, np.ndarray]]:
    """{ts: the label of the nearest training frame of the same drive (any drive where it has none)}."""
    train = _labelled(index.split("train"))
    if not train:
        raise ValueError(f"{index.root}: no labelled training frame for the nearest-label baseline")
    by_seq: dict[str, list[FrameRecord]] = {}
    for r in train:
        by_seq.setdefault(r.seq, []).append(r)
    cache: dict[str, np.ndarray] = {}
    out = {}
    for rec in _labelled(index.split(split)):
        pool = by_seq.get(rec.seq) or train
        near = min(pool, key=lambda r: abs(int(r.ts) - int(rec.ts)))
        if near.ts not in cache:
            cache[near.ts] = read_label(near.paths["label"])
        out[rec.ts] = label_prediction(cache[near.ts])
    return out


def prior_prediction(index: DatasetIndex) -> dict[str, np.ndarray]:
    """The fixed prior of the tree's training labels (module docstring)."""
    train = _labelled(index.split("train"))
    if not train:
        raise ValueError(f"{index.root}: no labelled training frame for the fixed-prior baseline")
    counts = np.zeros((C.NUM_LANES, C.GRID_ROWS, C.GRID_COLS), np.int64)
    for rec in train:
        grid = read_label(rec.paths["label"])[:, : C.GRID_COLS]
        for lane in range(C.NUM_LANES):
            counts[lane] += grid == lane
    lane_freq = counts.sum(axis=0)
    keep = int(np.rint(lane_freq.sum() / len(train)))  # the mean label's number of lane cells
    mask = np.zeros(lane_freq.shape, bool)
    if keep:
        order = np.argsort(-lane_freq, axis=None, kind="stable")[:keep]
        mask.flat[order] = True
        mask &= lane_freq > 0
    cls = np.where(mask, counts.argmax(axis=0), C.BACKGROUND).astype(np.uint8)
    return {"conf": mask.astype(np.float32), "cls": cls}


def score_baselines(index: DatasetIndex, split: str = "test") -> dict:
    """{name: EvalResult} of the label-only baselines on the labelled frames of ``split``."""
    from klane.eval.evaluate import score_frames

    records = _labelled(index.split(split))
    labels = {r.ts: read_label(r.paths["label"]) for r in records}
    neighbour = neighbour_predictions(index, split)
    prior = prior_prediction(index)
    return {
        "neighbour": score_frames((r, labels[r.ts], neighbour[r.ts]) for r in records),
        "prior": score_frames((r, labels[r.ts], prior) for r in records),
    }
