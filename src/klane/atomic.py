"""Atomic file writes: a temp file in the target's folder, fsync, then rename over the final name.

A crash or Ctrl-C never leaves a half-written file under a final name, and ``overwrite=False`` refuses to
replace an existing file (labels, descriptions and checkpoints are never overwritten unless asked).
"""

from __future__ import annotations

import contextlib
import contextvars
import glob
import os
import re
import secrets
import stat
import tempfile
from collections.abc import Callable, Collection, Iterator, Sequence
from pathlib import Path
from typing import BinaryIO


def _default_mode() -> int:
    # mkstemp creates 0600 files; a dataset file should get the usual 0666 & ~umask like open() would give it.
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


_FILE_MODE = _default_mode()
# The temp file a multi-file write is filling (write_together, klane.journal): atomic_write writes it in place, so
# a writer of that temp makes no temp of its own (once named ``..<name>.<8>.tmp.<8>.tmp``, left by a kill).
_IN_PLACE: contextvars.ContextVar[Path | None] = contextvars.ContextVar("klane_atomic_in_place", default=None)


@contextlib.contextmanager
def write_temp_in_place(temp: str | os.PathLike) -> Iterator[None]:
    """Within this, :func:`atomic_write` of exactly ``temp`` writes ``temp`` itself (created exclusively, flushed
    and fsync'd): ``temp`` is a fresh temp name that the caller renames in only once it is complete."""
    token = _IN_PLACE.set(Path(temp))
    try:
        yield
    finally:
        _IN_PLACE.reset(token)


def write_temp_for(target: Path, temp: Path, write) -> None:
    """``write(temp)`` writing ``temp`` itself, complete (:func:`write_temp_in_place`), as the stand-in of
    ``target``: an OSError (a full disk, a read-only folder) names ``target``, not the temp."""
    try:
        with write_temp_in_place(temp):
            write(temp)
    except OSError as exc:
        if exc.errno is None:
            raise
        raise OSError(exc.errno, exc.strerror, str(target)) from None


_NODE_KINDS = {
    stat.S_IFIFO: "a FIFO",
    stat.S_IFSOCK: "a socket",
    stat.S_IFCHR: "a character device",
    stat.S_IFBLK: "a block device",
}


def check_replaceable(path: str | os.PathLike, option: str = "") -> None:
    """Refuse to replace what klane never writes: a device, FIFO or socket, or a link to one (``/dev/null``, a
    link to ``/proc/self/fd/1``). A rename over it would put a file where the node was (as root, in /dev too).
    Nothing there, a regular file or a link to one: fine.

    Raises:
        InputError (a ValueError): naming the path, what it is, and ``option`` when given.
    """
    try:
        mode = os.stat(path).st_mode
    except OSError:  # nothing there, a dangling link: the write creates a file
        return
    if stat.S_ISREG(mode) or stat.S_ISDIR(mode):
        return
    from klane.errors import InputError

    kind = _NODE_KINDS.get(stat.S_IFMT(mode), "not a regular file")
    link = " (through a link)" if os.path.islink(path) else ""
    given = f"{option} " if option else ""
    raise InputError(f"{path}: {kind}{link}, not a file; {given}replaces only a file klane writes, choose a file name")


def atomic_write_bytes(path: str | os.PathLike, data: bytes, overwrite: bool = True) -> Path:
    """Write ``data`` to ``path`` atomically.

    Raises:
        FileExistsError: ``path`` exists and ``overwrite`` is False.
    """
    return atomic_write(path, lambda f: f.write(data), overwrite=overwrite)


def atomic_write(path: str | os.PathLike, write: Callable[[BinaryIO], object], overwrite: bool = True) -> Path:
    """Write ``path`` atomically with ``write(f)`` on a binary file object (streams, e.g. ``pickle.dump``).

    Raises:
        FileExistsError: ``path`` exists and ``overwrite`` is False.
    """
    path = Path(path)
    if _IN_PLACE.get() == path:
        return _write_in_place(path, write)
    if not overwrite and path.exists():
        raise FileExistsError(f"{path}: already exists; pass overwrite=True (--overwrite) to replace it")
    check_replaceable(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:  # a read-only or full folder: name the file, not the temp name
        raise OSError(exc.errno, exc.strerror, str(path)) from None
    try:
        os.chmod(tmp, _FILE_MODE)
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        if not overwrite:
            # link() fails if the target appeared meanwhile, so a concurrent writer cannot be clobbered.
            try:
                os.link(tmp, path)
            except FileExistsError:
                raise FileExistsError(f"{path}: already exists; pass overwrite=True (--overwrite) to replace it")
            os.unlink(tmp)
        else:
            os.replace(tmp, path)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError) and exc.errno is not None and exc.filename in (None, tmp):
            # A full disk fails in write() or fsync(), with no file name: name the file being written.
            raise OSError(exc.errno, exc.strerror, str(path)) from None
        raise
    return path


def _write_in_place(path: Path, write: Callable[[BinaryIO], object]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, _FILE_MODE)
    try:
        os.chmod(path, _FILE_MODE)  # as open() under the umask would, without depending on it
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(path)
        raise
    return path


TEMP_NAME = re.compile(r"^\..+\.[a-z0-9_]{8}\.tmp$")  # .<name>.<8 random characters>.tmp, as mkstemp names them


