"""PCL PCD v0.7 point clouds: read ASCII, binary and binary_compressed; write all three.

``read_pcd`` returns a numpy structured array whose fields are the file's fields in file order. ASCII float
fields parse to float64 (the published devkit computes with Python floats); integer fields keep their
integer dtype; binary files keep the stored dtypes. ``write_pcd`` writes the recorder's 11-line header and
formats ASCII values as PCL's ``savePCDFileASCII`` does (C++ stream precision 8: ``%.8g``, ints as ints).
"""

from __future__ import annotations

import io
import os
import struct
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from klane.atomic import atomic_write_bytes
from klane.io.files import open_regular
from klane.io.lzf import lzf_compress, lzf_decompress
from klane.io.pcd_ascii import ascii_body, ascii_value
from klane.io.pcd_header import (
    _DATA_KINDS,
    _MAX_HEADER_BYTES,
    DEFAULT_MAX_POINTS,
    PcdHeader,
    _parse_header,
    check_ascii_size,
    check_compressed_sizes,
    check_pcd_limits,
    read_pcd_header,
)

__all__ = [
    "DEFAULT_MAX_POINTS",
    "PcdHeader",
    "ascii_value",
    "check_pcd_quick",
    "encode_ascii_pcd",
    "encode_pcd",
    "read_pcd",
    "read_pcd_header",
    "write_pcd",
]


def read_pcd(
    path: str | os.PathLike, fields: Sequence[str] | None = None, max_points: int | None = DEFAULT_MAX_POINTS
) -> np.ndarray:
    """Read a PCD file (ASCII, binary or binary_compressed).

    Memory stays bounded by what the header may claim: the header is checked against ``max_points`` before
    any point data is read, and only the bytes the header accounts for are read.

    Args:
        path: the .pcd file.
        fields: names to keep, in the order given (an error names the file when one is missing); None keeps
            every field in file order.
        max_points: refuse a file that claims more points than this (or more than this many 32-byte points
            of data); None reads any size (trusted files only).

    Returns:
        (N,) structured array, one named field per PCD field (a field with COUNT > 1 is a subarray).
        ASCII float fields are float64; integer fields and binary data keep their stored dtypes.

    Raises:
        ValueError: empty, truncated, malformed, inconsistent or implausibly large file (names the file,
            expected vs found).
    """
    path = Path(path)
    with open_regular(path) as f:
        head = f.read(_MAX_HEADER_BYTES)
        if not head:
            raise ValueError(f"{path}: empty file, expected a PCD header")
        header = _parse_header(head, path)
        check_pcd_limits(header, path, max_points)
        body_size = os.fstat(f.fileno()).st_size - header.data_offset
        f.seek(header.data_offset)
        if header.data == "ascii":
            check_ascii_size(header, body_size, path)
            points = _read_ascii(f.read(), header, path)
        elif header.data == "binary":
            points = _read_binary(f, header, path)
        else:
            points = _read_compressed(f, header, path)
    return select_fields(points, fields, path)


def select_fields(points: np.ndarray, fields: Sequence[str] | None, path: Path | str = "points") -> np.ndarray:
    """Keep only ``fields`` (in that order) of a structured array, as a packed copy."""
    padding = [n for n in points.dtype.names if n.startswith("_pad")]
    if fields is None:
        if not padding:
            return points
        fields = [n for n in points.dtype.names if n not in padding]
    missing = [f for f in fields if f not in points.dtype.names]
    if missing:
        raise ValueError(f"{path}: no field(s) {', '.join(missing)}; the file has {', '.join(points.dtype.names)}")
    out = np.empty(points.shape, dtype=[(f, points.dtype.fields[f][0]) for f in fields])
    for f in fields:
        out[f] = points[f]
    return out


