"""Predictions: the decode rule of the benchmark (docs/benchmark.md) (written once, used everywhere) and the prediction file format.

A prediction (``Prediction``, a read-only mapping) is ``{"conf": (144, 144) float32 probability, "cls": (144, 144)
uint8 lane ids 0..5 / 255[, "cls_logits": (7, 144, 144) float32, background last]}``, label orientation, and whether
``cls`` is the logits' class ids already (``cls_from_logits``). The decode rule:
- a cell is a lane cell when ``conf > 0.5`` (strictly; exactly 0.5 is not a lane);
- the class of a cell is the argmax of the 7 scores, the background class (the last) written 255;
- ``conf_cls_idx`` = the class where the cell is a lane cell, 255 elsewhere.

Files: ``PRED/<ts>.npz`` holding those arrays (``write_prediction`` / ``read_prediction``). No torch.
"""

from __future__ import annotations

import io
import os
import re
import zipfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from klane import constants as C
from klane.atomic import atomic_write_bytes

__all__ = [
    "CONF_THRESHOLD",
    "LANE_IDS",
    "Prediction",
    "as_prediction",
    "check_prediction",
    "class_ids",
    "decode",
    "lane_cells",
    "lane_ids",
    "near_misses",
    "read_prediction",
    "write_prediction",
]

CONF_THRESHOLD = 0.5  # docs/benchmark.md: a cell is a lane cell when conf > 0.5

_SHAPE = (C.GRID_ROWS, C.GRID_COLS)
_LOGITS_SHAPE = (C.NUM_CLASSES, *_SHAPE)
_VALID_IDS = np.array(C.LANE_IDS)
LANE_IDS = C.LANE_IDS  # the ids a lane map may hold: 0..5 and 255 (klane.constants)


@dataclass(frozen=True, eq=False)
class Prediction(Mapping):
    """One frame's prediction: ``conf``, ``cls`` and optional ``cls_logits`` (module docstring), readable as the
    mapping {"conf", "cls"[, "cls_logits"]} too. ``cls_from_logits``: ``cls`` is ``class_ids(cls_logits)`` (a
    network's output, klane.inference), so the benchmark scores the logits' ids without decoding them again; a
    file's or the heuristic's ``cls`` is its own map (False)."""

    conf: np.ndarray
    cls: np.ndarray
    cls_logits: np.ndarray | None = None
    cls_from_logits: bool = False

    def __post_init__(self) -> None:
        if self.cls_from_logits and self.cls_logits is None:
            raise ValueError("a prediction whose cls comes from the logits needs cls_logits")

    def __getitem__(self, key: str) -> np.ndarray:
        if key in ("conf", "cls") or (key == "cls_logits" and self.cls_logits is not None):
            return getattr(self, key)
        raise KeyError(key)

    def __iter__(self) -> Iterator[str]:
        yield from ("conf", "cls") if self.cls_logits is None else ("conf", "cls", "cls_logits")

    def __len__(self) -> int:
        return 2 if self.cls_logits is None else 3

    def logit_ids(self) -> np.ndarray | None:
        """The class ids of the logits (None without logits): ``cls`` itself when it is them."""
        if self.cls_logits is None:
            return None
        return self.cls if self.cls_from_logits else class_ids(self.cls_logits)


def as_prediction(prediction: Mapping) -> Prediction:
    """A Prediction as it is, or one of a mapping {"conf", "cls"[, "cls_logits"]} (``cls`` taken as its own map)."""
    if isinstance(prediction, Prediction):
        return prediction
    return Prediction(prediction["conf"], prediction["cls"], prediction.get("cls_logits"))


def lane_cells(conf) -> np.ndarray:
    """Lane cells of a confidence map: ``conf > 0.5`` as bool (same shape)."""
    return np.asarray(conf) > CONF_THRESHOLD


def class_ids(cls_logits) -> np.ndarray:
    """Lane ids of class scores ``(..., 7, H, W)`` -> ``(..., H, W)`` uint8: argmax, the background class -> 255."""
    ids = np.asarray(cls_logits).argmax(axis=-3).astype(np.uint8)
    ids[ids == C.NUM_CLASSES - 1] = C.BACKGROUND
    return ids


def lane_ids(conf, cls) -> np.ndarray:
    """The id map of the lane cells: ``cls`` where ``conf > 0.5``, 255 elsewhere (uint8; the conf_cls_idx rule)."""
    return np.where(lane_cells(conf), np.asarray(cls, np.uint8), np.uint8(C.BACKGROUND)).astype(np.uint8)


