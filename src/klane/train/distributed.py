"""DistributedDataParallel set-up from the torchrun environment (gloo on CPU, nccl on CUDA), and the few
collectives the trainer needs (mean of logged values, gathering validation scores and RNG states)."""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from datetime import timedelta
from typing import Any

import torch
import torch.distributed as dist

from klane.constants import MAX_DIST_TIMEOUT_S
from klane.models.runtime import pick_device

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DistInfo:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    owned: bool = False  # this process group was created by init_distributed (and is destroyed by shutdown)

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def _env_int(name: str, default: str) -> int:
    value = os.environ.get(name, default)
    try:
        return int(value)
    except ValueError:
        raise ValueError(f"{name}={value!r}: expected an integer (set by torchrun)") from None


def init_distributed(device_pref: str = "auto", timeout_s: float = 1800.0) -> tuple[DistInfo, torch.device]:
    """Join the process group when launched by torchrun (WORLD_SIZE > 1) and pick this rank's device
    (klane.models.runtime.pick_device with LOCAL_RANK); a single process just picks its device.

    ``timeout_s``: the collectives' timeout (NCCL's watchdog and gloo's), e.g. for a long first validation."""
    world = _env_int("WORLD_SIZE", "1")
    local_rank = _env_int("LOCAL_RANK", "0")
    device = pick_device(device_pref, local_rank=local_rank, option="train.device")
    if world <= 1:
        return DistInfo(), device
    if not 0 < timeout_s <= MAX_DIST_TIMEOUT_S:  # timedelta overflows past ~8.6e13 s
        raise ValueError(
            f"--dist-timeout {timeout_s!r}: expected a positive number of seconds, at most {MAX_DIST_TIMEOUT_S:.0e}"
        )
    rank = _env_int("RANK", "0")
    owned = False
    if not dist.is_initialized():
        backend = "nccl" if device.type == "cuda" else "gloo"
        if device.type == "cuda":
            torch.cuda.set_device(device)
        timeout = timedelta(seconds=timeout_s)
        store, _, _ = next(dist.rendezvous("env://", rank=rank, world_size=world, timeout=timeout))
        # torchrun's agent keeps one store for all restarts; without a prefix of its own, a restarted rank reads
        # the dead ranks' gloo addresses left from the last attempt and cannot connect
        attempt = os.environ.get("TORCHELASTIC_RESTART_COUNT", "0")
        store = dist.PrefixStore(f"klane/attempt_{attempt}", store)
        dist.init_process_group(backend=backend, store=store, rank=rank, world_size=world, timeout=timeout)
        owned = True
        log.info(
            "rank %d/%d joined the %s process group on %s (timeout %.0f s)", rank, world, backend, device, timeout_s
        )
    return DistInfo(rank=rank, world_size=world, local_rank=local_rank, owned=owned), device


def barrier(info: DistInfo) -> None:
    if info.enabled and dist.is_initialized():
        dist.barrier()


def shutdown(info: DistInfo) -> None:
    """Leave the process group this process created (a group the caller made is left to the caller)."""
    if info.enabled and info.owned and dist.is_initialized():
        dist.destroy_process_group()


def gather_objects(info: DistInfo, obj: Any) -> list[Any]:
    """``obj`` of every rank, in rank order (just ``[obj]`` in a single process)."""
    if not (info.enabled and dist.is_initialized()):
        return [obj]
    out: list[Any] = [None] * info.world_size
    dist.all_gather_object(out, obj)
    return out


def broadcast_object(info: DistInfo, obj: Any) -> Any:
    """Rank 0's ``obj`` on every rank."""
    if not (info.enabled and dist.is_initialized()):
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def mean_over_ranks(info: DistInfo, values: torch.Tensor) -> torch.Tensor:
    """The element-wise mean of ``values`` over the ranks (one all-reduce; ``values`` itself in one process)."""
    if not (info.enabled and dist.is_initialized()):
        return values
    values = values.clone()
    dist.all_reduce(values, op=dist.ReduceOp.SUM)
    return values / info.world_size