def _count_lines(body: bytes) -> tuple[int, bool]:
    """Number of data lines and whether the last one lacks its newline."""
    n = body.count(b"\n")
    partial = bool(body) and not body.endswith(b"\n") and bool(body[body.rfind(b"\n") + 1 :].strip())
    return n + partial, partial


def _read_ascii(body: bytes, header: PcdHeader, path: Path) -> np.ndarray:
    dtype = header.ascii_dtype()
    n_lines, partial = _count_lines(body)
    if n_lines != header.points and body.count(b"\n\n") + body.count(b"\r\n\r\n"):
        n_lines = sum(1 for line in body.splitlines() if line.strip())  # blank lines: count exactly
    if n_lines != header.points:
        extra = " (the last line is cut off)" if partial else ""
        raise ValueError(f"{path}: expected {header.points} points, found {n_lines}{extra}")
    if header.points == 0:
        return np.empty(0, dtype=dtype)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            points = np.loadtxt(io.BytesIO(body), dtype=dtype, comments=None, ndmin=1)
    except ValueError:
        raise ValueError(f"{path}: {_first_bad_ascii_line(body, header)}") from None
    if len(points) != header.points:
        raise ValueError(f"{path}: expected {header.points} points, found {len(points)}")
    return points


def _first_bad_ascii_line(body: bytes, header: PcdHeader) -> str:
    """Slow path, only after a parse failure: describe the first bad data line."""
    per_point = header.values_per_point
    kinds = [t for t, c in zip(header.types, header.counts) for _ in range(c)]
    names = [n for n, c in zip(header.fields, header.counts) for _ in range(c)]
    for k, line in enumerate(body.split(b"\n")):
        tokens = line.split()
        if not tokens:
            continue
        where = f"line {header.header_lines + k + 1} (point {k + 1})"
        if len(tokens) != per_point:
            return f"{where}: expected {per_point} values, found {len(tokens)}"
        for token, kind, name in zip(tokens, kinds, names):
            try:
                value = float(token) if kind == "F" else int(token)
            except ValueError:
                return f"{where}: {token.decode(errors='replace')!r} is not a valid {kind} value for field {name!r}"
            size = header.sizes[header.fields.index(name)]
            if kind != "F" and not _int_fits(value, kind, size):
                return f"{where}: {value} does not fit field {name!r} (TYPE {kind} SIZE {size})"
    return "malformed ASCII data"


def _int_fits(value: int, kind: str, size: int) -> bool:
    info = np.iinfo(np.dtype(f"{'i' if kind == 'I' else 'u'}{size}"))
    return info.min <= value <= info.max


def _read_binary(f, header: PcdHeader, path: Path) -> np.ndarray:
    dtype = header.binary_dtype()
    need = header.points * dtype.itemsize
    buffer = bytearray(need)  # bounded by check_pcd_limits; a writable buffer saves a copy
    got = f.readinto(buffer)
    if got < need:
        found = got // dtype.itemsize if dtype.itemsize else 0
        raise ValueError(
            f"{path}: expected {header.points} points ({need} bytes of binary data), found {found} ({got} bytes)"
        )
    return _to_native(np.frombuffer(buffer, dtype=dtype, count=header.points))


def _read_compressed(f, header: PcdHeader, path: Path) -> np.ndarray:
    dtype = header.binary_dtype()
    sizes = f.read(8)
    if len(sizes) < 8:
        raise ValueError(f"{path}: truncated binary_compressed data: {len(sizes)} bytes, expected at least 8")
    compressed_size, raw_size = struct.unpack("<II", sizes)
    check_compressed_sizes(header, compressed_size, raw_size, path)
    compressed = f.read(compressed_size)
    if len(compressed) < compressed_size:
        raise ValueError(
            f"{path}: truncated binary_compressed data: expected {compressed_size} compressed bytes, "
            f"found {len(compressed)}"
        )
    try:
        raw = lzf_decompress(compressed, raw_size)
    except ValueError as exc:
        raise ValueError(f"{path}: corrupt binary_compressed data: {exc}") from None
    del compressed
    # PCL stores binary_compressed data field by field (all x, then all y, ...).
    out = np.empty(header.points, dtype=dtype)
    offset = 0
    for name in dtype.names:
        field_dtype = dtype.fields[name][0]
        out[name] = np.frombuffer(raw, dtype=field_dtype, count=header.points, offset=offset)
        offset += field_dtype.itemsize * header.points
    return _to_native(out)


