"""K-Lane benchmark per-frame scores (../shared/spec/benchmark.md), vectorised, and the prediction file format.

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

import io
import os
import zipfile
from pathlib import Path

import numpy as np

from klane import constants as C
from klane.io.atomic import atomic_write_bytes

__all__ = ["decode", "f1_from_counts", "frame_counts", "frame_f1", "read_prediction", "write_prediction"]

_SHAPE = (C.GRID_ROWS, C.GRID_COLS)
_SHIFTS = [(dr, dc) for dr in (0, 1, 2) for dc in (0, 1, 2)]  # (0, 0) first
_VALID_IDS = np.array(list(range(C.NUM_LANES)) + [C.BACKGROUND])


_VALID_LUT = np.zeros(256, dtype=bool)
_VALID_LUT[_VALID_IDS] = True
_INNER = (slice(1, C.GRID_ROWS - 1), slice(1, C.GRID_COLS - 1))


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
    n, m = mask.shape[0] - 2, mask.shape[1] - 2
    out = mask[0:n, 0:m].copy()
    for dr, dc in _SHIFTS[1:]:
        out |= mask[dr : dr + n, dc : dc + m]
    return out


def _inner_neighbourhood_match(label: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """(142, 142) bool: some prediction in the 3 x 3 block around each interior cell equals the cell's label."""
    n, m = label.shape[0] - 2, label.shape[1] - 2
    inner = label[1:-1, 1:-1]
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
    return 2 * tp / (2 * tp + fp + fn + 1e-16)


def frame_f1(label, pred, kind: str = "conf", offset: bool = True) -> float:
    """F1 of one frame (see ``frame_counts``)."""
    return f1_from_counts(*frame_counts(label, pred, kind, offset))


def decode(conf_prob, cls_logits=None) -> dict[str, np.ndarray]:
    """Network output -> the benchmark's maps (benchmark.md), all (144, 144) uint8.

    Args:
        conf_prob: (144, 144) lane probability (after sigmoid).
        cls_logits: optional (7, 144, 144) class scores, background last.

    Returns:
        {"conf_pred": conf > 0.5 as 0/1} plus, with logits, "cls_idx" (argmax, background -> 255),
        "conf_by_cls" (cls_idx != 255 as 0/1) and "conf_cls_idx" (cls_idx, 255 where conf_pred is 0).
    """
    conf_prob = np.asarray(conf_prob)
    if conf_prob.shape != _SHAPE:
        raise ValueError(f"conf has shape {conf_prob.shape}, expected {_SHAPE}")
    out = {"conf_pred": (conf_prob > 0.5).astype(np.uint8)}
    if cls_logits is not None:
        cls_logits = np.asarray(cls_logits)
        if cls_logits.shape != (C.NUM_CLASSES, *_SHAPE):
            raise ValueError(f"cls_logits has shape {cls_logits.shape}, expected ({C.NUM_CLASSES}, 144, 144)")
        idx = cls_logits.argmax(axis=0).astype(np.uint8)
        idx[idx == C.NUM_CLASSES - 1] = C.BACKGROUND
        out["cls_idx"] = idx
        out["conf_by_cls"] = (idx != C.BACKGROUND).astype(np.uint8)
        out["conf_cls_idx"] = np.where(out["conf_pred"] == 1, idx, np.uint8(C.BACKGROUND)).astype(np.uint8)
    return out


# ---------------------------------------------------------------- prediction files
def _check_prediction(arrays: dict, where: str) -> dict[str, np.ndarray]:
    """Validate the arrays of a prediction; ValueError starting with ``where``."""
    for key in ("conf", "cls"):
        if key not in arrays:
            raise ValueError(f"{where}: no {key!r} array (found {sorted(arrays)}); expected conf and cls")
    conf, cls = arrays["conf"], arrays["cls"]
    if conf.shape != _SHAPE or conf.dtype != np.float32:
        raise ValueError(f"{where}: conf is {conf.dtype} {conf.shape}, expected float32 {_SHAPE}")
    if not (np.isfinite(conf).all() and conf.min() >= 0 and conf.max() <= 1):
        raise ValueError(f"{where}: conf must be probabilities in [0, 1], found range [{conf.min()}, {conf.max()}]")
    if cls.shape != _SHAPE or cls.dtype != np.uint8:
        raise ValueError(f"{where}: cls is {cls.dtype} {cls.shape}, expected uint8 {_SHAPE}")
    bad = np.setdiff1d(np.unique(cls), _VALID_IDS)
    if len(bad):
        raise ValueError(f"{where}: cls holds ids {bad[:8].tolist()}, expected 0..5 or 255")
    out = {"conf": conf, "cls": cls}
    logits = arrays.get("cls_logits")
    if logits is not None:
        if logits.shape != (C.NUM_CLASSES, *_SHAPE) or logits.dtype != np.float32:
            raise ValueError(f"{where}: cls_logits is {logits.dtype} {logits.shape}, expected float32 (7, 144, 144)")
        if not np.isfinite(logits).all():
            raise ValueError(f"{where}: cls_logits holds non-finite values")
        out["cls_logits"] = logits
    return out


def write_prediction(path: str | os.PathLike, conf, cls, cls_logits=None, overwrite: bool = True) -> Path:
    """Write ``PRED/<ts>.npz`` (compressed): conf float32 (144, 144), cls uint8 (144, 144), optional cls_logits.

    Floating conf/logits are cast to float32 and integer cls to uint8 after checking their values.
    """
    path = Path(path)
    conf = np.asarray(conf)
    cls = np.asarray(cls)
    if np.issubdtype(conf.dtype, np.floating):
        conf = conf.astype(np.float32)
    if np.issubdtype(cls.dtype, np.integer) and np.isin(cls, _VALID_IDS).all():
        cls = cls.astype(np.uint8)
    arrays = {"conf": conf, "cls": cls}
    if cls_logits is not None:
        logits = np.asarray(cls_logits)
        arrays["cls_logits"] = logits.astype(np.float32) if np.issubdtype(logits.dtype, np.floating) else logits
    arrays = _check_prediction(arrays, str(path))
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return atomic_write_bytes(path, buf.getvalue(), overwrite=overwrite)


def read_prediction(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read and validate a prediction file: {"conf", "cls"[, "cls_logits"]}.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not an npz, or arrays of the wrong shape, dtype or values (message names the file).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: prediction file not found")
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {key: npz[key] for key in npz.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise ValueError(f"{path}: not a readable .npz prediction ({exc})") from None
    return _check_prediction(arrays, str(path))
