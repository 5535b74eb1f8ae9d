"""Sparse network inputs: an input array as the cache stores it, batched as pieces, made dense on the device.

A projection image is 1.2 % non-zeros (at most one value per lidar return and channel), so a frame's (3, 1152,
1152) float32 image (15.9 MB) travels from the cache to the training device as its flat non-zero indices (int32)
and values (float32), about 0.4 MB, and is scattered into a zero image there (``densify``): exactly the dense
array, with ~40x fewer bytes through the worker hand-off, pinning and the host-to-device copy.

An item holds a sparse array ``name`` as three entries:
    ``name.index``  (nnz,) int32 (int64 for arrays of 2**31 elements or more): flat indices of the non-zeros
    ``name.values`` (nnz,) the non-zero values, in the array's dtype
    ``name.shape``  (ndim,) int64: the array's shape
``collate_sparse`` concatenates the pieces of a batch and adds ``name.counts`` (B,) int64, the non-zeros per frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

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


def collate_sparse(items: Sequence[dict[str, Any]], name: str) -> dict[str, torch.Tensor]:
    """The batch entries of sparse array ``name``: pieces concatenated frame after frame, ``name.counts`` (B,)."""
    shapes = {tuple(int(s) for s in item[f"{name}.shape"]) for item in items}
    if len(shapes) != 1:
        raise ValueError(f"sparse input {name!r}: frames of different shapes {sorted(shapes)} in one batch")
    index = [item[f"{name}.index"] for item in items]
    return {
        f"{name}.index": torch.from_numpy(np.concatenate(index)),
        f"{name}.values": torch.from_numpy(np.concatenate([item[f"{name}.values"] for item in items])),
        f"{name}.counts": torch.as_tensor([len(i) for i in index], dtype=torch.int64),
        f"{name}.shape": torch.as_tensor(shapes.pop(), dtype=torch.int64),
    }


def densify(batch: dict[str, torch.Tensor], name: str, device: torch.device | str) -> torch.Tensor:
    """(B, *shape) dense tensor of sparse array ``name`` on ``device``: one zero fill and one scatter there. The
    pieces go over as they are (non-blocking from pinned memory); nothing waits for the device."""
    device = torch.device(device)
    counts = batch[f"{name}.counts"]
    shape = [int(s) for s in batch[f"{name}.shape"]]  # a host tensor: no device sync
    values = batch[f"{name}.values"].to(device, non_blocking=True)
    index = batch[f"{name}.index"].to(device, non_blocking=True).long()
    frames = torch.repeat_interleave(torch.arange(len(counts), device=device), counts.to(device, non_blocking=True),
                                     output_size=index.numel())  # fmt: skip
    dense = torch.zeros(len(counts), int(np.prod(shape)), dtype=values.dtype, device=device)
    dense[frames, index] = values
    return dense.view(len(counts), *shape)


def batch_bytes(batch: dict[str, torch.Tensor]) -> int:
    """Bytes of the tensors of a batch (what crosses the worker hand-off, pinning and the host-to-device copy)."""
    return sum(v.numel() * v.element_size() for v in batch.values() if isinstance(v, torch.Tensor))