def _to_native(points: np.ndarray) -> np.ndarray:
    """The points with native byte order fields, writable (a copy only when needed)."""
    if points.flags.writeable and all(points.dtype.fields[n][0].isnative for n in points.dtype.names):
        return points
    native = np.dtype([(n, points.dtype.fields[n][0].newbyteorder("=")) for n in points.dtype.names])
    out = np.empty(points.shape, dtype=native)
    for n in points.dtype.names:
        out[n] = points[n]
    return out


# ---------------------------------------------------------------------------------------------------- writing


def _as_structured(points: np.ndarray | Mapping[str, np.ndarray], float_size: int) -> np.ndarray:
    """The points as a flat structured array with PCD-storable field dtypes."""
    if isinstance(points, Mapping):
        names = list(points)
        columns = [np.asarray(points[n]) for n in names]
        lengths = {len(c) for c in columns}
        if len(lengths) > 1:
            raise ValueError(f"point fields have different lengths: {dict(zip(names, map(len, columns)))}")
    elif isinstance(points, np.ndarray) and points.dtype.names:
        names = list(points.dtype.names)
        flat = points.reshape(-1)
        columns = [flat[n] for n in names]
    else:
        raise TypeError("points must be a structured numpy array or a dict of 1-D arrays")
    specs = []
    for name, col in zip(names, columns):
        if col.dtype.kind == "f":
            dt = np.dtype(f"<f{float_size}")
        elif col.dtype.kind == "b":
            dt = np.dtype("<u1")
        elif col.dtype.kind in "iu":
            dt = col.dtype.newbyteorder("<")
        else:
            raise TypeError(f"field {name!r} has dtype {col.dtype}; PCD stores only numbers")
        if col.ndim == 1:
            specs.append((name, dt))
        elif col.ndim == 2:
            specs.append((name, dt, (col.shape[1],)))
        else:
            raise ValueError(f"field {name!r} must be 1-D (or 2-D for COUNT > 1), got shape {col.shape}")
    n = len(columns[0]) if columns else 0
    out = np.empty(n, dtype=specs)
    with np.errstate(invalid="ignore"):  # a signalling nan's bit pattern, cast to another float size
        for name, col in zip(names, columns):
            out[name] = col
    return out


def _header_text(arr: np.ndarray, data: str, width: int, height: int) -> str:
    fields, sizes, types, counts = [], [], [], []
    for name in arr.dtype.names:
        dt, _ = arr.dtype.fields[name][:2]
        base, shape = (dt.base, dt.shape) if dt.shape else (dt, ())
        fields.append(name)
        sizes.append(str(base.itemsize))
        types.append({"f": "F", "i": "I", "u": "U"}[base.kind])
        counts.append(str(shape[0] if shape else 1))
    return (
        "# .PCD v0.7 - Point Cloud Data file format\n"
        "VERSION 0.7\n"
        f"FIELDS {' '.join(fields)}\n"
        f"SIZE {' '.join(sizes)}\n"
        f"TYPE {' '.join(types)}\n"
        f"COUNT {' '.join(counts)}\n"
        f"WIDTH {width}\n"
        f"HEIGHT {height}\n"
        "VIEWPOINT 0 0 0 1 0 0 0\n"
        f"POINTS {width * height}\n"
        f"DATA {data}\n"
    )


