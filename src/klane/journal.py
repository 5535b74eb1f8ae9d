"""Saves of several files of a tree that survive a kill at any point: the tree lock, a journal, and recovery.

A label save changes three files together (the label pickle, the label image and the labeller's vertices). A
kill between their renames used to leave some new and some old. :func:`write_journaled` writes them so that a
kill at any moment leaves the tree either as it was or, after :func:`recover`, as the save meant it:

1. each new file is written complete (flushed and fsync'd) to a temp beside its target, ``.<name>.<8>.tmp``;
2. each existing target gets a hard link under such a temp name: its kept old version;
3. the journal ``ROOT/.klane-journal.<8>.json`` is written atomically: per file the target, the new temp with
   its size and SHA-256, and the kept old version (or none: the file is new);
4. the targets are replaced in turn (renames);
5. the journal is removed, then the kept old versions.

A kill before 3 changed no target: the temps are a killed writer's (:func:`klane.atomic.remove_stale_temps`
removes them at the next start). A kill after 3 leaves the journal, and :func:`recover` finishes the save: every
new file is complete (the journal was written after them), so each temp still there is renamed in (roll
forward). Only when that is impossible (a new file missing or not as the journal says, a file created by someone
else meanwhile) does it roll back: each kept old version is renamed back and each file the save created is
removed; and when the files changed since in a way that fits neither, it touches nothing and leaves the journal
(``klane check`` reports it). The kept old version of a torn save is never deleted before one of the two is done.

:class:`TreeLock` is the one lock of a tree's writers (the app's saves, ``klane upgrade``): an exclusive
``flock`` on the data root folder (no lock file in the tree), and taking it finishes a torn save first.

A journal names only files of the tree: a target (relative, no ``..``, in a folder that resolves inside the
tree, not a link) and its temps, named ``.<target name>.<8 hex>.tmp`` beside it. A journal that breaks this is
not acted on (a tree from someone else may hold anything).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import re
import secrets
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Self

from klane.atomic import atomic_write_bytes, remove_stale_temps, write_temp_for

log = logging.getLogger(__name__)

FORMAT = "klane-journal-1"
JOURNAL_PREFIX = ".klane-journal."
JOURNAL_NAME = re.compile(r"^\.klane-journal\.[0-9a-f]{8}\.json$")
MAX_JOURNAL_BYTES = 64 * 1024
MAX_ENTRIES = 16
LOCK_WAIT_S = 10.0  # the longest a writer waits for another writer of the tree
_HEX8 = re.compile(r"^[0-9a-f]{8}$")


class TreeBusyError(TimeoutError):
    """Another writer held the tree lock for longer than the wait."""


class TreeLock:
    """Held around a tree writer's checks and writes: a thread lock, then ``flock`` on the data root folder.

    Taking it finishes (or rolls back) a torn save first (:func:`recover`). Where the folder cannot be locked (a
    file system without flock), the thread lock alone is used (and said once).

    Raises (on enter):
        TreeBusyError: another writer (another thread of this process or another process) held it for
            ``wait_s``.
    """

    def __init__(self, root: str | os.PathLike, wait_s: float = LOCK_WAIT_S):
        self.root = Path(root)
        self.wait_s = wait_s
        self._thread_lock = threading.Lock()
        self._fd: int | None = None
        self._warned = False
        self.recovered: list[Recovery] = []  # what the last enter found and did

    def __enter__(self) -> Self:
        deadline = time.monotonic() + self.wait_s
        if not self._thread_lock.acquire(timeout=self.wait_s):  # a save of this process stuck (a FIFO, a hung disk)
            raise TreeBusyError(f"{self.root}: another save of this klane process is still writing")
        try:
            self._fd = self._lock_folder(deadline)
            self.recovered = recover(self.root)
        except BaseException:
            self._release()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self._release()

    def _release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing releases the flock
            self._fd = None
        self._thread_lock.release()

    def _lock_folder(self, deadline: float) -> int | None:
        import fcntl

        fd = os.open(self.root, os.O_RDONLY)
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                return fd
            except BlockingIOError:
                if time.monotonic() > deadline:
                    os.close(fd)
                    raise TreeBusyError(f"{self.root}: another klane writer on this tree is saving") from None
                time.sleep(0.005)
            except OSError as exc:
                os.close(fd)
                if not self._warned:
                    log.warning(
                        "%s: cannot lock (%s): writes are not serialised with other klane writers", self.root, exc
                    )
                    self._warned = True
                return None


def _temp_for(target: Path) -> Path:
    return target.with_name(f".{target.name}.{secrets.token_hex(4)}.tmp")


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)
    return h.hexdigest()


def _fsync_folder(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@dataclass
class _Entry:
    target: Path
    temp: Path
    size: int
    sha256: str
    keep: Path | None  # the kept old version (a hard link), None: the target did not exist
    new: bool  # the target must not exist (it is created by link, never replaced)


def write_journaled(
    root: str | os.PathLike, writes: Sequence[tuple[str | os.PathLike, Callable[[Path], object], bool]]
) -> list[Path]:
    """Write several files of the tree at ``root`` all or none, across a kill at any point (the module docstring).
    Call it holding :class:`TreeLock`.

    Args:
        writes: (target, write, new) per file, as for :func:`klane.atomic.write_together`: ``write(path)`` writes
            the complete file at ``path`` (a klane writer; it writes the temp in place, no temp of its own);
            ``new`` refuses a target that appeared meanwhile (FileExistsError, nothing changed).

    Returns:
        The targets. An OSError names the target it concerns, not a temp name.
    """
    root = Path(root)
    entries: list[_Entry] = []
    temps: list[Path] = []
    keeps: list[Path] = []
    journal: Path | None = None
    done: list[_Entry] = []
    try:
        _write_temps(writes, entries, temps)
        _keep_old_versions(entries, keeps)
        for folder in {e.target.parent for e in entries}:
            _fsync_folder(folder)
        journal = root / f"{JOURNAL_PREFIX}{secrets.token_hex(4)}.json"
        atomic_write_bytes(journal, _journal_bytes(root, entries), overwrite=False)
        _fsync_folder(root)
        _rename_in(entries, done)
        for folder in {e.target.parent for e in entries}:
            _fsync_folder(folder)
    except BaseException:
        if journal is not None and os.path.lexists(journal):
            _undo(journal, done)
        _remove(temps + keeps)
        raise
    journal.unlink()
    _remove(temps + keeps)
    return [e.target for e in entries]


def _write_temps(writes, entries: list[_Entry], temps: list[Path]) -> None:
    """Each file of ``writes`` written complete to a temp beside its target: the temp goes on ``temps`` before it
    is written (for the clean-up), its entry on ``entries`` once written. An OSError names the target."""
    for target, write, new in writes:
        target = Path(target)
        temp = _temp_for(target)
        temps.append(temp)
        write_temp_for(target, temp, write)
        entries.append(_Entry(target, temp, temp.stat().st_size, _digest(temp), None, bool(new)))


def _keep_old_versions(entries: list[_Entry], keeps: list[Path]) -> None:
    """The old version of each replaced target kept as a hard link (``e.keep``, also put on ``keeps``)."""
    for e in entries:
        if not e.new and os.path.lexists(e.target):
            e.keep = _temp_for(e.target)
            os.link(e.target, e.keep)
            keeps.append(e.keep)


def _rename_in(entries: list[_Entry], done: list[_Entry]) -> None:
    """Each temp linked (a new file) or renamed over its target, in order; each entry put on ``done`` once in."""
    for e in entries:
        if e.new:
            try:
                os.link(e.temp, e.target)  # fails if another writer created it since the caller looked
            except FileExistsError:
                raise FileExistsError(f"{e.target}: already exists (created meanwhile); nothing was written")
        else:
            os.replace(e.temp, e.target)
        done.append(e)


def _undo(journal: Path, done: list[_Entry]) -> None:
    """The files ``done`` put back as they were, newest first, and the journal removed; an OSError is logged and
    raised, leaving the journal, the temps and the kept versions for recover()."""
    try:
        _roll_back(done)  # the same rule as recovery: only a target that still holds this save's file is removed
        journal.unlink()
    except OSError:
        log.warning("%s: a save could not be undone; the next writer of the tree finishes it", journal)
        raise  # the journal, the temps and the kept versions stay for recover()


def _remove(paths: list[Path]) -> None:
    for path in paths:
        with contextlib.suppress(OSError):
            if os.path.lexists(path):
                os.unlink(path)


def _rel(root: Path, path: Path) -> str:
    return Path(os.path.relpath(path, root)).as_posix()


def _journal_bytes(root: Path, entries: list[_Entry]) -> bytes:
    data = {
        "format": FORMAT,
        "files": [
            {
                "target": _rel(root, e.target),
                "temp": e.temp.name,
                "size": e.size,
                "sha256": e.sha256,
                "keep": e.keep.name if e.keep is not None else None,
                "new": e.new,
            }
            for e in entries
        ],
    }
    return (json.dumps(data, indent=1) + "\n").encode("utf-8")


# ---- recovery ------------------------------------------------------------------------------------------------------


@dataclass
class Recovery:
    """What :func:`recover` found in one journal and did.

    Attributes:
        journal: the journal file.
        action: "rolled forward", "rolled back", or "left" (nothing done: ``reason`` says why).
        targets: the files of the save.
        renamed: how many of them the save had renamed in before it stopped.
        spare: temps and kept versions a left journal names (stale-temp removal must leave them).
    """

    journal: Path
    action: str
    targets: list[Path] = field(default_factory=list)
    renamed: int = 0
    reason: str = ""
    spare: list[Path] = field(default_factory=list)

    @property
    def summary(self) -> str:
        names = ", ".join(str(t) for t in self.targets) or "no files"
        return f"{self.journal}: a save cut short ({self.renamed} of {len(self.targets)} file(s) renamed in: {names})"

    def describe(self) -> str:
        return f"{self.summary}: {self.action}" + (f" ({self.reason})" if self.reason else "")


def journals(root: str | os.PathLike) -> list[Path]:
    """The journal files in ``root`` (plain files named ``.klane-journal.<8 hex>.json``)."""
    try:
        entries = list(os.scandir(root))
    except OSError:
        return []
    return sorted(Path(e.path) for e in entries if JOURNAL_NAME.match(e.name) and e.is_file(follow_symlinks=False))


def _load(root: Path, journal: Path) -> list[_Entry]:
    """The journal's entries, each checked to name a file of the tree (ValueError saying why not)."""
    with open(journal, "rb") as f:
        raw = f.read(MAX_JOURNAL_BYTES + 1)
    if len(raw) > MAX_JOURNAL_BYTES:
        raise ValueError(f"larger than {MAX_JOURNAL_BYTES} bytes")
    try:
        data = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise ValueError(f"not JSON ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT or not isinstance(data.get("files"), list):
        raise ValueError(f"not a klane journal (expected format {FORMAT!r} with a list of files)")
    files = data["files"]
    if not 1 <= len(files) <= MAX_ENTRIES:
        raise ValueError(f"{len(files)} files; expected 1 to {MAX_ENTRIES}")
    real_root = os.path.realpath(root)
    entries = [_load_entry(root, real_root, item) for item in files]
    if len({e.target for e in entries}) != len(entries):
        raise ValueError("a target is listed twice")
    return entries


def _load_entry(root: Path, real_root: str, item: object) -> _Entry:
    """One file entry of a journal, checked (ValueError saying why not)."""
    if not isinstance(item, dict):
        raise ValueError("a file entry is not an object")  # noqa: TRY004 (a bad file)
    rel, target = _load_target(root, real_root, item.get("target"))
    temp, keep = _load_temp_names(item, rel, target)
    size, sha, new = item.get("size"), item.get("sha256"), item.get("new")
    if not (isinstance(size, int) and not isinstance(size, bool) and size >= 0):
        raise ValueError(f"size {size!r} of {rel!r}")
    if not (isinstance(sha, str) and re.fullmatch(r"[0-9a-f]{64}", sha)):
        raise ValueError(f"sha256 {sha!r} of {rel!r}")
    if not isinstance(new, bool):
        raise ValueError(f"new {new!r} of {rel!r}")  # noqa: TRY004 (a bad file)
    return _Entry(target, temp, size, sha, keep, new)


def _load_target(root: Path, real_root: str, rel: object) -> tuple[str, Path]:
    """An entry's target: a relative path to a file (not a link) in a folder of the tree, or ValueError."""
    if not isinstance(rel, str) or not rel or "\\" in rel or any(ord(c) < 32 or ord(c) == 127 for c in rel):
        raise ValueError(f"target {rel!r} is not a relative path")
    parts = PurePosixPath(rel).parts
    if PurePosixPath(rel).is_absolute() or any(p in ("..", ".") for p in parts):
        raise ValueError(f"target {rel!r} is not a path inside the tree")
    target = root.joinpath(*parts)
    folder_real = os.path.realpath(target.parent)
    if os.path.commonpath([real_root, folder_real]) != real_root:
        raise ValueError(f"target {rel!r} lies in a folder outside the tree")
    if os.path.islink(target):
        raise ValueError(f"target {rel!r} is a link")
    return rel, target


def _load_temp_names(item: dict, rel: str, target: Path) -> tuple[Path, Path | None]:
    """An entry's temp and kept version (None: none) beside ``target``, named .<name>.<8 hex>.tmp, or ValueError."""
    names = []
    for key in ("temp", "keep"):
        name = item.get(key)
        if name is None and key == "keep":
            names.append(None)
            continue
        prefix, suffix = f".{target.name}.", ".tmp"
        if not (
            isinstance(name, str)
            and name.startswith(prefix)
            and name.endswith(suffix)
            and _HEX8.match(name[len(prefix) : -len(suffix)])
        ):
            raise ValueError(f"{key} {name!r} of {rel!r} is not named .<name>.<8 hex>.tmp")
        names.append(target.with_name(name))
    return names[0], names[1]


def _is_regular(path: Path) -> bool:
    try:
        st = os.lstat(path)
    except OSError:
        return False
    import stat

    return stat.S_ISREG(st.st_mode)


def _holds(path: Path | None, e: _Entry) -> bool:
    """Whether ``path`` is a plain file with the save's new bytes for ``e``."""
    if path is None or not _is_regular(path):
        return False
    try:
        return path.stat().st_size == e.size and _digest(path) == e.sha256
    except OSError:
        return False


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def _inspect(root: Path, journal: Path) -> tuple[list[_Entry] | None, Recovery]:
    try:
        entries = _load(root, journal)
    except (ValueError, OSError) as exc:
        return None, Recovery(journal, "left", reason=f"not acted on: {exc}")
    rec = Recovery(journal, "", [e.target for e in entries])
    rec.renamed = sum(_holds(e.target, e) for e in entries)
    rec.spare = [e.temp for e in entries] + [e.keep for e in entries if e.keep is not None]
    return entries, rec


def _forward_possible(e: _Entry) -> bool:
    if _holds(e.target, e):
        return True
    if not _holds(e.temp, e):
        return False
    return not (e.new and os.path.lexists(e.target))


def _back_possible(e: _Entry) -> bool:
    if e.keep is None:  # the save created the file: it is absent or the save's
        return not os.path.lexists(e.target) or _holds(e.target, e)
    # the kept old version is there and the target is still it, or the save's new file
    return _is_regular(e.keep) and (
        _same_file(e.keep, e.target) or _holds(e.target, e) or not os.path.lexists(e.target)
    )


def plan(root: str | os.PathLike) -> list[Recovery]:
    """What :func:`recover` would do with each journal in ``root``, without doing it (``klane check``)."""
    root = Path(root)
    out = []
    for journal in journals(root):
        entries, rec = _inspect(root, journal)
        if entries is not None:
            rec.action, rec.reason = _decide(entries)
        out.append(rec)
    return out


def _decide(entries: list[_Entry]) -> tuple[str, str]:
    if all(_forward_possible(e) for e in entries):
        return "rolled forward", ""
    if all(_back_possible(e) for e in entries):
        return "rolled back", "a new file was missing or not as written"
    return "left", "the files changed since in a way that fits neither the save nor the files before it"


def _roll_forward(entries: list[_Entry]) -> None:
    """Each target not yet holding the save's new file gets it: the temp linked (a new file) or renamed in."""
    for e in entries:
        if not _holds(e.target, e):
            if e.new:
                os.link(e.temp, e.target)
            else:
                os.replace(e.temp, e.target)


def _roll_back(entries: list[_Entry]) -> None:
    """Each target put back as before the save, last first: a file the save created removed, a replaced one's
    kept version renamed back (where the target is not still it)."""
    for e in reversed(entries):
        if e.keep is None:
            if _holds(e.target, e):
                e.target.unlink()
        elif not _same_file(e.keep, e.target):
            os.replace(e.keep, e.target)


def recover(root: str | os.PathLike) -> list[Recovery]:
    """Finish or roll back every torn save in ``root`` (call holding the tree lock; :class:`TreeLock` does).

    Returns one :class:`Recovery` per journal found (none: nothing to do). A journal left (``action`` "left")
    names the temps and kept versions that must stay (``spare``)."""
    root = Path(root)
    remove_stale_temps(root, [JOURNAL_PREFIX[1:]])  # a journal cut short while it was written: no save began
    out = []
    for journal in journals(root):
        entries, rec = _inspect(root, journal)
        out.append(rec)
        if entries is None:
            log.warning("%s", rec.describe())
            continue
        rec.action, rec.reason = _decide(entries)
        try:
            if rec.action == "rolled forward":
                _roll_forward(entries)
            elif rec.action == "rolled back":
                _roll_back(entries)
            else:
                log.warning("%s", rec.describe())
                continue
            for folder in {e.target.parent for e in entries}:
                _fsync_folder(folder)
            journal.unlink()
        except OSError as exc:
            rec.action, rec.reason = "left", f"{rec.action} stopped: {exc}"
            log.warning("%s", rec.describe())
            continue
        rec.spare = []
        _remove([e.temp for e in entries] + [e.keep for e in entries if e.keep is not None])
        log.warning("%s", rec.describe())
    return out
