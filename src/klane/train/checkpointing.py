"""Checkpoint writes that do not stall training: the state is copied to host memory at the step (``snapshot``), and
serialised and written atomically by one background thread (``CheckpointWriter``) while training goes on.

At most one write is in flight: the next save, and the end of training, wait for it (and raise its error, if it
failed). A kill during a write leaves the previous file under its name, and a hidden temp file that the next
``--resume`` removes (``remove_stale_temps``).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import torch

from klane.atomic import remove_stale_temps as atomic_remove_stale_temps
from klane.models.checkpoint import write_checkpoint

log = logging.getLogger(__name__)


def snapshot(obj: Any) -> Any:
    """A copy of a state (dicts, lists, tuples, tensors, plain values) whose tensors are detached CPU copies, so
    training may change the originals while the copy is written."""
    if isinstance(obj, torch.Tensor):
        return obj.detach().to("cpu", copy=True)
    if isinstance(obj, dict):
        return {k: snapshot(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [snapshot(v) for v in obj]
    if isinstance(obj, tuple):
        return tuple(snapshot(v) for v in obj)
    return obj


class CheckpointWriter:
    """Writes checkpoints atomically, in a background thread when ``background`` (else at once)."""

    def __init__(self, background: bool = True):
        self.background = background
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None

    def write(self, path: str | Path, state: dict[str, Any]) -> None:
        """Write ``state`` (a snapshot: nothing may change it afterwards) to ``path``, replacing it atomically."""
        self.wait()
        if not self.background:
            write_checkpoint(path, state, overwrite=True)
            return
        self._thread = threading.Thread(target=self._run, args=(Path(path), state), name="klane-ckpt", daemon=False)
        self._thread.start()

    def _run(self, path: Path, state: dict[str, Any]) -> None:
        try:
            write_checkpoint(path, state, overwrite=True)
        except BaseException as exc:  # noqa: BLE001 - handed to the training thread at the next wait()
            self._error = exc

    def wait(self, raise_error: bool = True) -> None:
        """Wait for the write in flight; re-raise its error in this thread (or only log it)."""
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if self._error is not None:
            error, self._error = self._error, None
            if raise_error:
                raise error
            log.error("checkpoint write failed: %s", error)


def remove_stale_temps(run_dir: str | Path, names: Iterable[str]) -> list[Path]:
    """Remove the temp files a killed run's atomic writes of ``names`` left in ``run_dir`` (``.<name>.*.tmp``,
    klane.atomic.remove_stale_temps: plain files of that naming only). Returns what was removed."""
    removed = atomic_remove_stale_temps(run_dir, list(names))
    if removed:
        log.info("removed %d temp file(s) of an interrupted write: %s", len(removed), removed[0].name)
    return removed