def _ascii_body(arr: np.ndarray, precision: int) -> bytes:
    """One point a line, values separated by one space, as PCL's writeASCII prints them.

    ``"%.{precision}g"`` of each float as a Python float (float32 -> double is exact, as C++ promotes a float
    for ``stream << value``, and ``%.8g`` equals the stream's precision-8 output), ``%d`` of each integer;
    vectorised in :mod:`klane.io.pcd_ascii`, byte-identical to one ``%`` format a line.
    """
    return ascii_body(_ascii_columns(arr), f"%.{precision}g")


def _ascii_columns(arr: np.ndarray) -> list[np.ndarray]:
    """The value columns of a structured array in file order (a COUNT > 1 field gives one column per value)."""
    columns = []
    for name in arr.dtype.names:
        col = arr[name]
        columns.extend([col] if col.ndim == 1 else [col[:, k] for k in range(col.shape[1])])
    return columns


def encode_pcd(
    points: np.ndarray | Mapping[str, np.ndarray],
    data: str = "ascii",
    width: int | None = None,
    height: int | None = None,
    float_size: int = 4,
    precision: int = 8,
) -> bytes:
    """The bytes of a PCD file for ``points`` (see :func:`write_pcd`)."""
    if data not in _DATA_KINDS:
        raise ValueError(f"data={data!r}; choose from {', '.join(_DATA_KINDS)}")
    arr, header = _structured_with_header(points, data, width, height, float_size)
    if data == "ascii":
        return header + _ascii_body(arr, precision)
    if data == "binary":
        return header + arr.tobytes()
    raw = b"".join(np.ascontiguousarray(arr[name]).tobytes() for name in arr.dtype.names)
    compressed = lzf_compress(raw)
    return header + struct.pack("<II", len(compressed), len(raw)) + compressed


def encode_ascii_pcd(
    points: np.ndarray | Mapping[str, np.ndarray],
    width: int | None = None,
    height: int | None = None,
    float_size: int = 4,
    precision: int = 8,
) -> tuple[bytes, np.ndarray]:
    """``encode_pcd(points, "ascii", ...)`` and the points :func:`read_pcd` reads back from those bytes.

    The second result costs little more than the first (the formatter computes it on the way): derived files
    (pillars, BEV images) can be made from exactly what a reader of the .pcd gets, without reading it.

    Returns:
        (file bytes, (N,) structured array: the fields in order, float fields as float64 of their printed text,
        integer fields as stored).
    """
    arr, header = _structured_with_header(points, "ascii", width, height, float_size)
    fields = []
    for name in arr.dtype.names:
        dt = arr.dtype.fields[name][0]
        base = np.dtype(np.float64) if dt.base.kind == "f" else dt.base.newbyteorder("=")
        fields.append((name, base, dt.shape) if dt.shape else (name, base))
    read_back = np.empty(len(arr), dtype=fields)
    parsed = []
    for name in arr.dtype.names:
        col = read_back[name]
        if col.dtype.kind != "f":
            col[...] = arr[name]
        parts = [col] if col.ndim == 1 else [col[:, k] for k in range(col.shape[1])]
        parsed.extend(p if p.dtype.kind == "f" else None for p in parts)
    body = ascii_body(_ascii_columns(arr), f"%.{precision}g", parsed)
    return header + body, read_back


