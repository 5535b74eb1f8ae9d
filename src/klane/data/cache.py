"""Exact on-disk cache of preprocessed network inputs, so later epochs don't re-parse ASCII clouds.

One file per frame and input kind, named ``<ts>.<kind>.v<CACHE_VERSION>.bin``. Arrays are stored sparsely (flat
indices of the non-zero values plus the values themselves, klane.data.sparse's pieces), which is exact (no
float16) and small: a projection image has at most one value per lidar return and channel. Each entry records
the size and mtime of the file it came from; a changed source file is recomputed. Writes are atomic, so a killed
run never leaves a half-written entry behind.

Layout (version 3; version 2 had no checksum, version 1 was an ``.npz`` whose per-array header parsing cost more
than the read itself): ``KLCACHE3``, a little-endian uint32 header length, a little-endian uint32 CRC-32 of the
whole entry but those 4 bytes, a UTF-8 JSON header ``{"source": stamp, "arrays": [{"name", "dtype",
"index_dtype", "shape", "nnz"}, ...]}``, then per array its index and value bytes, each padded to 8 bytes. An
entry is read with one read() and viewed, not parsed: a loader worker reads hundreds a second. An entry whose
checksum does not match (a flipped bit anywhere: a value, an index, the header) or whose indices are not strictly
ascending inside the array's shape is never used: it is recomputed and rewritten. Entries of other versions are
other files (``.v2.bin``), ignored and never deleted.

Several processes (hosts, array-job tasks: ``klane cache --shard I/N``) may fill one shared folder at once: each
entry is written to a temp file and renamed into place, so a reader sees a whole entry or none.
"""

from __future__ import annotations

import json
import logging
import os
import struct
import zlib
from pathlib import Path

import numpy as np

from klane.atomic import atomic_write_bytes
from klane.data.sparse import item_entries, pack, unpack

log = logging.getLogger(__name__)

CACHE_VERSION = 3
_MAGIC = b"KLCACHE3"
_FIXED = len(_MAGIC) + 8  # magic, header length, CRC-32
_ALIGN = 8


def _stamp(source: Path) -> str:
    st = os.stat(source)
    return f"{source.name}:{st.st_size}:{st.st_mtime_ns}"


def _padded(n: int) -> int:
    return -(-n // _ALIGN) * _ALIGN


def encode(stamp: str, pieces: dict[str, dict[str, np.ndarray]]) -> bytes:
    """The bytes of one entry: ``pieces`` {name: {"index", "values", "shape"}} made from the source ``stamp``."""
    arrays, blobs = [], []
    for name, parts in pieces.items():
        index, values = np.ascontiguousarray(parts["index"]), np.ascontiguousarray(parts["values"])
        arrays.append(
            {
                "name": name,
                "dtype": str(values.dtype),
                "index_dtype": str(index.dtype),
                "shape": [int(s) for s in parts["shape"]],
                "nnz": len(index),
            }
        )
        for blob in (index.tobytes(), values.tobytes()):
            blobs.append(blob + b"\0" * (_padded(len(blob)) - len(blob)))
    header = json.dumps({"source": stamp, "arrays": arrays}).encode("utf-8")
    header += b" " * (_padded(_FIXED + len(header)) - _FIXED - len(header))
    head = _MAGIC + struct.pack("<I", len(header))
    crc = zlib.crc32(head)
    for part in (header, *blobs):
        crc = zlib.crc32(part, crc)
    return b"".join([head, struct.pack("<I", crc), header, *blobs])


def _checksum(data: bytearray | bytes) -> int:
    view = memoryview(data)
    return zlib.crc32(view[_FIXED:], zlib.crc32(view[: _FIXED - 4]))


def decode(data: bytearray | bytes) -> tuple[str, dict[str, dict[str, np.ndarray]]]:
    """(source stamp, pieces) of an entry's bytes; the arrays are views of ``data``. ValueError when torn."""
    if data[: len(_MAGIC)] != _MAGIC or len(data) < _FIXED:
        raise ValueError(f"not a klane input-cache entry (version {CACHE_VERSION})")
    size, crc = struct.unpack_from("<II", data, len(_MAGIC))
    if _checksum(data) != crc:
        raise ValueError("checksum mismatch (a damaged entry)")
    offset = _FIXED + size
    try:
        header = json.loads(bytes(data[_FIXED:offset]))
        pieces = {}
        for a in header["arrays"]:
            index_dtype, dtype, nnz = np.dtype(a["index_dtype"]), np.dtype(a["dtype"]), int(a["nnz"])
            end = offset + nnz * index_dtype.itemsize + nnz * dtype.itemsize
            if end > len(data):
                raise ValueError(f"entry is {len(data)} bytes, its header says at least {end}")
            index = np.frombuffer(data, index_dtype, nnz, offset)
            offset += _padded(nnz * index_dtype.itemsize)
            values = np.frombuffer(data, dtype, nnz, offset)
            offset += _padded(nnz * dtype.itemsize)
            shape = np.asarray(a["shape"], np.int64)
            # strictly ascending (np.flatnonzero's order) inside the shape: no value lands elsewhere
            if nnz and not (0 <= index[0] and index[-1] < np.prod(shape) and (nnz == 1 or (np.diff(index) > 0).all())):
                raise ValueError(f"array {a['name']!r}: indices not ascending inside its shape {shape.tolist()}")
            pieces[a["name"]] = {"index": index, "values": values, "shape": shape}
        return str(header["source"]), pieces
    except (KeyError, TypeError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"bad entry header ({type(exc).__name__}: {exc})") from None


class InputCache:
    """A folder of exact preprocessed inputs keyed by frame ts, input kind and format version."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)

    def path(self, ts: str, kind: str) -> Path:
        return self.root / f"{ts}.{kind}.v{CACHE_VERSION}.bin"

    def get(self, ts: str, kind: str, source: Path, sparse: bool = False) -> dict[str, np.ndarray] | None:
        """The cached arrays, or None when absent, unreadable or made from a different source file.

        ``sparse``: the arrays as they are stored (``name.index``, ``name.values``, ``name.shape`` entries, see
        klane.data.sparse) instead of dense."""
        path = self.path(ts, kind)
        try:
            with open(path, "rb") as f:
                data = bytearray(os.fstat(f.fileno()).st_size)  # writable: torch takes the views without a copy
                f.readinto(data)
        except FileNotFoundError:
            return None
        except OSError as exc:
            log.warning("%s: unreadable cache entry (%s); recomputing", path, exc)
            return None
        try:
            stamp, stored = decode(data)
        except ValueError as exc:  # a corrupt entry is recomputed, never trusted
            log.warning("%s: unreadable cache entry (%s); recomputing", path, exc)
            return None
        if stamp != _stamp(source):
            return None
        if sparse:
            return {k: v for name, pieces in stored.items() for k, v in item_entries(name, pieces).items()}
        return {name: unpack(**pieces) for name, pieces in stored.items()}

    def put(self, ts: str, kind: str, source: Path, arrays: dict[str, np.ndarray]) -> None:
        """Store dense ``arrays`` (packed sparsely, exact)."""
        self.put_pieces(ts, kind, source, {name: pack(array) for name, array in arrays.items()})

    def put_pieces(self, ts: str, kind: str, source: Path, pieces: dict[str, dict[str, np.ndarray]]) -> None:
        """Store arrays given as klane.data.sparse pieces ({name: {"index", "values", "shape"}})."""
        atomic_write_bytes(self.path(ts, kind), encode(_stamp(source), pieces), overwrite=True)
