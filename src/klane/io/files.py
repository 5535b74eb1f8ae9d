"""Opening an input file safely: a regular file of bounded size, or a one-line ValueError naming it.

A FIFO, a device or a folder where a file is expected is refused without blocking (opened non-blocking, checked on
the opened descriptor, so nothing can swap the file between the check and the read); a file larger than its kind
can plausibly hold is refused before a byte of it is read; hashing reads in fixed chunks, never the whole file.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import BinaryIO

__all__ = ["CHUNK_BYTES", "hash_regular", "open_regular", "read_regular"]

CHUNK_BYTES = 1 << 20


def open_regular(path: str | os.PathLike, max_bytes: int) -> BinaryIO:
    """``path`` opened for reading in binary mode.

    Raises:
        FileNotFoundError: it does not exist.
        ValueError: not a regular file (a FIFO, device, socket or folder), or larger than ``max_bytes``.
    """
    path = Path(path)
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)  # a FIFO's open does not wait for a writer
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise ValueError(f"{path}: a folder, not a file")
        if not stat.S_ISREG(st.st_mode):
            raise ValueError(f"{path}: not a regular file (a FIFO, device or socket); refused")
        if st.st_size > max_bytes:
            raise ValueError(
                f"{path}: {st.st_size} bytes, more than the {max_bytes} a file of this kind can plausibly hold"
            )
        os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_regular(path: str | os.PathLike, max_bytes: int) -> bytes:
    """The bytes of a regular file of at most ``max_bytes`` (a file that grows past it meanwhile is refused too).

    Raises: as :func:`open_regular`.
    """
    with open_regular(path, max_bytes) as f:
        size = os.fstat(f.fileno()).st_size
        data = f.read(size + 1)  # read(n) allocates n bytes first: ask for what the file holds, not for the limit
        while size < len(data) <= max_bytes:  # it grew since: read on, in chunks, up to the limit
            more = f.read(min(CHUNK_BYTES, max_bytes + 1 - len(data)))
            if not more:
                break
            data += more
    if len(data) > max_bytes:
        raise ValueError(f"{path}: more than the {max_bytes} bytes a file of this kind can plausibly hold")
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
        raise ValueError(f"{path}: more than the {max_bytes} bytes a file of this kind can plausibly hold")
    return st
