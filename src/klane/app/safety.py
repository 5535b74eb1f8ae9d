"""File-level safety for the app: paths stay inside the data root, every resource carries a version.

A version is a short hash of a file's bytes plus its size, mtime_ns and inode, or ``"absent"`` for a missing
file. A save names the version it was based on; the server refuses it (409) when the file changed since.
"""

from __future__ import annotations

import hashlib
import os
import stat
from pathlib import Path

from klane.io.files import hash_regular
from klane.io.pickles import MAX_PICKLE_BYTES
from klane.io.text import MAX_SEQUENCE_FILE_BYTES, MAX_TEST_DESCRIPTIONS_BYTES
from klane.io.vertices import MAX_BYTES as MAX_VERTICES_BYTES

ABSENT = "absent"
# The most bytes the app reads or hashes of each file it versions: klane.io's limits for the kind.
MAX_BYTES = {
    "label": MAX_PICKLE_BYTES["label"],
    "bev_image_label": MAX_PICKLE_BYTES["bev_image"],
    "calib": MAX_SEQUENCE_FILE_BYTES,
    "descriptions": MAX_TEST_DESCRIPTIONS_BYTES,
    "vertices": MAX_VERTICES_BYTES,
}


class AppError(Exception):
    """An error answered to the client: HTTP ``status`` and a one-line ``message``."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status
        self.message = message


def file_version(path: Path, max_bytes: int) -> str:
    """Version of one file: ``"absent"`` when it does not exist. Hashed in chunks; a file larger than
    ``max_bytes`` (klane.io's limit for its kind) or not a regular file (a FIFO would block) is refused (422)
    before a byte is read."""
    digest = hashlib.sha256()
    try:
        st = hash_regular(path, max_bytes, digest)
    except FileNotFoundError:
        return ABSENT
    except ValueError as exc:
        raise AppError(422, str(exc)) from None
    digest.update(f"|{st.st_size}|{st.st_mtime_ns}|{st.st_ino}".encode())
    return digest.hexdigest()[:24]


def text_version(text: str | None) -> str:
    """Version of a piece of text (one line of a shared file); ``"absent"`` for None."""
    if text is None:
        return ABSENT
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:24]


def combined_version(*versions: str) -> str:
    """One version for a resource made of several files (label pickle + label image)."""
    if all(v == ABSENT for v in versions):
        return ABSENT
    return hashlib.sha256("|".join(versions).encode()).hexdigest()[:24]


def check_version(resource: str, base_version: str | None, current: str) -> None:
    """Refuse (409) a save whose base version is not the current one."""
    if base_version != current:
        if current == ABSENT:
            detail = f"{resource} was deleted since you loaded it"
        elif base_version == ABSENT:
            detail = (
                f"{resource} was created since you loaded it (another tab or tool, or a save this page did not see)"
            )
        else:
            detail = f"{resource} changed since you loaded it (another tab or tool saved it)"
        raise AppError(409, f"{detail}; reload the frame and redo your change (nothing was written)")


def relative_name(root: Path, path: Path) -> str:
    try:
        return str(Path(path).relative_to(root))
    except ValueError:
        return str(path)


def check_inside(root_real: Path, path: Path, root_shown: Path | None = None) -> Path:
    """Return ``path`` if it (following every symlink) lies inside the data root; else AppError 403. A path that
    exists must be a regular file or a folder (422 for a FIFO, device or socket: reading one would block or never
    end)."""
    real = Path(os.path.realpath(path))
    if not real.is_relative_to(root_real):
        name = relative_name(root_shown or root_real, Path(path))
        raise AppError(403, f"{name}: resolves outside the data root; refused")
    try:
        mode = os.stat(real).st_mode
    except OSError:
        mode = None
    if mode is not None and not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        name = relative_name(root_shown or root_real, Path(path))
        raise AppError(422, f"{name}: not a regular file (a FIFO, device or socket); refused")
    return Path(path)


def check_writable_target(root_real: Path, path: Path, root_shown: Path | None = None) -> Path:
    """A file about to be written: its folder (and the file, if it is a symlink) must resolve inside the root."""
    path = Path(path)
    check_inside(root_real, path.parent, root_shown)
    if path.is_symlink():
        check_inside(root_real, path, root_shown)
    return path
