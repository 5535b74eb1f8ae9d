"""K-Lane's pickled arrays: pillar tensor, label, bev_image and bev_image_label (docs/format.md).

Unpickling runs arbitrary code for arbitrary pickles, so the reader only resolves the numpy globals that
pickled arrays need; anything else (a torch tensor, a class of some other package) is refused with a clear
error instead of being imported. A file larger than its kind can plausibly be is refused before it is read
(``MAX_PICKLE_BYTES``), and a pickle that asks for more memory than exists gets a ValueError, not a crash.
Files are written with pickle protocol 4 (any Python 3 reader with numpy).
"""

from __future__ import annotations

import codecs
import io
import math
import os
import pickle
from pathlib import Path
from typing import NamedTuple

import numpy as np

from klane.atomic import atomic_write
from klane.constants import (
    BEV_IMAGE_LEGACY_RGB,
    BEV_IMAGE_RELEASED,
    GRID_ROWS,
    LABEL_COLS,
    LABEL_IMAGE_COLS,
    LABEL_IMAGE_LEGACY_RGB,
    LABEL_IMAGE_RELEASED,
    LABEL_IMAGE_ROWS,
    LEGACY_LABEL_IMAGE_COLOURS_RGB,
    NUM_PILLARS,
    PILLAR_FEATURES,
    PILLAR_GRID,
    POINTS_PER_PILLAR,
    TOOL_LANE_COLOURS_BGR,
)
from klane.io.files import read_regular
from klane.io.labels_check import _grid_value_problems, validate_label_array

PICKLE_PROTOCOL = 4
LABEL_SHAPE = (GRID_ROWS, LABEL_COLS)
BEV_IMAGE_SHAPE = (LABEL_IMAGE_ROWS, LABEL_IMAGE_COLS, 3)
PILLARS_SHAPE = (NUM_PILLARS, POINTS_PER_PILLAR, PILLAR_FEATURES)
INDICES_SHAPE = (NUM_PILLARS, 3)
# Largest plausible file of each kind, about 3x (pillars: 3x at float32, 1.7x at float64) the real size.
MAX_PICKLE_BYTES = {"label": 1 << 20, "bev_image": 16 << 20, "pillars": 64 << 20}
_DEFAULT_MAX_BYTES = 64 << 20
# The pillar index rows are (0, x_cell, y_cell) with cells 0..144 (144: a point on the far or left ROI edge).
_MAX_PILLAR_CELL = PILLAR_GRID

# The largest legitimate K-Lane pickle is the pillar tensor, (1, 20736, 32, 7) float32: 18.6 MB. No array of any
# kind may take more than 4x that (a float64 tensor takes 2x), and one load builds at most 4x the file's bytes plus
# 1 MiB (arrays, and the bytes protocol 2 decodes with _codecs.encode): a few hundred bytes cannot ask for gigabytes.
PILLAR_TENSOR_BYTES = NUM_PILLARS * POINTS_PER_PILLAR * PILLAR_FEATURES * 4
MAX_ARRAY_BYTES = 4 * PILLAR_TENSOR_BYTES
BUILD_FACTOR, BUILD_SLACK_BYTES = 4, 1 << 20
MAX_SEQUENCE_ITEMS = 1 << 16  # list() / tuple() of something longer is refused (K-Lane pickles hold a pair)

_ARRAY_GLOBALS = {
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy.core.numeric", "_frombuffer"),
    ("numpy._core.numeric", "_frombuffer"),
}
_ALLOWED_GLOBALS = _ARRAY_GLOBALS | {
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("builtins", "tuple"),
    ("builtins", "list"),
    ("_codecs", "encode"),
}
_REFUSED_DTYPE_CLASSES = ("ObjectDType", "StringDType")  # arrays of Python objects: unbounded, and code paths