def _structured_with_header(points, data: str, width: int | None, height: int | None, float_size: int):
    if float_size not in (4, 8):
        raise ValueError(f"float_size={float_size}; choose 4 or 8")
    arr = _as_structured(points, float_size)
    n = len(arr)
    if width is None and height is None:
        width, height = n, 1
    elif width is None or height is None:
        width, height = (n // height, height) if width is None else (width, n // width)
    if width * height != n:
        raise ValueError(f"WIDTH x HEIGHT = {width} x {height} does not match {n} points")
    return arr, _header_text(arr, data, width, height).encode("ascii")


def write_pcd(
    path: str | os.PathLike,
    points: np.ndarray | Mapping[str, np.ndarray],
    data: str = "ascii",
    overwrite: bool = True,
    width: int | None = None,
    height: int | None = None,
    float_size: int = 4,
    precision: int = 8,
) -> Path:
    """Write a PCD v0.7 file atomically, in the recorder's 11-line header layout.

    Args:
        path: target .pcd file.
        points: structured array, or a dict of equally long 1-D arrays (x, y, z, intensity, reflectivity, ...).
        data: "ascii" (PCL savePCDFileASCII layout), "binary" or "binary_compressed" (LZF, field by field).
        overwrite: replace an existing file.
        width, height: organised-cloud dimensions (default: N x 1).
        float_size: bytes of float fields (4 as PCL's float fields; 8 keeps doubles).
        precision: significant digits of ASCII floats (PCL uses 8).
    """
    blob = encode_pcd(points, data=data, width=width, height=height, float_size=float_size, precision=precision)
    return atomic_write_bytes(path, blob, overwrite=overwrite)


def check_pcd_quick(
    path: str | os.PathLike,
    expected_points: int | None = None,
    count_lines: bool = True,
    max_points: int | None = DEFAULT_MAX_POINTS,
) -> PcdHeader:
    """Validate a PCD file without parsing every value.

    Checks the header, its size limits (``max_points``, as :func:`read_pcd`), the point count
    (``expected_points`` if given) and the size of the data: for ASCII, the number of lines (``count_lines``;
    reads the file) or else only that the last line has the right number of values; for binary, the byte
    count; for binary_compressed, the size fields.

    Raises:
        ValueError: anything wrong, naming the file, expected vs found.
    """
    path = Path(path)
    header = read_pcd_header(path)
    check_pcd_limits(header, path, max_points)
    if expected_points is not None and header.points != expected_points:
        raise ValueError(f"{path}: header says {header.points} points, expected {expected_points}")
    size = path.stat().st_size
    body_size = size - header.data_offset
    if header.data == "binary":
        need = header.points * header.point_bytes
        if body_size < need:
            found = body_size // header.point_bytes
            raise ValueError(f"{path}: expected {header.points} points, found {found} ({body_size} of {need} bytes)")
    elif header.data == "binary_compressed":
        with open_regular(path) as f:
            f.seek(header.data_offset)
            sizes = f.read(8)
        if len(sizes) < 8:
            raise ValueError(f"{path}: truncated binary_compressed data: no size fields")
        compressed_size, raw_size = struct.unpack("<II", sizes)
        expected = header.points * header.point_bytes
        if raw_size != expected or body_size - 8 < compressed_size:
            raise ValueError(
                f"{path}: binary_compressed sizes inconsistent: {raw_size} raw bytes (expected {expected}), "
                f"{compressed_size} compressed bytes ({body_size - 8} present)"
            )
        check_compressed_sizes(header, compressed_size, raw_size, path)
    elif count_lines:
        check_ascii_size(header, body_size, path)
        with open_regular(path) as f:
            f.seek(header.data_offset)
            body = f.read()
        n_lines, partial = _count_lines(body)
        if n_lines != header.points:
            extra = " (the last line is cut off)" if partial else ""
            raise ValueError(f"{path}: expected {header.points} points, found {n_lines}{extra}")
        _check_last_line(body[-4096:], header, path)
    else:
        check_ascii_size(header, body_size, path)
        with open_regular(path) as f:
            f.seek(max(header.data_offset, size - 4096))
            tail = f.read()
        if header.points and body_size <= 0:
            raise ValueError(f"{path}: expected {header.points} points, found 0")
        _check_last_line(tail, header, path)
    return header


def _check_last_line(tail: bytes, header: PcdHeader, path: Path) -> None:
    if header.points == 0:
        return
    lines = tail.rstrip().rsplit(b"\n", 1)
    found = len(lines[-1].split())
    if found != header.values_per_point:
        raise ValueError(f"{path}: last data line has {found} values, expected {header.values_per_point}")
