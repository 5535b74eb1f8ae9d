"""How the app writes the tree: one write lock for every ``klane app`` on it, saves that change all their files or
none, what a full or read-only disk answers, and the temp files a killed app left.

- :class:`TreeWriteLock`: a save's version check and its writes happen under an exclusive ``flock`` on the data
  root folder itself (and a thread lock; no lock file is created in the tree), so two app processes on one tree
  never both accept a save on the same version: the second gets 409.
- :func:`save_label_files`: the files of one label save (label pickle, label image and the labeller's vertices,
  klane.io.vertices), written together;
  :func:`replace_with_backup`: a file and the numbered backup of its previous bytes, together (calibration,
  descriptions).
- :func:`disk_error`: a full or read-only disk as a JSON detail naming the file (507 / 403), not a bare 500.
- :func:`remove_stale_temps`: klane's own temp files (``.<name>.<8 characters>.tmp``) beside the files the app
  writes, left by a killed app, removed when the app starts (holding the lock, so no save of another app is under
  way).
"""

from __future__ import annotations

import errno
import fcntl
import logging
import os
import threading
import time
from pathlib import Path
from typing import Self

import klane.io
from klane.app.safety import AppError, relative_name
from klane.atomic import atomic_write_bytes, next_backup_path, write_together
from klane.atomic import remove_stale_temps as atomic_remove_stale_temps
from klane.io import vertices as VX

log = logging.getLogger(__name__)

LOCK_WAIT_S = 10.0  # the longest a save waits for another app's save on the same tree
_FULL = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG}
_READ_ONLY = {errno.EROFS, errno.EACCES, errno.EPERM}
# The files the app writes, by the start of their name (their temp files start with "." and one of these).
_APP_FILES = ("bev_tensor_label_", "bev_image_label_", "calib_seq.txt", "description_frames_test.txt", "vertices_")


class TreeWriteLock:
    """Held around a save's version check and writes: a thread lock, then ``flock`` on the data root folder.

    Where the folder cannot be locked (a file system without flock), the thread lock alone is used (and said once).
    """

    def __init__(self, root: Path):
        self.root = Path(root)
        self._thread_lock = threading.Lock()
        self._fd: int | None = None
        self._warned = False

    def __enter__(self) -> Self:
        if not self._thread_lock.acquire(timeout=LOCK_WAIT_S):  # another save of this app is stuck or slow
            raise AppError(503, "another save of this app is still under way; try again")
        try:
            self._fd = self._lock_folder()
        except BaseException:
            self._thread_lock.release()
            raise
        return self

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing releases the flock
            self._fd = None
        self._thread_lock.release()

    def _lock_folder(self) -> int | None:
        fd = os.open(self.root, os.O_RDONLY)
        deadline = time.monotonic() + LOCK_WAIT_S
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                return fd
            except BlockingIOError:
                if time.monotonic() > deadline:
                    os.close(fd)
                    raise AppError(503, "another klane app on this tree is saving; try again") from None
                time.sleep(0.005)
            except OSError as exc:
                os.close(fd)
                if not self._warned:
                    log.warning("%s: cannot lock (%s): saves are not serialised with other klane apps", self.root, exc)
                    self._warned = True
                return None


def save_label_files(paths: dict, label, image, vertices: tuple[Path, str, dict] | None = None) -> list[Path]:
    """Write the files of one label save together (all or none): the label pickle, the label image and, when
    given, the labeller's vertices (klane.io.vertices: tied to the label pickle's bytes).

    Args:
        paths: the frame's paths (``klane.io.frame_paths``): "label" and "bev_image_label" are written.
        label: (144, 150) uint8, checked by ``klane.io.write_label``.
        image: (1152, 576, 3) uint8 label image.
        vertices: (sidecar path, ts, lane id -> [[x, y], ...] metres) or None.

    Raises:
        FileExistsError: a file the save creates appeared meanwhile (nothing written).
        OSError: a full or read-only disk, naming the file (nothing written).
    """
    label_temp: list[Path] = []  # where write_together put the label: the vertices name its bytes

    def write_label(p: Path) -> None:
        klane.io.write_label(p, label, overwrite=True)
        label_temp.append(Path(p))

    writes = [
        (paths["label"], write_label, not paths["label"].exists()),
        (
            paths["bev_image_label"],
            lambda p: klane.io.write_bev_image_label(p, image, overwrite=True),
            not paths["bev_image_label"].exists(),
        ),
    ]
    if vertices is not None:
        path, ts, lanes = vertices
        writes.append((path, lambda p: VX.write_vertices(p, ts, lanes, label_temp[-1].read_bytes()), False))
    return write_together(writes)


def replace_with_backup(path: Path, write, max_tries: int = 100) -> Path | None:
    """Replace ``path`` by ``write(temp)`` and keep its previous bytes as the next numbered backup
    (``<name>.<n>.bak``, never overwritten), both or neither. Returns the backup (None when ``path`` did not
    exist)."""
    if not path.exists():
        write_together([(path, write, False)])
        return None
    old = path.read_bytes()
    for _ in range(max_tries):
        backup = next_backup_path(path)
        try:
            write_together([(backup, lambda p: atomic_write_bytes(p, old), True), (path, write, False)])
            return backup
        except FileExistsError:
            if not backup.exists():
                raise
    raise FileExistsError(f"{path}: no free backup number after {max_tries} tries; nothing was written")


def disk_error(exc: OSError, root: Path, writing: bool) -> AppError | None:
    """The answer to an OSError of a full or read-only disk (None for any other: a bug, a 500)."""
    if exc.errno not in _FULL | _READ_ONLY:
        return None
    name = relative_name(root, Path(exc.filename)) if exc.filename else "the data root"
    status = 507 if exc.errno in _FULL else 403
    hint = "; nothing was written" if writing else ""
    return AppError(status, f"{name}: {exc.strerror or exc}{hint}")


def remove_stale_temps(root: Path) -> list[Path]:
    """Remove klane's temp files beside the files the app writes (root, test/, and each sequence's folder, label
    and label-image folders); returns what was removed. Only plain files named ``.<app file>...<8>.tmp``."""
    folders = [root, root / "test"]
    for seq in sorted((root / "train").glob("seq_*")) if (root / "train").is_dir() else []:
        folders += [seq, seq / "bev_tensor_label", seq / "bev_image_label", seq / VX.FOLDER]
    removed = [path for folder in folders for path in atomic_remove_stale_temps(folder, _APP_FILES)]
    for path in removed:
        log.warning("removed %s, a temp file left by an interrupted save", path)
    return removed