class _Budget:
    """What one load may still build, in bytes; every constructor the unpickler hands out charges it first."""

    def __init__(self, path: Path, limit: int):
        self.path, self.left = path, limit

    def charge(self, nbytes: int, what: str) -> None:
        if nbytes > MAX_ARRAY_BYTES or nbytes > self.left:
            raise ValueError(
                f"{self.path}: pickle builds {what} of {nbytes} bytes, more than a K-Lane pickle of "
                f"{self.path.stat().st_size} bytes can hold (limit {min(MAX_ARRAY_BYTES, self.left)}); refused "
                "before building it"
            )
        self.left -= nbytes


def _plain_dtype(value, path: Path) -> np.dtype:
    dtype = value if isinstance(value, np.dtype) else np.dtype(value)
    if dtype.hasobject:
        raise ValueError(f"{path}: pickle holds an array of Python objects (dtype {dtype}); expected numbers only")
    return dtype


def _shape_size(shape, path: Path) -> int:
    dims = (shape,) if isinstance(shape, int) else tuple(shape)
    if not all(isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in dims) or len(dims) > 32:
        raise ValueError(f"{path}: pickle gives an array the shape {shape!r}; expected up to 32 sizes >= 0")
    return math.prod(dims)


class _CheckedArray(np.ndarray):
    """What ``_reconstruct`` builds while unpickling: its state (shape, dtype, data) is checked before numpy applies
    it; :func:`_plain` turns it back into a plain ndarray afterwards."""

    _budget: _Budget | None = None

    def __setstate__(self, state):
        budget = type(self)._budget
        if not isinstance(state, tuple) or len(state) not in (4, 5):
            raise ValueError(f"{budget.path}: pickle gives an array a malformed state; expected a numpy array's")
        shape, dtype = state[-4], _plain_dtype(state[-3], budget.path)
        budget.charge(_shape_size(shape, budget.path) * dtype.itemsize, f"an array of shape {shape}")
        super().__setstate__(state)


def _plain(obj):
    """The unpickled object with every checked array as a plain ndarray (tuples and lists of them kept)."""
    if isinstance(obj, _CheckedArray):
        return obj.view(np.ndarray)
    if isinstance(obj, (tuple, list)):
        return type(obj)(_plain(item) for item in obj)
    return obj


class _NumpyUnpickler(pickle.Unpickler):
    """Resolves only the numpy globals pickled arrays need, each checked before it builds anything: no object
    dtypes, array sizes against the budget, ``_codecs.encode`` only as protocol 2 decodes bytes (latin-1)."""

    def __init__(self, file, path: Path, budget: _Budget):
        super().__init__(file)
        self._path, self._budget = path, budget
        self._array = type("_CheckedArray", (_CheckedArray,), {"_budget": budget})

    def find_class(self, module: str, name: str):
        # Exact names only: protocol 4 resolves a dotted name attribute by attribute, so an allowed module
        # with a dotted name (numpy.dtypes + "__builtins__.get") would reach eval.
        dtype_class = module == "numpy.dtypes" and name.endswith("DType") and name not in _REFUSED_DTYPE_CLASSES
        if not ((module, name) in _ALLOWED_GLOBALS or dtype_class) or not name.isidentifier():
            raise ValueError(f"{self._path}: pickle references {module}.{name}; only numpy arrays are accepted")
        found = super().find_class(module, name)
        if name == "scalar":
            return lambda dtype, *args: found(_plain_dtype(dtype, self._path), *args)
        checked = {
            "_reconstruct": self._reconstruct,
            "_frombuffer": self._frombuffer,
            "dtype": self._dtype,
            "encode": self._encode,
            "list": self._sequence(list),
            "tuple": self._sequence(tuple),
        }
        return checked.get(name, found) if (module, name) in _ALLOWED_GLOBALS else found

    def _reconstruct(self, subtype, shape, dtype):
        if subtype is not np.ndarray:
            raise ValueError(f"{self._path}: pickle reconstructs a {subtype!r}; only numpy arrays are accepted")
        dtype = _plain_dtype(dtype, self._path)
        self._budget.charge(_shape_size(shape, self._path) * dtype.itemsize, f"an array of shape {shape}")
        return np.ndarray.__new__(self._array, shape, dtype)

    def _frombuffer(self, buf, dtype, shape, order):
        dtype = _plain_dtype(dtype, self._path)
        self._budget.charge(_shape_size(shape, self._path) * dtype.itemsize, f"an array of shape {shape}")
        return np.frombuffer(buf, dtype).reshape(shape, order=order)

    def _dtype(self, *args):
        return _plain_dtype(np.dtype(*args), self._path)

    def _encode(self, obj, encoding: str = "utf-8", errors: str = "strict"):
        """Protocol 2 stores bytes as ``_codecs.encode(text, 'latin1')``; any other codec (hex doubles the size at
        every nesting level) is refused."""
        if not isinstance(obj, str) or codecs.lookup(encoding).name != "iso8859-1":
            raise ValueError(f"{self._path}: pickle decodes data with {encoding!r}; expected latin1 (protocol 2)")
        self._budget.charge(len(obj), "bytes")
        return codecs.encode(obj, "latin1", errors)

    def _sequence(self, kind):
        def build(items=()):
            if not isinstance(items, (list, tuple)) or len(items) > MAX_SEQUENCE_ITEMS:
                raise ValueError(f"{self._path}: pickle builds a {kind.__name__} from a {type(items).__name__}")
            return kind(items)

        return build


