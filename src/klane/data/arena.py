"""One buffer per batch: ``collate`` carves every tensor of a batch out of a single uint8 buffer, so a DataLoader
worker hands the batch over as one shared-memory segment instead of one per tensor. The hand-off costs per
segment (a file, a mapping and a descriptor passed over a socket each), which for sparse batches of a few hundred
kB is most of a worker's time; the numbers are filled in place (no extra copy)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
import torch.utils.data

_ALIGN = 8  # every part starts 8-byte aligned, so any dtype can view it


class BatchArena:
    """Parts of a batch declared first (``add``), then allocated together and filled (``build``)."""

    def __init__(self) -> None:
        self._parts: list[tuple[str, np.dtype, tuple[int, ...], Callable[[np.ndarray], None]]] = []

    def add(self, key: str, dtype, shape, fill: Callable[[np.ndarray], None]) -> None:
        """Part ``key``: a (shape) array of ``dtype`` that ``fill(out)`` writes into ``out`` (a numpy view)."""
        self._parts.append((key, np.dtype(dtype), tuple(int(s) for s in shape), fill))

    def build(self) -> dict[str, torch.Tensor]:
        """The parts as tensors, every one a view of one storage (which the worker hand-off shares once)."""
        sizes = [int(np.prod(shape)) * dtype.itemsize for _, dtype, shape, _ in self._parts]
        starts = np.cumsum([0] + [-(-n // _ALIGN) * _ALIGN for n in sizes])
        total = int(starts[-1])
        if torch.utils.data.get_worker_info() is not None:  # in a loader worker: straight into shared memory
            buffer = torch.empty(0, dtype=torch.uint8).set_(torch.UntypedStorage._new_shared(total))
        else:  # numpy's allocator: reuses freed pages (torch.empty's page-faults a large buffer in every batch)
            buffer = torch.from_numpy(np.empty(total, np.uint8))
        out = {}
        for (key, dtype, shape, fill), start, size in zip(self._parts, starts, sizes):
            part = buffer[int(start) : int(start) + size].view(_torch_dtype(dtype)).view(shape)
            fill(part.numpy())
            out[key] = part
        return out


def _torch_dtype(dtype: np.dtype) -> torch.dtype:
    return torch.from_numpy(np.empty(0, dtype)).dtype
