"""The run-folder lock: one ``klane train`` (new run, ``--resume RUN`` or ``--resume auto``) at a time per run folder.

``RUN/.klane-train.lock`` carries a POSIX record lock (``fcntl.lockf``) held by rank 0 for the whole run. The
kernel releases it when the process ends, however it ends (a SIGKILL, a node's reboot for NFS's lock manager), so
a lock left by a killed run never blocks the next one; and a record lock belongs to its process only, so the
DataLoader workers that rank 0 forks never keep it alive after rank 0 died (a ``flock`` would be shared with
them). The file names its holder (pid, host, start time) for the refusal, and is removed when the run ends.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import time
from pathlib import Path

from klane.errors import InputError

LOCK_NAME = ".klane-train.lock"


class RunLock:
    """Hold ``folder``'s run lock (``folder`` is created when absent, and removed again on release when it is
    still empty: a run refused or failed before writing anything leaves no folder).

    Raises:
        InputError: another process holds it; the message names that process.
    """

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)
        self.made = not self.folder.exists()
        self.folder.mkdir(parents=True, exist_ok=True)
        self.path = self.folder / LOCK_NAME
        self.fd: int | None = None
        try:
            self._acquire()
        except BaseException:
            self._remove_made_folder()
            raise

    def _acquire(self) -> None:
        for _ in range(100):  # retried only when a finishing holder removed the file between our open and lock
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                raise InputError(
                    f"{self.folder}: {_holder(self.path)} is training this run; wait for it to end or "
                    "stop it (a killed run's lock is released by the kernel)"
                ) from None
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if not same:
                os.close(fd)
                continue
            os.ftruncate(fd, 0)
            info = {"pid": os.getpid(), "host": socket.gethostname(), "since": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
            os.write(fd, (json.dumps(info) + "\n").encode())
            self.fd = fd
            return
        raise InputError(f"{self.path}: cannot take the run lock (the file keeps being replaced)")

    def release(self) -> None:
        """Remove the lock file and let go (the unlink comes first: a process that opened the old file finds it
        gone once it holds the lock, and retries on the new one)."""
        if self.fd is None:
            return
        try:
            os.unlink(self.path)
        except OSError:
            pass
        os.close(self.fd)  # closing drops the record lock
        self.fd = None
        self._remove_made_folder()

    def _remove_made_folder(self) -> None:
        if self.made:
            try:
                self.folder.rmdir()  # only when empty
            except OSError:
                pass


def _holder(path: Path) -> str:
    """'klane train pid N on HOST since T' from the lock file (written by the holder), or a plainer phrase."""
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
        return f"klane train pid {int(info['pid'])} on {info['host']} since {info['since']}"
    except (OSError, ValueError, KeyError, TypeError):
        return "another klane train"
