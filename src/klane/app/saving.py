"""How the app writes the tree: one write lock for every ``klane app`` on it, saves that change all their files or
none, what a full or read-only disk answers, and the temp files a killed app left.

- :class:`TreeWriteLock`: a save's version check and its writes happen under an exclusive ``flock`` on the data
  root folder itself (and a thread lock; no lock file is created in the tree), so two app processes on one tree
  never both accept a save on the same version: the second gets 409 (klane.journal.TreeLock, the lock of every
  writer of a tree, ``klane upgrade`` too; taking it finishes a torn save first).
- :func:`save_label_files`: the files of one label save (label pickle, label image and the labeller's vertices,
  klane.io.vertices), written together across a kill at any point (klane.journal);
  :func:`replace_with_backup`: a file and the numbered backup of its previous bytes, together (calibration,
  descriptions).
- :func:`disk_error`: a full or read-only disk as a JSON detail naming the file (507 / 403), not a bare 500.
- :func:`start_up`: what the app does to the tree before reading it, holding the lock (so no save of another app
  is under way): a torn save finished or rolled back (klane.journal), a killed split undone (klane.io.split), then :func:`remove_stale_temps`: klane's own
  temp files (``.<name>.<8 characters>.tmp``) beside the files the app writes, left by a killed app.
"""

from __future__ import annotations

import errno
import logging
from pathlib import Path
from typing import Self

import klane.io
from klane.app.safety import AppError, relative_name
from klane.atomic import atomic_write_bytes, next_backup_path, write_together
from klane.atomic import remove_stale_temps as atomic_remove_stale_temps
from klane.io import vertices as VX
from klane.io.files import read_regular
from klane.io.split import recover_split
from klane.journal import LOCK_WAIT_S, TreeBusyError, TreeLock, write_journaled

log = logging.getLogger(__name__)

_FULL = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG}
_READ_ONLY = {errno.EROFS, errno.EACCES, errno.EPERM}
# The files the app writes, by the start of their name (their temp files start with "." and one of these).
_APP_FILES = (
    "bev_tensor_label_",
    "bev_image_label_",
    "calib_seq.txt",
    "description_frames_test.txt",
    "vertices_",
    "review_states.json",
)


class TreeWriteLock(TreeLock):
    """Held around a save's version check and writes: klane.journal.TreeLock (a thread lock, then ``flock`` on the
    data root folder, the lock ``klane upgrade`` takes too; taking it finishes a torn save first), with a wait
    past :data:`LOCK_WAIT_S` answered 503."""

    def __init__(self, root: Path):
        super().__init__(root, wait_s=LOCK_WAIT_S)

    def __enter__(self) -> Self:
        try:
            return super().__enter__()
        except TreeBusyError:
            raise AppError(503, "another klane writer on this tree is saving; try again") from None


def save_label_files(
    paths: dict, label, image, vertices: tuple[Path, str, dict] | None = None, *, root: Path
) -> list[Path]:
    """Write the files of one label save together (all or none, across a kill at any point: klane.journal, the
    journal in ``root``; call it holding the tree lock): the label pickle, the label image and, when given, the
    labeller's vertices (klane.io.vertices: tied to the label pickle's bytes).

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
    return write_journaled(root, writes)


def replace_with_backup(path: Path, write, max_tries: int = 100) -> Path | None:
    """Replace ``path`` by ``write(temp)`` and keep its previous bytes as the next numbered backup
    (``<name>.<n>.bak``, never overwritten), both or neither. Returns the backup (None when ``path`` did not
    exist)."""
    if not path.exists():
        write_together([(path, write, False)])
        return None
    old = read_regular(path)  # a FIFO there would block the save (and its lock) forever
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


def start_up(root: Path) -> list:
    """What ``klane app`` does to the tree before it reads it, holding the tree lock (so no other writer's save is
    under way): finish or roll back a torn save (klane.journal.recover), then remove the temp files a killed
    save left (:func:`remove_stale_temps`), sparing those of a torn save that could not be finished. Returns the
    klane.journal.Recovery of each torn save found."""
    lock = TreeWriteLock(root)
    with lock:
        if recover_split(root):  # a klane split (or the app's) killed mid-way: undone, as the next split would
            log.warning("%s: undid an unfinished klane split", root)
        remove_stale_temps(root, [p for r in lock.recovered for p in r.spare])
    return lock.recovered


def remove_stale_temps(root: Path, spare=()) -> list[Path]:
    """Remove klane's temp files beside the files the app writes (root, test/, and each sequence's folder, label
    and label-image folders); returns what was removed. Only plain files named ``.<app file>...<8>.tmp`` (and an
    older klane's ``..<app file>...<8>.tmp.<8>.tmp``), none in ``spare`` (the files of a torn save that could
    not be finished: klane.journal.Recovery.spare). Call it holding the tree lock."""
    folders = [root, root / "test"]
    for seq in sorted((root / "train").glob("seq_*")) if (root / "train").is_dir() else []:
        folders += [seq, seq / "bev_tensor_label", seq / "bev_image_label", seq / VX.FOLDER]
    removed = [path for folder in folders for path in atomic_remove_stale_temps(folder, _APP_FILES, spare)]
    for path in removed:
        log.warning("removed %s, a temp file left by an interrupted save", path)
    return removed