def decode(conf_prob, cls_logits=None, cls_idx=None) -> dict[str, np.ndarray]:
    """Network output -> the benchmark's maps (docs/benchmark.md), all (144, 144) uint8.

    Args:
        conf_prob: (144, 144) lane probability (after sigmoid).
        cls_logits: optional (7, 144, 144) class scores, background last.
        cls_idx: optional ``class_ids(cls_logits)`` when the caller decoded them already (used as given).

    Returns:
        {"conf_pred": conf > 0.5 as 0/1} plus, with logits, "cls_idx" (argmax, background -> 255),
        "conf_by_cls" (cls_idx != 255 as 0/1) and "conf_cls_idx" (cls_idx, 255 where conf_pred is 0).
    """
    conf_prob = np.asarray(conf_prob)
    if conf_prob.shape != _SHAPE:
        raise ValueError(f"conf has shape {conf_prob.shape}, expected {_SHAPE}")
    out = {"conf_pred": lane_cells(conf_prob).astype(np.uint8)}
    if cls_logits is not None:
        cls_logits = np.asarray(cls_logits)
        if cls_logits.shape != _LOGITS_SHAPE:
            raise ValueError(f"cls_logits has shape {cls_logits.shape}, expected {_LOGITS_SHAPE}")
        idx = class_ids(cls_logits) if cls_idx is None else np.asarray(cls_idx, np.uint8)
        out["cls_idx"] = idx
        out["conf_by_cls"] = (idx != C.BACKGROUND).astype(np.uint8)
        out["conf_cls_idx"] = lane_ids(conf_prob, idx)
    return out


def _as_float32(name: str, a: np.ndarray, shape: tuple, where: str, decide) -> np.ndarray:
    """``a`` as float32: float32 as is; another float dtype (numpy's default float64) cast when the cast changes no
    decision ``decide(a)`` of the benchmark (conf > 0.5, the argmax of the logits); else a ValueError saying to cast."""
    if a.shape != shape or not (a.dtype == np.float32 or np.issubdtype(a.dtype, np.floating)):
        raise ValueError(
            f"{where}: {name} is {a.dtype} {a.shape}, expected float32 {shape} (cast with {name}.astype(np.float32))"
        )
    if a.dtype == np.float32:
        return a
    b = a.astype(np.float32)
    with np.errstate(invalid="ignore"):
        changed = int(np.count_nonzero(decide(a) != decide(b)))
    if changed:
        raise ValueError(
            f"{where}: {name} is {a.dtype}, and rounding it to float32 changes {changed} decoded cells; "
            f"cast it to float32 yourself ({name}.astype(np.float32)) as you mean it to be scored"
        )
    return b


def check_prediction(arrays: dict, where: str) -> dict[str, np.ndarray]:
    """Validate the arrays of a prediction (shapes, dtypes, values); ValueError starting with ``where``.

    numpy's default dtypes are accepted where the values fit: a float64 (any float) conf or cls_logits is cast to
    float32 when that changes no decoded cell, an int64 (any integer) cls to uint8 when its ids are 0..5 / 255.
    Anything else is refused with a message saying what to cast to.

    Returns:
        {"conf", "cls"[, "cls_logits"]}: the arrays as float32 / uint8, other keys dropped.
    """
    for key in ("conf", "cls"):
        if key not in arrays:
            raise ValueError(f"{where}: no {key!r} array (found {sorted(arrays)}); expected conf and cls")
    conf, cls = np.asarray(arrays["conf"]), np.asarray(arrays["cls"])
    floating = conf.shape == _SHAPE and np.issubdtype(conf.dtype, np.floating)
    if floating and not (np.isfinite(conf).all() and conf.min() >= 0 and conf.max() <= 1):
        raise ValueError(f"{where}: conf must be probabilities in [0, 1], found range [{conf.min()}, {conf.max()}]")
    conf = _as_float32("conf", conf, _SHAPE, where, lambda a: a > CONF_THRESHOLD)
    integer = np.issubdtype(cls.dtype, np.integer) and cls.dtype != np.bool_
    if cls.shape != _SHAPE or not integer:
        raise ValueError(
            f"{where}: cls is {cls.dtype} {cls.shape}, expected uint8 {_SHAPE} (cast with cls.astype(np.uint8))"
        )
    bad = np.setdiff1d(np.unique(cls), _VALID_IDS)
    if len(bad):
        raise ValueError(f"{where}: cls holds ids {bad[:8].tolist()}, expected 0..5 or 255")
    cls = cls.astype(np.uint8, copy=False)
    out = {"conf": conf, "cls": cls}
    logits = arrays.get("cls_logits")
    if logits is not None:
        logits = np.asarray(logits)
        if logits.shape == _LOGITS_SHAPE and np.issubdtype(logits.dtype, np.floating) and not np.isfinite(logits).all():
            raise ValueError(f"{where}: cls_logits holds non-finite values")
        logits = _as_float32("cls_logits", logits, _LOGITS_SHAPE, where, lambda a: np.argmax(a, axis=0))
        if not np.isfinite(logits).all():
            raise ValueError(f"{where}: cls_logits holds non-finite values")
        out["cls_logits"] = logits
    return out


def write_prediction(path: str | os.PathLike, conf, cls, cls_logits=None, overwrite: bool = True) -> Path:
    """Write ``PRED/<ts>.npz`` (compressed): conf float32 (144, 144), cls uint8 (144, 144), optional cls_logits.

    Other float conf/logits are cast to float32 and integer cls to uint8 when the values fit (check_prediction).
    """
    path = Path(path)
    arrays = {"conf": np.asarray(conf), "cls": np.asarray(cls)}
    if cls_logits is not None:
        arrays["cls_logits"] = np.asarray(cls_logits)
    arrays = check_prediction(arrays, str(path))
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return atomic_write_bytes(path, buf.getvalue(), overwrite=overwrite)


