"""Killing a command at a chosen moment, as a power cut or ``kill -9`` would."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path


def kill_when(
    cmd: list[str],
    ready: Callable[[], bool],
    *,
    env: dict[str, str] | None = None,
    cwd: Path | None = None,
    timeout_s: float = 180,
) -> None:
    """Start ``cmd`` in a process group of its own and SIGKILL the group once ``ready()`` is true.

    Fails if the command ends before that (it could not be killed mid-work) or ``ready()`` stays false for
    ``timeout_s``; the group is killed whatever happens."""
    proc = subprocess.Popen(
        cmd, env=env, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    try:
        deadline = time.monotonic() + timeout_s
        while not ready():
            assert proc.poll() is None, f"{cmd[:4]} ended before it could be killed"
            assert time.monotonic() < deadline, f"{cmd[:4]}: not ready to be killed in {timeout_s:.0f} s"
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
