"""Exact on-disk cache of preprocessed network inputs, so later epochs don't re-parse ASCII clouds.

One ``.npz`` per frame and input kind, named ``<ts>.<kind>.v<CACHE_VERSION>.npz``. Arrays are stored sparsely
(flat indices of the non-zero values plus the float32 values themselves), which is exact (no float16) and small:
a projection image has at most one value per lidar return and channel. Each entry records the size and mtime
of the file it came from; a changed source file is recomputed. Writes are atomic, so a killed run never leaves
a half-written entry behind.
"""

from __future__ import annotations

import io
import logging
import os
from pathlib import Path

import numpy as np

from klane.atomic import atomic_write_bytes
from klane.data.sparse import item_entries, pack, unpack

log = logging.getLogger(__name__)

CACHE_VERSION = 1


def _store(name: str, pieces: dict[str, np.ndarray], out: dict) -> None:
    out[f"{name}__shape"] = pieces["shape"]
    out[f"{name}__dtype"] = np.asarray(str(pieces["values"].dtype))
    out[f"{name}__idx"] = pieces["index"]
    out[f"{name}__val"] = pieces["values"]


def _pieces(name: str, data) -> dict[str, np.ndarray]:
    """An entry's stored pieces of array ``name`` (klane.data.sparse's index, values, shape)."""
    values = data[f"{name}__val"].astype(np.dtype(str(data[f"{name}__dtype"])), copy=False)
    return {"index": data[f"{name}__idx"], "values": values, "shape": data[f"{name}__shape"].astype(np.int64)}


def _stamp(source: Path) -> str:
    st = os.stat(source)
    return f"{source.name}:{st.st_size}:{st.st_mtime_ns}"


class InputCache:
    """A folder of exact preprocessed inputs keyed by frame ts, input kind and format version."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)

    def path(self, ts: str, kind: str) -> Path:
        return self.root / f"{ts}.{kind}.v{CACHE_VERSION}.npz"

    def get(self, ts: str, kind: str, source: Path, sparse: bool = False) -> dict[str, np.ndarray] | None:
        """The cached arrays, or None when absent, unreadable or made from a different source file.

        ``sparse``: the arrays as they are stored (``name.index``, ``name.values``, ``name.shape`` entries, see
        klane.data.sparse) instead of dense."""
        path = self.path(ts, kind)
        if not path.exists():
            return None
        try:
            with np.load(path, allow_pickle=False) as data:
                if str(data["source"]) != _stamp(source):
                    return None
                names = [k[: -len("__shape")] for k in data.files if k.endswith("__shape")]
                stored = {name: _pieces(name, data) for name in names}
        except (OSError, KeyError, ValueError) as exc:  # a corrupt entry is recomputed, never trusted
            log.warning("%s: unreadable cache entry (%s); recomputing", path, exc)
            return None
        if sparse:
            return {k: v for name, pieces in stored.items() for k, v in item_entries(name, pieces).items()}
        return {name: unpack(**pieces) for name, pieces in stored.items()}

    def put(self, ts: str, kind: str, source: Path, arrays: dict[str, np.ndarray]) -> None:
        """Store dense ``arrays`` (packed sparsely, exact)."""
        self.put_pieces(ts, kind, source, {name: pack(array) for name, array in arrays.items()})

    def put_pieces(self, ts: str, kind: str, source: Path, pieces: dict[str, dict[str, np.ndarray]]) -> None:
        """Store arrays given as klane.data.sparse pieces ({name: {"index", "values", "shape"}})."""
        out: dict[str, np.ndarray] = {"source": np.asarray(_stamp(source))}
        for name, parts in pieces.items():
            _store(name, parts, out)
        buffer = io.BytesIO()
        np.savez(buffer, **out)
        atomic_write_bytes(self.path(ts, kind), buffer.getvalue(), overwrite=True)