def load_pickle(path: str | os.PathLike, max_bytes: int = _DEFAULT_MAX_BYTES):
    """Unpickle a file that holds numpy arrays (and tuples/lists of them) only.

    What the pickle builds is bounded before it is built: arrays of Python objects are refused, and all arrays and
    decoded bytes together may take at most ``BUILD_FACTOR`` x the file's size (plus 1 MiB), no array more than
    ``MAX_ARRAY_BYTES``.

    Args:
        max_bytes: refuse a larger file without reading it.

    Raises:
        ValueError: empty, too large, not a pickle, truncated, it references anything but numpy arrays, or it asks
            for more memory than its size allows (always naming the file).
    """
    path = Path(path)
    raw = read_regular(path, max_bytes)
    if not raw:
        raise ValueError(f"{path}: empty file, expected a pickle of numpy arrays")
    budget = _Budget(path, BUILD_FACTOR * len(raw) + BUILD_SLACK_BYTES)
    try:
        return _plain(_NumpyUnpickler(io.BytesIO(raw), path, budget).load())
    except ValueError as exc:
        if str(exc).startswith(str(path)):
            raise
        raise ValueError(f"{path}: not a valid pickle of numpy arrays ({exc})") from None
    except (MemoryError, OverflowError):
        raise ValueError(f"{path}: not a valid pickle of numpy arrays (it asks for more memory than exists)") from None
    except Exception as exc:  # noqa: BLE001 - with only numpy's constructors reachable, any failure is the file's
        detail = f"{type(exc).__name__}: {exc}"
        raise ValueError(f"{path}: not a valid pickle of numpy arrays (truncated or corrupt: {detail})") from None


def _dump(path: str | os.PathLike, obj, overwrite: bool) -> Path:
    # Pickled straight into the file: the bytes pickle.dumps gives, without another copy of an 18 MB tensor.
    return atomic_write(path, lambda f: pickle.dump(obj, f, protocol=PICKLE_PROTOCOL), overwrite=overwrite)


def _require_array(obj, path: Path, what: str, shape: tuple, dtype: np.dtype | None) -> np.ndarray:
    if not isinstance(obj, np.ndarray):  # a file's content, not a caller's argument: ValueError
        raise ValueError(f"{path}: {what} is a {type(obj).__name__}, expected a numpy array of shape {shape}")  # noqa: TRY004
    if obj.shape != shape:
        raise ValueError(f"{path}: {what} has shape {obj.shape}, expected {shape}")
    if dtype is not None and obj.dtype != dtype:
        raise ValueError(f"{path}: {what} has dtype {obj.dtype}, expected {np.dtype(dtype)}")
    return obj


# ----------------------------------------------------------------------------------------------- pillar tensor


