"""Opening an input file: only a regular file, never a FIFO, socket, device or folder (docs/robustness.md).

``open(path)`` on a FIFO waits forever for a writer, and reading a device may never end. ``open_regular`` opens
with ``O_NONBLOCK`` (so opening a FIFO returns at once), checks with ``fstat`` that what it opened is a regular
file, and only then hands back an ordinary blocking file object. Every reader of a tree's files goes through it.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import BinaryIO

from klane.errors import InputError

__all__ = ["NotRegularFileError", "open_regular", "read_regular"]

_KINDS = {stat.S_IFIFO: "a FIFO", stat.S_IFSOCK: "a socket", stat.S_IFCHR: "a character device",
          stat.S_IFBLK: "a block device", stat.S_IFDIR: "a folder"}  # fmt: skip


class NotRegularFileError(InputError):
    """A path that is a FIFO, socket, device or folder where a file was expected (the message names it)."""


def open_regular(path: str | os.PathLike) -> BinaryIO:
    """``open(path, "rb")``, but only of a regular file (a link to one is followed); never blocks on opening.

    Raises:
        FileNotFoundError: no such file.
        NotRegularFileError (an InputError, a ValueError): a FIFO, socket, device or folder.
        OSError: any other failure to open (naming the file).
    """
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            kind = _KINDS.get(stat.S_IFMT(mode), "not a regular file")
            raise NotRegularFileError(f"{path}: {kind}, not a regular file; expected a file to read")
        os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_regular(path: str | os.PathLike, max_bytes: int | None = None) -> bytes:
    """The bytes of a regular file (``open_regular``), refusing one larger than ``max_bytes`` before reading.

    Raises:
        ValueError: larger than ``max_bytes`` (naming the file), or not a regular file.
    """
    with open_regular(path) as f:
        if max_bytes is None:
            return f.read()
        size = os.fstat(f.fileno()).st_size
        if size <= max_bytes:
            data = f.read(size + 1)  # read(n) allocates n bytes at once: never more than the file's size
            while len(data) > size and len(data) <= max_bytes:  # it grew while read (or reports no size)
                more = f.read(min(1 << 20, max_bytes + 1 - len(data)))
                if not more:
                    break
                data += more
            size = len(data)
        if size > max_bytes:
            raise InputError(f"{Path(path)}: {size} bytes, more than the {max_bytes} a file of this kind can "
                             f"plausibly hold")  # fmt: skip
        return data
