"""RNG states for exact resume, as tensors and plain lists (what ``torch.load(weights_only=True)`` reads back).

Each rank saves its own states (the trainer gathers them into the checkpoint) and restores its own; the CUDA
state is the one of the rank's device only, so a run resumes on a host that sees fewer GPUs than the one that
saved it (klane 0.2 saved one state per visible GPU and restored them all).
"""

from __future__ import annotations

import random
from typing import Any

import numpy as np
import torch


def rng_state(device: torch.device | str | None = None) -> dict[str, Any]:
    """torch, numpy and python generator states, and ``device``'s CUDA generator state when it is a GPU."""
    name, keys, pos, has_gauss, gauss = np.random.get_state()
    state = {
        "torch": torch.get_rng_state(),
        "numpy": [name, torch.from_numpy(keys.astype(np.int64)), int(pos), int(has_gauss), float(gauss)],
        "python": list(random.getstate()),
    }
    device = torch.device(device) if device is not None else None
    if device is not None and device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def set_rng_state(state: dict[str, Any], device: torch.device | str | None = None) -> None:
    """Restore ``rng_state()`` output (also klane 0.1's, whose numpy state is numpy's own tuple).

    The CUDA state goes to ``device`` only, and only when it is a GPU this process sees; a klane 0.2 state (one
    per GPU of the saving host) gives ``device`` the state of the GPU with its index, when it had one."""
    torch.set_rng_state(state["torch"])
    name, keys, pos, has_gauss, gauss = state["numpy"]
    keys = keys.numpy() if isinstance(keys, torch.Tensor) else np.asarray(keys)
    np.random.set_state((name, keys.astype(np.uint32), int(pos), int(has_gauss), float(gauss)))
    version, internal, gauss_next = state["python"]
    random.setstate((version, tuple(internal), gauss_next))
    cuda = state.get("cuda")
    device = torch.device(device) if device is not None else None
    if cuda is None or device is None or device.type != "cuda" or not torch.cuda.is_available():
        return
    index = device.index if device.index is not None else torch.cuda.current_device()
    if index >= torch.cuda.device_count():
        return
    if isinstance(cuda, (list, tuple)):  # klane 0.2: every GPU of the saving host
        if index < len(cuda):
            torch.cuda.set_rng_state(cuda[index], device)
        return
    torch.cuda.set_rng_state(cuda, device)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