def read_pillars(path: str | os.PathLike, strict: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Read a pillar-tensor pickle (bev_tensor_<ts>.pickle).

    Args:
        strict: require exactly what the published loader reads (``klane check``): the leading batch
            dimension of 1 on both arrays and float32 pillars.

    Returns:
        pillars: (20736, 32, 7) float32 (another float dtype in the file is converted), the seven point
            features of up to 32 points per pillar.
        indices: (20736, 3) int32 rows (0, x_cell, y_cell).
    The stored pair carries a leading batch dimension of 1, which is dropped (a file without it is accepted
    unless ``strict``).
    """
    path = Path(path)
    obj = load_pickle(path, MAX_PICKLE_BYTES["pillars"])
    if not isinstance(obj, (tuple, list)) or len(obj) != 2:
        raise ValueError(f"{path}: expected a pickled pair (pillars, indices), found {type(obj).__name__}")
    pillars, indices = obj
    for name, arr, shape in (("pillars", pillars, PILLARS_SHAPE), ("indices", indices, INDICES_SHAPE)):
        allowed = ((1, *shape),) if strict else (shape, (1, *shape))
        if not isinstance(arr, np.ndarray):
            raise ValueError(f"{path}: {name} is a {type(arr).__name__}, expected a numpy array")  # noqa: TRY004
        if arr.shape not in allowed:
            raise ValueError(f"{path}: {name} has shape {arr.shape}, expected {(1, *shape)}")
    if pillars.dtype.kind != "f" or (strict and pillars.dtype != np.float32):
        raise ValueError(f"{path}: pillars have dtype {pillars.dtype}, expected float32")
    if indices.dtype.kind not in "iu":
        raise ValueError(f"{path}: indices have dtype {indices.dtype}, expected an integer type")
    # Other float widths (a float64 tensor) are converted rather than refused: the values are still valid.
    return (
        pillars.reshape(PILLARS_SHAPE).astype(np.float32, copy=False),
        indices.reshape(INDICES_SHAPE).astype(np.int32, copy=False),
    )


def pillar_problems(pillars: np.ndarray, indices: np.ndarray) -> list[str]:
    """What is wrong with a pillar tensor's values; empty when the published encoder can use it.

    Args:
        pillars: (20736, 32, 7) float point features.
        indices: (20736, 3) integer rows (0, x_cell, y_cell).

    Returns:
        One message per kind of problem: non-finite features, index rows with a first value other than 0 or
        a cell outside 0..144.
    """
    problems = []
    bad = ~np.isfinite(pillars).all(axis=(1, 2))  # (20736,) pillars holding a NaN or inf
    if bad.any():
        problems.append(
            f"{int(bad.sum())} pillar(s) hold NaN or infinite features (first: pillar {int(np.argmax(bad))})"
        )
    cells = indices[:, 1:]
    wrong = (indices[:, 0] != 0) | (cells < 0).any(axis=1) | (cells > _MAX_PILLAR_CELL).any(axis=1)
    if wrong.any():
        k = int(np.argmax(wrong))
        problems.append(
            f"{int(wrong.sum())} pillar index row(s) outside (0, 0..{_MAX_PILLAR_CELL}, 0..{_MAX_PILLAR_CELL}) "
            f"(first: row {k} = {tuple(int(v) for v in indices[k])})"
        )
    return problems


def write_pillars(path: str | os.PathLike, pillars: np.ndarray, indices: np.ndarray, overwrite: bool = True) -> Path:
    """Write a pillar-tensor pickle: the pair (pillars (1, 20736, 32, 7) float32, indices (1, 20736, 3) int32)."""
    pillars = np.asarray(pillars)
    indices = np.asarray(indices)
    if pillars.shape not in (PILLARS_SHAPE, (1, *PILLARS_SHAPE)):
        raise ValueError(f"{path}: pillars have shape {pillars.shape}, expected {PILLARS_SHAPE}")
    if indices.shape not in (INDICES_SHAPE, (1, *INDICES_SHAPE)):
        raise ValueError(f"{path}: indices have shape {indices.shape}, expected {INDICES_SHAPE}")
    pair = (
        np.ascontiguousarray(pillars, dtype=np.float32).reshape(1, *PILLARS_SHAPE),
        np.ascontiguousarray(indices, dtype=np.int32).reshape(1, *INDICES_SHAPE),
    )
    return _dump(path, pair, overwrite)


# ------------------------------------------------------------------------------------------------------- label


def read_label(path: str | os.PathLike, validate: bool = False) -> np.ndarray:
    """Read a label pickle: (144, 150) uint8 (grid columns 0..143, existence columns 144..149).

    Shape, dtype and the value set (lane ids 0..5 or 255 in the grid) are always checked; ``validate``
    also checks the existence columns against the grid (:func:`validate_label_array`).

    Raises:
        ValueError: wrong type, shape, dtype or values, naming the file.
    """
    path = Path(path)
    label = _require_array(load_pickle(path, MAX_PICKLE_BYTES["label"]), path, "label", LABEL_SHAPE, np.dtype(np.uint8))
    problems = validate_label_array(label) if validate else _grid_value_problems(label)
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise ValueError(f"{path}: invalid label: {problems[0]}{more}")
    return label


def write_label(path: str | os.PathLike, label: np.ndarray, overwrite: bool = False) -> Path:
    """Write a label pickle; refuses to replace an existing label unless ``overwrite``.

    Raises:
        ValueError: shape/dtype wrong or the label breaks its invariants.
        FileExistsError: the file exists and ``overwrite`` is False.
    """
    label = np.asarray(label)
    if label.shape != LABEL_SHAPE:
        raise ValueError(f"{path}: label has shape {label.shape}, expected {LABEL_SHAPE}")
    if label.dtype != np.uint8:
        raise ValueError(f"{path}: label has dtype {label.dtype}, expected uint8")
    problems = validate_label_array(label)
    if problems:
        raise ValueError(f"{path}: refusing to write an invalid label: {problems[0]}")
    return _dump(path, np.ascontiguousarray(label), overwrite)


# --------------------------------------------------------------------------------------------------- bev images


BEV_RASTER_SHAPE = (LABEL_IMAGE_ROWS, LABEL_IMAGE_COLS)
_TOOL_COLOURS = np.asarray(TOOL_LANE_COLOURS_BGR, dtype=np.uint8)
_LEGACY_COLOURS = np.asarray(LEGACY_LABEL_IMAGE_COLOURS_RGB, dtype=np.uint8)


# The functional form keeps real (not string) annotations, which the API reference resolves.
BevImage = NamedTuple("BevImage", [("image", np.ndarray), ("form", str)])  # noqa: UP014
BevImage.__doc__ = """A bev_image as read: ``image`` and the ``form`` met.

``form`` "released" (klane.constants.BEV_IMAGE_RELEASED): (1152, 576) float32 raw intensity raster, the
published pre-processor's ``bev_f`` and what klane writes. "klane-rgb" (BEV_IMAGE_LEGACY_RGB): the
(1152, 576, 3) uint8 picture klane wrote before (``klane upgrade`` rewrites it in the released form).
"""


def _read_image(path: str | os.PathLike, what: str) -> np.ndarray:
    path = Path(path)
    return _require_array(load_pickle(path, MAX_PICKLE_BYTES["bev_image"]), path, what, BEV_IMAGE_SHAPE, np.uint8)


def _write_array(
    path: str | os.PathLike, arr: np.ndarray, what: str, shape: tuple, dtype: type, overwrite: bool
) -> Path:
    arr = np.asarray(arr)
    if arr.shape != shape:
        raise ValueError(f"{path}: {what} has shape {arr.shape}, expected {shape}")
    if arr.dtype != dtype:
        raise ValueError(f"{path}: {what} has dtype {arr.dtype}, expected {np.dtype(dtype)}")
    return _dump(path, np.ascontiguousarray(arr), overwrite)


def read_bev_image(path: str | os.PathLike) -> BevImage:
    """Read a bev_image pickle in either form (:class:`BevImage` says which).

    Raises:
        ValueError: neither a (1152, 576) float32 raster nor a (1152, 576, 3) uint8 picture (names the file).
    """
    path = Path(path)
    obj = load_pickle(path, MAX_PICKLE_BYTES["bev_image"])
    if isinstance(obj, np.ndarray) and obj.shape == BEV_RASTER_SHAPE and obj.dtype == np.float32:
        return BevImage(obj, BEV_IMAGE_RELEASED)
    if isinstance(obj, np.ndarray) and obj.shape == BEV_IMAGE_SHAPE and obj.dtype == np.uint8:
        return BevImage(obj, BEV_IMAGE_LEGACY_RGB)
    got = f"shape {obj.shape}, dtype {obj.dtype}" if isinstance(obj, np.ndarray) else f"a {type(obj).__name__}"
    raise ValueError(
        f"{path}: bev_image has {got}; expected the released {BEV_RASTER_SHAPE} float32 intensity raster "
        f"(or the older klane {BEV_IMAGE_SHAPE} uint8 picture)"
    )


def write_bev_image(path: str | os.PathLike, raster: np.ndarray, overwrite: bool = True) -> Path:
    """Write a bev_image pickle in the released form: (1152, 576) float32 raw intensity
    (klane.geometry.bev.bev_image_raster)."""
    return _write_array(path, raster, "bev_image", BEV_RASTER_SHAPE, np.float32, overwrite)


def read_bev_image_label(path: str | os.PathLike) -> np.ndarray:
    """Read a bev_image_label pickle: (1152, 576, 3) uint8 drawing of the lanes (:func:`label_image_form` tells
    the released BGR tool colours from the RGB visualisation colours older klane wrote)."""
    return _read_image(path, "bev_image_label")


def write_bev_image_label(path: str | os.PathLike, img: np.ndarray, overwrite: bool = False) -> Path:
    """Write a bev_image_label pickle; refuses to replace an existing one unless ``overwrite``."""
    return _write_array(path, img, "bev_image_label", BEV_IMAGE_SHAPE, np.uint8, overwrite)


def _colour_codes(colours: np.ndarray) -> np.ndarray:
    return (colours[..., 0].astype(np.int64) << 16) | (colours[..., 1].astype(np.int64) << 8) | colours[..., 2]


def label_image_form(image: np.ndarray) -> str | None:
    """Which palette a (1152, 576, 3) uint8 bev_image_label is drawn in.

    Returns:
        "released" (klane.constants.LABEL_IMAGE_RELEASED): only black and the tool's BGR lane colours (an
        all-black image too); "klane-rgb" (LABEL_IMAGE_LEGACY_RGB): black and the visualisation colours older
        klane wrote in RGB; None: any other colour (neither palette).
    """
    codes = np.unique(_colour_codes(np.asarray(image).reshape(-1, 3)))
    codes = codes[codes != 0]
    if np.isin(codes, _colour_codes(_TOOL_COLOURS)).all():
        return LABEL_IMAGE_RELEASED
    if np.isin(codes, _colour_codes(_LEGACY_COLOURS)).all():
        return LABEL_IMAGE_LEGACY_RGB
    return None


def upgrade_label_image(image: np.ndarray) -> np.ndarray:
    """An older klane bev_image_label (RGB visualisation colours) in the released palette: every pixel of lane k's
    old colour takes the tool's BGR colour of lane k, pixel for pixel (nothing redrawn); black stays black.

    Raises:
        ValueError: the image holds a colour of neither palette (nothing is guessed).
    """
    image = np.asarray(image)
    form = label_image_form(image)
    if form == LABEL_IMAGE_RELEASED:
        return image.copy()
    if form is None:
        raise ValueError("label image holds colours of neither the labelling tool's nor older klane's lane palette")
    out = np.zeros_like(image)
    code = _colour_codes(image)
    for old, new in zip(_LEGACY_COLOURS, _TOOL_COLOURS):
        out[code == _colour_codes(old)] = new
    return out
