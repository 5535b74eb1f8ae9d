"""Opening an input file: only a regular file, never a FIFO, socket, device or folder (docs/robustness.md).

``open(path)`` on a FIFO waits forever for a writer, and reading a device may never end. ``open_regular`` opens
with ``O_NONBLOCK`` (so opening a FIFO returns at once), checks with ``fstat`` that what it opened is a regular
file, and only then hands back an ordinary blocking file object. Every reader of a tree's files goes through it.
A file larger than its kind can plausibly hold is refused before a byte of it is read; ``hash_regular`` reads in
fixed chunks, never the whole file.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import BinaryIO

from klane.errors import InputError

__all__ = ["CHUNK_BYTES", "NotRegularFileError", "hash_regular", "open_regular", "read_regular"]

CHUNK_BYTES = 1 << 20

_KINDS = {
    stat.S_IFIFO: "a FIFO",
    stat.S_IFSOCK: "a socket",
    stat.S_IFCHR: "a character device",
    stat.S_IFBLK: "a block device",
    stat.S_IFDIR: "a folder",
}


class NotRegularFileError(InputError):
    """A path that is a FIFO, socket, device or folder where a file was expected (the message names it)."""


def open_regular(path: str | os.PathLike, max_bytes: int | None = None) -> BinaryIO:
    """``open(path, "rb")``, but only of a regular file (a link to one is followed) of at most ``max_bytes`` (None:
    any size); never blocks on opening.

    Raises:
        FileNotFoundError: no such file.
        NotRegularFileError (an InputError, a ValueError): a FIFO, socket, device or folder.
        InputError: larger than ``max_bytes``.
        OSError: any other failure to open (naming the file).
    """
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            kind = _KINDS.get(stat.S_IFMT(mode), "not a regular file")
            raise NotRegularFileError(f"{path}: {kind}, not a regular file; expected a file to read")
        size = os.fstat(fd).st_size
        if max_bytes is not None and size > max_bytes:
            raise InputError(
                f"{Path(path)}: {size} bytes, more than the {max_bytes} a file of this kind can plausibly hold"
            )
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
            while size < len(data) <= max_bytes:  # it grew while read (or reports no size)
                more = f.read(min(CHUNK_BYTES, max_bytes + 1 - len(data)))
                if not more:
                    break
                data += more
            size = len(data)
        if size > max_bytes:
            raise InputError(
                f"{Path(path)}: {size} bytes, more than the {max_bytes} a file of this kind can plausibly hold"
            )
        return data


def hash_regular(path: str | os.PathLike, max_bytes: int, digest) -> os.stat_result:
    """Feed the bytes of a regular file of at most ``max_bytes`` to ``digest`` (hashlib) in chunks; return its stat.

    Raises: as :func:`open_regular`.
    """
    with open_regular(path, max_bytes) as f:
        st = os.fstat(f.fileno())
        left = max_bytes + 1
        while left > 0:
            chunk = f.read(min(CHUNK_BYTES, left))
            if not chunk:
                break
            left -= len(chunk)
            digest.update(chunk)
    if left <= 0:
        raise InputError(f"{Path(path)}: more than the {max_bytes} bytes a file of this kind can plausibly hold")
    return st
