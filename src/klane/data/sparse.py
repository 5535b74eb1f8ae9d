"""Sparse network inputs: an input array as the cache stores it, batched as pieces, made dense on the device.

A projection image is 1.2 % non-zeros (at most one value per lidar return and channel), so a frame's (3, 1152,
1152) float32 image (15.9 MB) travels from the cache to the training device as its flat non-zero indices (int32)
and values (float32), about 0.4 MB, and is scattered into a zero image there (``densify``): exactly the dense
array, with ~40x fewer bytes through the worker hand-off, pinning and the host-to-device copy.

An item holds a sparse array ``name`` as three entries:
    ``name.index``  (nnz,) int32 (int64 for arrays of 2**31 elements or more): flat indices of the non-zeros
    ``name.values`` (nnz,) the non-zero values, in the array's dtype
    ``name.shape``  (ndim,) int64: the array's shape
``collate_sparse`` makes one flat index over the whole batch of them (frame offsets added on the host), so the
device needs nothing but the two tensors and the batch shape.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from klane.data.arena import BatchArena

PIECES = ("index", "values", "shape")


def pack(array: np.ndarray) -> dict[str, np.ndarray]:
    """{"index", "values", "shape"} of ``array`` (the non-zeros in C order; exact, any dtype)."""
    flat = np.ascontiguousarray(array).reshape(-1)
    index = np.flatnonzero(flat)
    return {
        "index": index.astype(np.int32 if flat.size < 2**31 else np.int64),
        "values": flat[index],
        "shape": np.asarray(array.shape, dtype=np.int64),
    }


def unpack(index: np.ndarray, values: np.ndarray, shape) -> np.ndarray:
    """The dense array of ``pack``'s pieces (on the host)."""
    flat = np.zeros(int(np.prod(shape)), dtype=values.dtype)
    flat[index] = values
    return flat.reshape(tuple(int(s) for s in shape))


def item_entries(name: str, pieces: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The item keys of a sparse array: ``name.index``, ``name.values``, ``name.shape``."""
    return {f"{name}.{p}": pieces[p] for p in PIECES}


def sparse_names(keys) -> list[str]:
    """Names of the sparse arrays among item or batch keys (those with a ``.index`` entry)."""
    return [k[: -len(".index")] for k in keys if k.endswith(".index")]


def collate_sparse(items: Sequence[dict[str, Any]], name: str, arena: BatchArena | None = None) -> dict[str, Any]:
    """The batch entries of sparse array ``name``: ``name.index`` (nnz,) flat indices into the whole (B, *shape)
    batch (int32 below 2**31 elements; the frame offsets are added here, on the host), ``name.values`` (nnz,) and
    ``name.shape``, the batch's shape as a tuple of ints (B, *shape). With ``arena`` the two tensors are declared
    in it (``collate`` builds one buffer for the whole batch) and only the shape is returned."""
    shapes = {tuple(int(s) for s in item[f"{name}.shape"]) for item in items}
    if len(shapes) != 1:
        raise ValueError(f"sparse input {name!r}: frames of different shapes {sorted(shapes)} in one batch")
    shape = shapes.pop()
    numel = int(np.prod(shape))
    parts = [item[f"{name}.index"] for item in items]
    values = [item[f"{name}.values"] for item in items]
    total = sum(len(p) for p in parts)

    def fill_index(out: np.ndarray) -> None:
        start = 0
        for b, part in enumerate(parts):
            np.add(part, b * numel, out=out[start : start + len(part)], casting="unsafe")
            start += len(part)

    own = arena is None
    arena = BatchArena() if own else arena
    arena.add(f"{name}.index", np.int32 if len(items) * numel < 2**31 else np.int64, (total,), fill_index)
    arena.add(f"{name}.values", values[0].dtype, (total,), lambda out: np.concatenate(values, out=out))
    entries: dict[str, Any] = {f"{name}.shape": (len(items), *shape)}
    if own:
        entries.update(arena.build())
    return entries


def densify(batch: dict[str, Any], name: str, device: torch.device | str) -> torch.Tensor:
    """The (B, *shape) dense tensor of sparse array ``name`` on ``device``: one zero fill and one scatter there.
    The pieces go over as they are (non-blocking from pinned memory); nothing waits for the device."""
    device = torch.device(device)
    shape = tuple(int(s) for s in batch[f"{name}.shape"])
    values = batch[f"{name}.values"].to(device, non_blocking=True)
    index = batch[f"{name}.index"].to(device, non_blocking=True)
    dense = torch.zeros(int(np.prod(shape)), dtype=values.dtype, device=device)
    dense[index.long()] = values
    return dense.view(shape)


def batch_bytes(batch: dict[str, torch.Tensor]) -> int:
    """Bytes of the tensors of a batch (what crosses the worker hand-off, pinning and the host-to-device copy)."""
    return sum(v.numel() * v.element_size() for v in batch.values() if isinstance(v, torch.Tensor))
