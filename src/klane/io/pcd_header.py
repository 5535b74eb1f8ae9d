"""PCL PCD v0.7 headers: parsing, and the size limits checked before any point data is read or allocated.

A header alone decides how much memory a reader would need (POINTS x the bytes of one point), so a small file
can claim gigabytes: a binary_compressed body of a few MB decompresses to whatever its size field says. Readers
call :func:`check_pcd_limits` first and refuse a file that claims more than ``max_points`` points (default
:data:`DEFAULT_MAX_POINTS`, 8x a K-Lane frame, 4x a 128-beam sensor with 2048 columns) or more than
``max_points`` x :data:`POINT_BYTES_BUDGET` bytes of point data.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from klane.io.files import open_regular

_HEADER_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")
_DATA_KINDS = ("ascii", "binary", "binary_compressed")
_MAX_HEADER_BYTES = 1 << 16

DEFAULT_MAX_POINTS = 1 << 20  # 1048576: K-Lane has 131072 (64 x 2048), a 128 x 2048 sensor 262144
MAX_FIELD_COUNT = 1 << 16  # values of one field a point (PCL's widest descriptors have a few hundred)
POINT_BYTES_BUDGET = 32  # point data may take max_points x 32 bytes (a K-Lane point takes 18)
# LZF's densest instruction is a 3-byte back reference that writes 264 bytes; a literal byte costs at least one.
LZF_MAX_RATIO = 88
_ASCII_VALUE_CHARS = 32  # '%.17g' of a double takes 24 with its separator


@dataclass(frozen=True)
class PcdHeader:
    """The parsed header of a PCD file.

    Attributes:
        fields, sizes, types, counts: one entry per field (types are "F", "I" or "U").
        width, height, points: cloud dimensions (points == width * height).
        viewpoint: the 7 VIEWPOINT numbers.
        data: "ascii", "binary" or "binary_compressed".
        data_offset: byte offset of the first data byte.
        version: the VERSION string.
    """

    fields: tuple[str, ...]
    sizes: tuple[int, ...]
    types: tuple[str, ...]
    counts: tuple[int, ...]
    width: int
    height: int
    points: int
    viewpoint: tuple[float, ...]
    data: str
    data_offset: int
    version: str = "0.7"
    header_lines: int = 11

    def binary_dtype(self) -> np.dtype:
        """Packed little-endian record dtype of one point as stored in binary data."""
        return np.dtype([_field_spec(n, t, s, c) for n, t, s, c in self._named()])

    def ascii_dtype(self) -> np.dtype:
        """Dtype of one point parsed from ASCII: float fields as float64, integers in their own type."""
        return np.dtype([_field_spec(n, t, 8 if t == "F" else s, c, "=") for n, t, s, c in self._named()])

    @property
    def values_per_point(self) -> int:
        return sum(self.counts)

    @property
    def point_bytes(self) -> int:
        """Bytes of one point in binary data (computed from the header, without building a dtype)."""
        return sum(size * count for size, count in zip(self.sizes, self.counts))

    def _named(self):
        # PCL names padding fields "_"; give them unique names so the record dtype is valid.
        seen = 0
        for name, typ, size, count in zip(self.fields, self.types, self.sizes, self.counts):
            if name == "_":
                name = f"_pad{seen}"
                seen += 1
            yield name, typ, size, count


def _field_spec(name: str, typ: str, size: int, count: int, order: str = "<") -> tuple:
    kind = {"F": "f", "I": "i", "U": "u"}[typ]
    dt = np.dtype(f"{order}{kind}{size}")
    return (name, dt) if count == 1 else (name, dt, (count,))


_VALID_SIZES = {"F": (4, 8), "I": (1, 2, 4, 8), "U": (1, 2, 4, 8)}


def _parse_header(raw: bytes, path: Path) -> PcdHeader:
    """Parse the header at the start of ``raw`` (which must contain the DATA line)."""
    values: dict[str, list[str]] = {}
    pos = 0
    line_no = 0
    while True:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise ValueError(f"{path}: truncated or malformed PCD header: no DATA line found")
        line_no += 1
        line = raw[pos:end].decode("ascii", errors="replace").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *rest = line.split()
        key = key.upper()
        if key == "COLUMNS":  # PCD v0.5 spelling
            key = "FIELDS"
        if key not in _HEADER_KEYS and (key[0].isdigit() or key[0] in "+-.") or key == "NAN":
            raise ValueError(f"{path}: malformed PCD header: no DATA line before the point data on line {line_no}")
        if key not in _HEADER_KEYS:
            raise ValueError(f"{path}: malformed PCD header line {line_no}: unknown key {key!r}")
        if key in values:
            raise ValueError(f"{path}: malformed PCD header line {line_no}: {key} given twice")
        values[key] = rest
        if key == "DATA":
            break
    return _build_header(values, pos, line_no, path)


def _ints(values: dict, key: str, path: Path) -> list[int]:
    try:
        return [int(v) for v in values[key]]
    except ValueError:
        raise ValueError(f"{path}: malformed PCD header: {key} {' '.join(values[key])!r} is not a list of integers")


def _build_header(values: dict[str, list[str]], offset: int, header_lines: int, path: Path) -> PcdHeader:
    for key in ("FIELDS", "SIZE", "TYPE", "WIDTH", "HEIGHT", "DATA"):
        if key not in values:
            raise ValueError(f"{path}: malformed PCD header: missing {key} line")
    fields, sizes, types, counts = _fields(values, path)
    (width,), (height,) = _single(values, "WIDTH", path), _single(values, "HEIGHT", path)
    points = _single(values, "POINTS", path)[0] if "POINTS" in values else width * height
    if width < 0 or height < 0 or points != width * height:
        raise ValueError(f"{path}: malformed PCD header: POINTS {points} but WIDTH x HEIGHT = {width} x {height}")
    try:
        viewpoint = tuple(float(v) for v in values.get("VIEWPOINT", ["0", "0", "0", "1", "0", "0", "0"]))
    except ValueError:
        viewpoint = ()
    if len(viewpoint) != 7:
        raise ValueError(f"{path}: malformed PCD header: VIEWPOINT needs 7 numbers")
    data = values["DATA"][0].lower() if values["DATA"] else ""
    if data not in _DATA_KINDS:
        raise ValueError(f"{path}: malformed PCD header: DATA {data!r}, expected one of {', '.join(_DATA_KINDS)}")
    version = values.get("VERSION", ["0.7"])[0] if values.get("VERSION") else "0.7"
    return PcdHeader(
        fields, sizes, types, counts, width, height, points, viewpoint, data, offset, version, header_lines
    )


def _fields(values: dict[str, list[str]], path: Path) -> tuple[tuple, tuple, tuple, tuple]:
    """The FIELDS, SIZE, TYPE and COUNT lines, checked against each other: (fields, sizes, types, counts)."""
    fields = tuple(values["FIELDS"])
    sizes = tuple(_ints(values, "SIZE", path))
    types = tuple(t.upper() for t in values["TYPE"])
    counts = tuple(_ints(values, "COUNT", path)) if "COUNT" in values else (1,) * len(fields)
    if not fields:
        raise ValueError(f"{path}: malformed PCD header: FIELDS is empty")
    for key, seq in (("SIZE", sizes), ("TYPE", types), ("COUNT", counts)):
        if len(seq) != len(fields):
            raise ValueError(f"{path}: malformed PCD header: {len(fields)} FIELDS but {len(seq)} {key} values")
    named = [f for f in fields if f != "_"]
    if len(set(named)) != len(named):
        raise ValueError(f"{path}: malformed PCD header: duplicate field names in {' '.join(fields)}")
    reserved = [f for f in named if f.startswith("_pad")]
    if reserved:
        raise ValueError(
            f"{path}: malformed PCD header: field name {reserved[0]!r} is reserved (klane names PCL's '_' padding "
            "fields _pad0, _pad1, ...); rename the field"
        )
    for name, typ, size, count in zip(fields, types, sizes, counts):
        if typ not in _VALID_SIZES or size not in _VALID_SIZES[typ]:
            raise ValueError(f"{path}: malformed PCD header: field {name!r} has TYPE {typ} SIZE {size}")
        if not 1 <= count <= MAX_FIELD_COUNT:
            raise ValueError(
                f"{path}: malformed PCD header: field {name!r} has COUNT {count}, expected 1..{MAX_FIELD_COUNT}"
            )
    return fields, sizes, types, counts


def _single(values: dict, key: str, path: Path) -> list[int]:
    got = _ints(values, key, path)
    if len(got) != 1:
        raise ValueError(f"{path}: malformed PCD header: {key} needs one integer, found {len(got)}")
    return got


def read_pcd_header(path: str | os.PathLike) -> PcdHeader:
    """Read only the header of a PCD file (cheap: the first few KB)."""
    path = Path(path)
    with open_regular(path) as f:
        raw = f.read(_MAX_HEADER_BYTES)
    if not raw:
        raise ValueError(f"{path}: empty file, expected a PCD header")
    return _parse_header(raw, path)


def check_pcd_limits(header: PcdHeader, path: Path | str, max_points: int | None = DEFAULT_MAX_POINTS) -> None:
    """Refuse a header that claims more points or point data than ``max_points`` allows (None: no limit).

    Raises:
        ValueError: naming the file, what the header claims and how to raise the limit.
    """
    if max_points is None:
        return
    hint = "pass max_points= (klane check --max-points) to raise the limit"
    if header.points > max_points:
        raise ValueError(
            f"{path}: header claims {header.points} points, more than the limit of {max_points} "
            f"(a lidar frame has a few hundred thousand); {hint}"
        )
    need, budget = header.points * header.point_bytes, max_points * POINT_BYTES_BUDGET
    if need > budget:
        raise ValueError(
            f"{path}: header claims {need} bytes of point data ({header.points} points of {header.point_bytes} "
            f"bytes), more than the limit of {budget} ({max_points} points x {POINT_BYTES_BUDGET} bytes); {hint}"
        )


def check_ascii_size(header: PcdHeader, body_size: int, path: Path | str) -> None:
    """Refuse ASCII data far longer than its points could print to (before reading it into memory)."""
    limit = header.points * (header.values_per_point * _ASCII_VALUE_CHARS + 2) + _MAX_HEADER_BYTES
    if body_size > limit:
        raise ValueError(
            f"{path}: {body_size} bytes of ASCII data for {header.points} points of {header.values_per_point} "
            f"values, expected at most {limit} ({_ASCII_VALUE_CHARS} characters a value)"
        )


def check_compressed_sizes(header: PcdHeader, compressed_size: int, raw_size: int, path: Path | str) -> None:
    """The two size fields of binary_compressed data against the header and against what LZF can encode."""
    expected = header.points * header.point_bytes
    if raw_size != expected:
        raise ValueError(
            f"{path}: binary_compressed data holds {raw_size} bytes, expected {expected} "
            f"({header.points} points of {header.point_bytes} bytes)"
        )
    if raw_size > compressed_size * LZF_MAX_RATIO or compressed_size > 2 * raw_size:
        raise ValueError(
            f"{path}: binary_compressed data claims {compressed_size} compressed bytes for {raw_size} bytes; "
            f"LZF needs between {raw_size / LZF_MAX_RATIO:.0f} and {2 * raw_size}"
        )