# The arrays a prediction file holds: (dtype, shape) as its npy headers must declare them.
_MEMBERS = {"conf": ("<f4", _SHAPE), "cls": ("|u1", _SHAPE), "cls_logits": ("<f4", _LOGITS_SHAPE)}
_NPY_HEADER_MAX = 10_000  # numpy's own limit on an npy header


def _member_dtype_ok(found: np.dtype, expected: np.dtype) -> bool:
    """The expected dtype, or another plain numpy number of at most 8 bytes (numpy's default float64 or int64, which
    check_prediction casts when the values fit, or names the cast): never an object, string or structured array,
    so the array read is at most 8 bytes a value."""
    if found == expected:
        return True
    return found.kind in "fiu" and found.itemsize <= 8 and found.fields is None and not found.hasobject


def _read_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, where: str) -> np.ndarray:
    """One array of a prediction npz, its npy header (dtype, shape) and the member's declared size checked before
    the array is read."""
    key = info.filename.removesuffix(".npy")
    descr, shape = _MEMBERS[key]
    with zf.open(info) as f:
        version = np.lib.format.read_magic(f)
        if version not in ((1, 0), (2, 0)):
            raise ValueError(f"{where}: {info.filename}: npy format version {version}, expected 1.0 or 2.0")
        read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        found_shape, fortran, dtype = read_header(f, max_header_size=_NPY_HEADER_MAX)
        if tuple(found_shape) != shape or not _member_dtype_ok(dtype, np.dtype(descr)) or fortran:
            order = " (Fortran order)" if fortran else ""
            raise ValueError(
                f"{where}: {key} is {dtype} {tuple(found_shape)}{order} (its npy header), expected "
                f"{np.dtype(descr)} {shape}"
            )
        expected = f.tell() + int(np.prod(shape)) * dtype.itemsize
    if info.file_size != expected:
        raise ValueError(
            f"{where}: {info.filename} declares {info.file_size:,} bytes, expected {expected:,} "
            f"(an npy of {dtype} {shape})"
        )
    with zf.open(info) as f:
        return np.lib.format.read_array(f, allow_pickle=False)


def read_prediction(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read and validate a prediction file: {"conf", "cls"[, "cls_logits"]}.

    Only those members are read, each after its declared size and npy header (dtype and shape) are checked, so a
    small file cannot make this allocate more than the arrays a prediction holds (other members are not read).

    Raises:
        FileNotFoundError: no such file.
        ValueError: not an npz, or arrays of the wrong shape, dtype or values (message names the file).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: prediction file not found")
    try:
        with zipfile.ZipFile(path) as zf:
            members = {info.filename: info for info in zf.infolist()}
            arrays = {
                key: _read_member(zf, members[f"{key}.npy"], str(path)) for key in _MEMBERS if f"{key}.npy" in members
            }
            found = sorted(name.removesuffix(".npy") for name in members)
    except (OSError, zipfile.BadZipFile, EOFError, KeyError) as exc:
        raise ValueError(f"{path}: not a readable .npz prediction ({exc})") from None
    except ValueError as exc:
        if str(exc).startswith(str(path)):
            raise
        raise ValueError(f"{path}: not a readable .npz prediction ({exc})") from None
    for key in ("conf", "cls"):
        if key not in arrays:
            raise ValueError(f"{path}: no {key!r} array (found {found}); expected conf and cls")
    return check_prediction(arrays, str(path))


_SEPARATED_TS = re.compile(r"^(?P<sec>[0-9]{1,6})[._-](?P<ns>[0-9]{1,9})$")


def near_misses(pred_dir: str | os.PathLike, wanted) -> dict[str, str]:
    """Files of ``pred_dir`` that look meant for a wanted time string but are not named ``<ts>.npz``: another case
    of the suffix (``.NPZ``), an unpadded time string (``193285334095.npz`` for 000193285334095), seconds and
    nanoseconds apart (``193.285334095.npz``, ``193_285334095.npz``). {ts: the file's name}, the first found."""
    wanted = set(wanted)
    out: dict[str, str] = {}
    try:
        entries = sorted(e.name for e in os.scandir(pred_dir))
    except OSError:
        return out
    for name in entries:
        stem = name[: -len(".npz")] if name.lower().endswith(".npz") else name.rsplit(".", 1)[0]
        candidates = []
        m = _SEPARATED_TS.match(stem)
        if m:
            candidates.append(m["sec"].zfill(6) + m["ns"].zfill(9))
        digits = re.sub(r"[^0-9]", "", stem)
        if digits and len(digits) <= 15:
            candidates.append(digits.zfill(15))
        for ts in candidates:
            if ts in wanted and name != f"{ts}.npz":
                out.setdefault(ts, name)
                break
    return out
