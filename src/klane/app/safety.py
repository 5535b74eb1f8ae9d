"""File-level safety for the app: paths stay inside the data root, every resource carries a version.

A version is a short hash of a file's bytes plus its size, mtime_ns and inode, or ``"absent"`` for a missing
file. A save names the version it was based on; the server refuses it (409) when the file changed since.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from klane.io.files import NotRegularFileError, read_regular

ABSENT = "absent"


class AppError(Exception):
    """An error answered to the client: HTTP ``status`` and a one-line ``message``."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status
        self.message = message


def file_version(path: Path) -> str:
    """Version of one file: ``"absent"`` when it does not exist."""
    try:
        st = os.stat(path)
        data = read_regular(path)  # never blocks on a FIFO
    except FileNotFoundError:
        return ABSENT
    except NotRegularFileError as exc:  # a FIFO, device or folder where the tree has a file
        raise AppError(422, str(exc)) from None
    digest = hashlib.sha256(data)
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
            detail = f"{resource} was created since you loaded it (another tab or tool, or a save this page did not see)"
        else:
            detail = f"{resource} changed since you loaded it (another tab or tool saved it)"
        raise AppError(409, f"{detail}; reload the frame and redo your change (nothing was written)")


def relative_name(root: Path, path: Path) -> str:
    try:
        return str(Path(path).relative_to(root))
    except ValueError:
        return str(path)


def check_inside(root_real: Path, path: Path, root_shown: Path | None = None) -> Path:
    """Return ``path`` if it (following every symlink) lies inside the data root; else AppError 403."""
    real = Path(os.path.realpath(path))
    if not real.is_relative_to(root_real):
        name = relative_name(root_shown or root_real, Path(path))
        raise AppError(403, f"{name}: resolves outside the data root; refused")
    return Path(path)


def check_writable_target(root_real: Path, path: Path, root_shown: Path | None = None) -> Path:
    """A file about to be written: its folder (and the file, if it is a symlink) must resolve inside the root."""
    path = Path(path)
    check_inside(root_real, path.parent, root_shown)
    if path.is_symlink():
        check_inside(root_real, path, root_shown)
    return path
