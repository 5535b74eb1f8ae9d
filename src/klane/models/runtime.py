"""Where and how a network runs, written once: the device (``pick_device``), the numeric precision (``autocast``,
``grad_scaler``), TF32, and the inference forward every road to scores uses (``forward``).

Precisions (``--precision``, ``train.precision``, ``eval.precision``):
- "fp32": no autocast. The reported benchmark numbers are fp32 (``klane eval`` and ``klane infer`` default).
- "bf16": ``torch.autocast(dtype=torch.bfloat16)`` on any device (on the CPU too, when asked for).
- "fp16": ``torch.autocast(dtype=torch.float16)``; training adds a ``torch.amp.GradScaler`` (pre-bf16 GPUs).
- "auto" (training only): "bf16" on CUDA, "fp32" elsewhere.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch
from torch import Tensor, nn

from klane.config import PRECISIONS, TRAIN_PRECISIONS

_DTYPES = {"bf16": torch.bfloat16, "fp16": torch.float16}


def check_precision(precision: str, option: str = "--precision", allowed: tuple[str, ...] = PRECISIONS) -> str:
    """``precision`` when it is one of ``allowed``, else ValueError naming ``option``."""
    if precision not in allowed:
        raise ValueError(f"{option} {precision!r}: expected one of {', '.join(allowed)}")
    return precision


def resolve_precision(precision: str, device: torch.device) -> str:
    """ "auto" -> "bf16" on CUDA, "fp32" elsewhere; the other values as they are."""
    check_precision(precision, allowed=TRAIN_PRECISIONS)
    if precision == "auto":
        return "bf16" if device.type == "cuda" else "fp32"
    return precision


def autocast(device: torch.device | str, precision: str) -> contextlib.AbstractContextManager:
    """The autocast context of ``precision`` on ``device`` (a no-op context for fp32)."""
    device = torch.device(device)
    check_precision(precision)
    if precision == "fp32":
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=_DTYPES[precision])


def grad_scaler(device: torch.device | str, precision: str) -> torch.amp.GradScaler:
    """A GradScaler, enabled for fp16 only (bf16 and fp32 need none: a disabled scaler passes the step through)."""
    device = torch.device(device)
    return torch.amp.GradScaler(device.type, enabled=precision == "fp16")


def set_tf32(enabled: bool) -> None:
    """TF32 matmuls and convolutions on CUDA (Ampere and later) for fp32 work; no effect elsewhere."""
    torch.backends.cuda.matmul.allow_tf32 = enabled
    torch.backends.cudnn.allow_tf32 = enabled


@contextlib.contextmanager
def tf32(enabled: bool) -> Iterator[None]:
    """``set_tf32(enabled)`` for the duration of the block, the previous flags restored after it."""
    before = torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32
    set_tf32(enabled)
    try:
        yield
    finally:
        torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32 = before


def pick_device(
    device: str | torch.device | None = None, local_rank: int | None = None, option: str = "--device"
) -> torch.device:
    """The torch device of a ``--device`` / ``train.device`` value.

    ``None`` or "auto": CUDA when available, else the CPU. "cuda" without an index under torchrun (``local_rank``
    given): ``cuda:<local_rank>`` when that many GPUs are visible, ``cuda:0`` when the process sees a single GPU
    (SLURM and other launchers that give each task its own). A CUDA request on a machine without CUDA, or a
    local rank beyond several visible GPUs, is a ValueError naming ``option`` ("--device", "train.device").
    """
    text = "auto" if device is None else str(device)
    if text == "auto":
        text = "cuda" if torch.cuda.is_available() else "cpu"
    try:
        chosen = torch.device(text)
    except RuntimeError as exc:
        raise ValueError(f"{option} {device!r}: {exc}") from None
    if chosen.type != "cuda":
        return chosen
    if not torch.cuda.is_available():
        raise ValueError(f"{option} {device}: this torch build has no CUDA device (use cpu)")
    if chosen.index is not None or local_rank is None:
        return chosen
    visible = torch.cuda.device_count()
    if local_rank < visible:
        return torch.device("cuda", local_rank)
    if visible == 1:
        return torch.device("cuda", 0)
    raise ValueError(
        f"LOCAL_RANK={local_rank}: this process sees {visible} GPUs (CUDA_VISIBLE_DEVICES); expected "
        f"more than {local_rank}, or exactly one"
    )


def to_channels_last(inputs: dict[str, Tensor]) -> dict[str, Tensor]:
    """The 4-d image inputs (``proj``) in channels-last memory order (same values)."""
    return {
        k: v.contiguous(memory_format=torch.channels_last) if v.dim() == 4 and k == "proj" else v
        for k, v in inputs.items()
    }


def forward(net: nn.Module, inputs: dict[str, Tensor], precision: str = "fp32") -> dict[str, Tensor]:
    """The inference forward of every road to scores (validation, ``klane eval``, infer, the app): ``net`` on the
    model's part of a batch (already on its device), no autograd, ``precision``'s autocast; float32 outputs."""
    device = next(iter(inputs.values())).device
    strict = tf32(False) if device.type == "cuda" and precision == "fp32" else contextlib.nullcontext()
    with torch.no_grad(), autocast(device, precision), strict:  # fp32 means fp32: no TF32 behind it
        out = net(inputs)
    return {k: v.float() if v.is_floating_point() else v for k, v in out.items()}
