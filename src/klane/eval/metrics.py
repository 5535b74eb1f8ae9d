"""K-Lane benchmark per-frame scores (docs/benchmark.md), vectorised. (Decoding network outputs and the
prediction files are klane.io.prediction's.)

All maps are 144 x 144 in label orientation. Neighbourhood of a cell = the 3 x 3 block centred on it.

- conf, offset (headline): interior cells only (rows/cols 1..142). TP = label 1 with a prediction 1 in its
  neighbourhood, FN = label 1 without, FP = prediction 1 with no label 1 in its neighbourhood.
- cls, offset: interior cells only. TP = label k (0..5) with a prediction == k in its neighbourhood, FN otherwise;
  FP = label 255 at a cell whose own prediction is not 255 (no tolerance).
- strict (offset=False): every cell, exact cell-to-cell comparison, same definitions.
- F1 = 2 TP / (2 TP + FP + FN + 1e-16): an empty frame (no lane in label and prediction) scores 0.

The neighbourhood tests are 9 shifted comparisons of whole arrays (no per-cell loop, no scipy).
"""

from __future__ import annotations

import numpy as np

from klane import constants as C

__all__ = ["F1_EPSILON", "TOLERANCE_CELLS", "f1_from_counts", "frame_counts", "frame_f1"]

TOLERANCE_CELLS = 1  # offset metrics: a hit within this many cells (the 3 x 3 block), interior cells only
F1_EPSILON = 1e-16  # in F1's denominator, as published: an empty frame scores 0

_SHAPE = (C.GRID_ROWS, C.GRID_COLS)
_SIDE = 2 * TOLERANCE_CELLS + 1
_SHIFTS = [(dr, dc) for dr in range(_SIDE) for dc in range(_SIDE)]  # (0, 0) first
_VALID_IDS = np.array(C.LANE_IDS)


_VALID_LUT = np.zeros(256, dtype=bool)
_VALID_LUT[_VALID_IDS] = True
_T = TOLERANCE_CELLS
_INNER = (slice(_T, C.GRID_ROWS - _T), slice(_T, C.GRID_COLS - _T))


def _as_map(a, name: str, kind: str) -> np.ndarray:
    """Validated map: bool for conf, uint8 ids for cls."""
    a = np.asarray(a)
    if a.shape != _SHAPE:
        raise ValueError(f"{name} has shape {a.shape}, expected {_SHAPE} (label orientation)")
    if kind == "conf":
        if a.dtype == bool:
            return a
        if not ((a == 0) | (a == 1)).all():
            raise ValueError(f"{name}: conf maps hold 0/1, found values {np.unique(a)[:8].tolist()}")
        return a.astype(bool)
    if a.dtype != np.uint8:
        if not np.issubdtype(a.dtype, np.integer) or a.min() < 0 or a.max() > 255:
            raise ValueError(f"{name}: cls maps hold ids 0..5 or 255, found {a.dtype} values")
        a = a.astype(np.uint8)
    if not _VALID_LUT[a].all():
        bad = np.setdiff1d(np.unique(a), _VALID_IDS)
        raise ValueError(f"{name}: cls maps hold ids 0..5 or 255, found {bad[:8].tolist()}")
    return a


def _inner_neighbourhood_any(mask: np.ndarray) -> np.ndarray:
    """(142, 142) bool: some True in the 3 x 3 block around each interior cell."""
    n, m = mask.shape[0] - 2 * _T, mask.shape[1] - 2 * _T
    out = mask[0:n, 0:m].copy()
    for dr, dc in _SHIFTS[1:]:
        out |= mask[dr : dr + n, dc : dc + m]
    return out


def _inner_neighbourhood_match(label: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """(142, 142) bool: some prediction in the 3 x 3 block around each interior cell equals the cell's label."""
    n, m = label.shape[0] - 2 * _T, label.shape[1] - 2 * _T
    inner = label[_INNER]
    out = pred[0:n, 0:m] == inner
    for dr, dc in _SHIFTS[1:]:
        out |= pred[dr : dr + n, dc : dc + m] == inner
    return out


def frame_counts(label, pred, kind: str = "conf", offset: bool = True) -> tuple[int, int, int]:
    """(tp, fp, fn) of one frame with the benchmark's semantics.

    Args:
        label: (144, 144) label-orientation map: 0/1 for ``kind="conf"``, lane ids 0..5 / 255 for ``"cls"``.
        pred: the same for the prediction (conf: ``conf > 0.5`` already applied).
        kind: "conf" or "cls".
        offset: True for the headline metric (interior cells, 3 x 3 tolerance), False for the strict variant.
    """
    if kind not in ("conf", "cls"):
        raise ValueError(f"kind {kind!r}, expected 'conf' or 'cls'")
    lab, prd = _as_map(label, "label", kind), _as_map(pred, "pred", kind)
    if kind == "conf":
        if offset:
            lane, hit = lab[_INNER], _inner_neighbourhood_any(prd)
            fp = np.count_nonzero(prd[_INNER] & ~_inner_neighbourhood_any(lab))
        else:
            lane, hit = lab, prd
            fp = np.count_nonzero(prd & ~lab)
    else:
        if offset:
            lab_in, prd_in = lab[_INNER], prd[_INNER]
            lane, hit = lab_in != C.BACKGROUND, _inner_neighbourhood_match(lab, prd)
        else:
            lab_in, prd_in = lab, prd
            lane, hit = lab != C.BACKGROUND, prd == lab
        fp = np.count_nonzero(~lane & (prd_in != C.BACKGROUND))
    tp = np.count_nonzero(lane & hit)
    return int(tp), int(fp), int(np.count_nonzero(lane) - tp)


def f1_from_counts(tp: int, fp: int, fn: int) -> float:
    """2 TP / (2 TP + FP + FN + 1e-16), as the published evaluation computes it (0 for an empty frame)."""
    return 2 * tp / (2 * tp + fp + fn + F1_EPSILON)


def frame_f1(label, pred, kind: str = "conf", offset: bool = True) -> float:
    """F1 of one frame (see ``frame_counts``)."""
    return f1_from_counts(*frame_counts(label, pred, kind, offset))
