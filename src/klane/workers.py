"""Run one function over many items, in worker processes when asked, in order, with an optional progress bar.

The one process-pool loop of klane (K-Lane-Sim frames, heuristic predictions, ...). Workers exit with their
parent: a SIGKILLed ``klane synth --workers 2`` leaves no orphan behind (Linux: PR_SET_PDEATHSIG; elsewhere and
as a backstop, a watchdog thread that notices the parent is gone). No torch.

    for result in run_tasks(simulate, tasks, workers=4, progress=True, desc="klane synth"):
        ...
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from typing import TypeVar

T = TypeVar("T")
R = TypeVar("R")

_PR_SET_PDEATHSIG = 1
_WATCHDOG_PERIOD_S = 0.5


def _die_with_parent(parent_pid: int) -> None:
    """Worker initializer: end this process when ``parent_pid`` is gone."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:  # the parent died before the signal was armed
        os._exit(1)

    def watch() -> None:
        while True:
            threading.Event().wait(_WATCHDOG_PERIOD_S)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="klane-parent-watchdog", daemon=True).start()


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity mask where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def run_tasks(
    fn: Callable[[T], R],
    items: Iterable[T],
    workers: int = 1,
    progress: bool = False,
    desc: str = "",
    unit: str = "frame",
    chunksize: int | None = None,
) -> Iterator[R]:
    """Yield ``fn(item)`` for every item, in the items' order.

    Args:
        fn: a picklable (module-level) function when ``workers > 1``.
        items: the inputs; materialised into a list (the progress bar needs the total).
        workers: 1 runs in this process; more runs up to that many worker processes, never more than there are
            items or usable cores (``--workers 1000`` for 4 frames starts as many processes as help).
        progress: show a tqdm bar (CLI-driven loops only).
        desc, unit: the bar's label and unit.
        chunksize: items sent to a worker at a time (default: a few per worker, at most 8).

    Raises:
        ValueError: ``workers`` < 1.
        Whatever ``fn`` raises, at the item that raised it (the pool is shut down, pending items cancelled).
    """
    if workers < 1:
        raise ValueError(f"workers {workers}: need at least 1")
    items = list(items)
    workers = min(workers, len(items), usable_cores())
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(items), desc=desc, unit=unit)
    try:
        if workers <= 1:
            for item in items:
                yield fn(item)
                if bar is not None:
                    bar.update()
            return
        if chunksize is None:
            chunksize = max(1, min(8, len(items) // (workers * 2)))
        pool = ProcessPoolExecutor(max_workers=workers, initializer=_die_with_parent, initargs=(os.getpid(),))
        try:
            for result in pool.map(fn, items, chunksize=chunksize):
                yield result
                if bar is not None:
                    bar.update()
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
    finally:
        if bar is not None:
            bar.close()


def parse_shard(text: str, option: str = "--shard") -> tuple[int, int]:
    """``"I/N"`` -> (I, N): shard I (0-based, as SLURM_ARRAY_TASK_ID of ``--array=0-(N-1)``) of N.

    Raises:
        InputError: not two integers with 0 <= I < N.
    """
    from klane.errors import InputError

    i, sep, n = str(text).partition("/")
    if not (sep and i.isdigit() and n.isdigit() and int(i) < int(n)):
        raise InputError(f"{option} {text}: expected I/N with 0 <= I < N (shard I of N, counted from 0)")
    return int(i), int(n)


def shard_items(items: list[T], shard: tuple[int, int]) -> list[T]:
    """Shard ``(i, n)`` of ``items``: every n-th from the i-th (shards of one list never overlap; all cover it)."""
    i, n = shard
    return items[i::n]