def remove_stale_temps(
    folder: str | os.PathLike, names: Sequence[str], spare: Collection[str | os.PathLike] = ()
) -> list[Path]:
    """Remove the temp files that interrupted writes of this module left in ``folder`` for files whose names start
    with one of ``names``: plain files named ``.<name>.<8 characters>.tmp`` (:data:`TEMP_NAME`), and the temp of
    such a temp an older klane made (``..<name>.<8>.tmp.<8>.tmp``), nothing else (no folder, no link, no other
    name, nothing in ``spare``: e.g. the files of a torn save, klane.journal). Returns what was removed; a folder
    that cannot be read removes nothing."""
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return []
    spared = {os.path.abspath(p) for p in spare}
    removed = []
    for entry in entries:
        name = entry.name[2:] if entry.name.startswith("..") else entry.name[1:]
        if not (TEMP_NAME.match(entry.name) and name.startswith(tuple(names))):
            continue
        if os.path.abspath(entry.path) in spared:
            continue
        if entry.is_file(follow_symlinks=False):
            try:
                os.unlink(entry.path)
            except OSError:
                continue
            removed.append(Path(entry.path))
    return removed


def write_together(
    writes: Sequence[tuple[str | os.PathLike, Callable[[Path], object], bool]], temp_prefix: str = ""
) -> list[Path]:
    """Write several files all or none: ``write(temp)`` makes each beside its target, then all are renamed in.

    Args:
        writes: (target, write, new) per file: ``write(path)`` writes the complete file at ``path`` (any klane
            writer with overwrite=True); ``new`` refuses a target that appeared meanwhile (FileExistsError).

    1. Every file is written to a temp name beside its target (``.<name>.<random>.tmp``); a failure here (a full
       disk, a read-only folder) removes them all and no target changed.
    2. Each target is then replaced in turn, its old version kept as a hard link under a temp name; a failure
       puts back the targets already replaced (and removes new ones), so the files change together or not at all.

    ``temp_prefix`` goes before the target's name in its temps (``.<prefix><name>.<random>.tmp``): a writer whose
    temps another's stale-temp removal must not take (``klane upgrade``) names them apart.

    Returns:
        The targets. An OSError names the target it concerns, not a temp name.
    """
    targets = [Path(target) for target, _, _ in writes]
    temps: list[Path] = []
    try:
        for target, (_, write, _) in zip(targets, writes):
            temp = target.with_name(f".{temp_prefix}{target.name}.{secrets.token_hex(4)}.tmp")
            temps.append(temp)
            write_temp_for(target, temp, write)
        _rename_together(targets, temps, [new for _, _, new in writes], temp_prefix)
    finally:
        for temp in temps:
            if os.path.lexists(temp):
                os.unlink(temp)
    return targets


def _rename_together(targets: list[Path], temps: list[Path], new: list[bool], temp_prefix: str = "") -> None:
    done: list[tuple[Path, Path | None]] = []  # (target, its old version's link or None)
    try:
        for target, temp, must_be_new in zip(targets, temps, new):
            if must_be_new:
                try:
                    os.link(temp, target)  # fails if another writer created it since the caller looked
                except FileExistsError:
                    raise FileExistsError(f"{target}: already exists (created meanwhile); nothing was written")
                done.append((target, None))
                continue
            keep = (
                target.with_name(f".{temp_prefix}{target.name}.{secrets.token_hex(4)}.tmp") if target.exists() else None
            )
            if keep is not None:
                os.link(target, keep)
            done.append((target, keep))
            os.replace(temp, target)
        for _, keep in done:
            if keep is not None:
                os.unlink(keep)
    except BaseException:
        for target, keep in reversed(done):
            if keep is None:
                target.unlink(missing_ok=True)
            elif os.path.lexists(keep):
                os.replace(keep, target)
        raise


def atomic_write_text(path: str | os.PathLike, text: str, overwrite: bool = True) -> Path:
    """Write ``text`` (UTF-8, newlines as given) to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"), overwrite=overwrite)


def next_backup_path(path: str | os.PathLike) -> Path:
    """The first free ``<name>.<n>.bak`` beside ``path`` after the highest number taken (n = 1, 2, ...)."""
    path = Path(path)
    prefix = path.name + "."
    taken = [p.name[len(prefix) : -len(".bak")] for p in path.parent.glob(f"{glob.escape(path.name)}.*.bak")]
    return path.with_name(
        f"{path.name}.{max((int(t) for t in taken if t.isascii() and t.isdigit()), default=0) + 1}.bak"
    )


def numbered_backup(path: str | os.PathLike, max_tries: int = 1000) -> Path | None:
    """Copy ``path`` to the next free ``<name>.<n>.bak`` beside it (n = 1, 2, ...) before it is replaced.

    An existing backup is never overwritten (each is created exclusively, so two savers cannot pick one number).

    Returns:
        The backup written, or None when ``path`` does not exist.

    Raises:
        FileExistsError: no free number in ``max_tries`` tries (nothing was written).
        InputError (a ValueError): ``path`` is a FIFO, device or socket (or a link to one).
    """
    path = Path(path)
    check_replaceable(path)  # a FIFO there would block the read forever (holding the app's save lock)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None
    first = int(next_backup_path(path).name.rsplit(".", 2)[1])
    for n in range(first, first + max_tries):
        try:
            return atomic_write_bytes(path.with_name(f"{path.name}.{n}.bak"), data, overwrite=False)
        except FileExistsError:
            continue
    raise FileExistsError(f"{path}: no free backup number after {max_tries} tries; nothing was written")
