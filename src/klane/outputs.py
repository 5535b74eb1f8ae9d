"""Output targets, checked before the work: every klane command that writes a file or a folder calls one of these
first, so a slow run never ends in a refused or failed write.

- An existing target is refused unless ``overwrite`` (``--overwrite``): ``FileExistsError`` naming it.
- A file target that is a folder, or a target below a file, is refused naming it.
- The folder that will hold the target (or its nearest existing ancestor, when klane creates the folders) must
  take a small probe write: a read-only mount, a full disk or a missing permission fail here, in one line naming
  the folder, instead of after the work (a probe, not ``os.access``: root ignores permission bits, not a read-only
  mount or an immutable folder). The probe file is removed again; nothing else is created.
- A folder's outputs are replaced only once their successor is complete: :class:`StagedSwap` builds it aside
  (locked, marked), swaps it in by renames, and lets the next run finish or undo what a kill left.

No numpy, no torch: commands call this before importing their heavy dependencies.
"""

from __future__ import annotations

import glob
import json
import logging
import os
import shutil
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Self

from klane.errors import InputError

log = logging.getLogger(__name__)

__all__ = [
    "FolderLock",
    "StagedSwap",
    "check_output_file",
    "check_output_folder",
    "foreign_files",
    "probe_writable",
    "staging_beside",
    "staging_inside",
]

PROBE_BYTES = 4096  # one page: a full tmpfs or disk refuses it


def _existing_ancestor(path: Path, option: str, target: Path) -> Path:
    """The nearest existing ancestor of ``path`` (``path`` itself if it exists); it must be a folder."""
    current = path.absolute()
    while not current.exists():
        if current.parent == current:
            break
        current = current.parent
    if not current.is_dir():
        raise InputError(f"{current}: is not a folder, so {option} {target} cannot be written below it")
    return current


def probe_writable(folder: str | os.PathLike, option: str = "output", target: str | os.PathLike | None = None) -> Path:
    """Check that ``folder`` (or its nearest existing ancestor) takes a write: a temp file of one page, written,
    synced and removed.

    Args:
        folder: the folder the output goes into (need not exist yet).
        option: how messages name the option (e.g. "--out").
        target: the output itself, for messages (default ``folder``).

    Returns:
        The folder that was probed.

    Raises:
        InputError (a ValueError): the folder cannot be written (read-only, full, no permission, not a folder).
    """
    folder = Path(folder)
    target = Path(target) if target is not None else folder
    where = _existing_ancestor(folder, option, target)
    try:
        fd, probe = tempfile.mkstemp(prefix=".klane-probe-", suffix=".tmp", dir=where)
    except OSError as exc:
        raise InputError(
            f"{where}: not writable ({exc.strerror or exc}); {option} {target} needs a writable folder"
        ) from None
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(b"\0" * PROBE_BYTES)
            f.flush()
            os.fsync(f.fileno())
    except OSError as exc:
        raise InputError(
            f"{where}: not writable ({exc.strerror or exc}); {option} {target} needs a writable folder with free space"
        ) from None
    finally:
        try:
            os.unlink(probe)
        except OSError:
            pass
    return where


def check_output_file(path: str | os.PathLike, *, overwrite: bool = False, option: str = "--out") -> Path:
    """Check an output file before the work: not a folder, absent unless ``overwrite``, its folder writable.

    Raises:
        FileExistsError: ``path`` exists and ``overwrite`` is False.
        InputError (a ValueError): ``path`` is a folder, lies below a file, or its folder cannot be written.
    """
    from klane.atomic import check_replaceable

    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a folder; {option} expects a file name")
    check_replaceable(path, option)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path}: already exists; pass --overwrite to replace it")
    probe_writable(path.parent, option, path)
    return path


def check_output_folder(
    folder: str | os.PathLike, names: Iterable[str] = (), *, overwrite: bool = False, option: str = "--out"
) -> Path:
    """Check an output folder before the work: a folder (or absent), none of ``names`` in it unless ``overwrite``,
    writable.

    Args:
        folder: the output folder (created later by the writer).
        names: what klane will write in it: file or folder names, or glob patterns (``stats_*.png``).
        overwrite: allow replacing those.
        option: how messages name the option.

    Raises:
        FileExistsError: one of ``names`` exists in ``folder`` and ``overwrite`` is False (the first is named).
        InputError (a ValueError): ``folder`` is a file, or cannot be written.
    """
    from klane.atomic import check_replaceable

    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise InputError(f"{folder}: is a file; {option} expects a folder")
    if folder.is_dir():
        for name in names:
            hits = (
                sorted(glob.glob(os.path.join(glob.escape(str(folder)), name)))
                if glob.has_magic(name)
                else ([str(folder / name)] if os.path.lexists(folder / name) else [])
            )
            for hit in hits[:1] if not overwrite else hits:
                check_replaceable(hit, option)
            if hits and not overwrite:
                raise FileExistsError(f"{hits[0]}: already exists; pass --overwrite to replace it")
    probe_writable(folder, option)
    return folder


def foreign_files(folder: str | os.PathLike, owned: Iterable[str]) -> list[Path]:
    """Entries of ``folder`` klane would not have written there: anything that is not a plain file matching one of
    the ``owned`` glob patterns (e.g. ``*.npz`` in a prediction folder). Empty when ``folder`` does not exist."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    patterns = list(owned)
    return sorted(
        p for p in folder.iterdir() if p.is_symlink() or not p.is_file() or not any(p.match(pat) for pat in patterns)
    )


# ---- staging and swapping: how every writer replaces outputs (synth, eval, export-bag, import-bag) -----------------

MARK_NAME = ".klane-staging.json"  # inside a staging folder: the writer, its phase, the parts, what it created
_BUILDING, _COMPLETE = "building", "complete"


def staging_beside(target: str | os.PathLike, tag: str) -> Path:
    """``.<name>.klane-<tag>-new`` beside ``target`` (same parent, so the same filesystem: a rename moves it)."""
    absolute = Path(os.path.abspath(target))  # "." and "data/" have a name and a parent too
    return absolute.parent / f".{absolute.name}.klane-{tag}-new"


def staging_inside(home: str | os.PathLike, tag: str) -> Path:
    """``<home>/.klane-<tag>-new``: for writers that add to a folder (the index and loaders skip hidden entries)."""
    return Path(os.path.abspath(home)) / f".klane-{tag}-new"


def _relative_names(parts) -> bool:
    """Whether ``parts`` (from a marker) are relative paths inside their folder: no absolute path, no ".."."""
    return isinstance(parts, list) and all(
        isinstance(p, str) and p and not Path(p).is_absolute() and ".." not in Path(p).parts for p in parts
    )


class FolderLock:
    """An exclusive flock on a folder, held while a writer builds there (a second run refuses instead of joining).

    Raises:
        InputError: another process holds it (``who`` names that writer in the message).
    """

    def __init__(self, folder: str | os.PathLike, who: str = "klane"):
        import fcntl

        self.folder = Path(folder)
        self.fd: int | None = os.open(self.folder, os.O_RDONLY)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self.fd)
            self.fd = None
            raise InputError(f"{self.folder}: another {who} is writing there; wait for it or stop it") from None

    def close(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


class StagedSwap:
    """Build the successor of some entries (``parts``) of the folder ``home`` aside, then swap it in by renames.

    1. :meth:`recover` first: what a killed run of the same writer left is finished or undone (below); a staging
       folder that another run holds (flock) or that klane did not make is refused, naming it.
    2. :meth:`start` creates ``staging`` (hidden, same filesystem), locks it and writes a marker: the writer, the
       phase ("building"), the parts and the folders it had to create.
    3. The writer builds the parts in ``staging``; an error there discards it (``with swap:``), and the created
       folders go again when empty, so a failed run leaves ``home`` as it was.
    4. :meth:`finish` marks the successor complete, then: the old parts move into ``<staging>-old`` (in reverse
       order), ``begin(swap)`` runs, the new parts move in (in order; the last one is the commit point: a reader
       never sees it beside the other parts' old versions), ``commit(swap)`` runs, and both folders are removed.

    A kill while building leaves a successor marked "building": the next run removes it (and the created folders
    when empty). A kill during the swap leaves one marked "complete": the next run completes the swap, which is
    idempotent (a part already moved is not moved again), then removes the old parts. Nothing outside ``home``'s
    parts, ``staging`` and the old-parts folder is ever touched.
    """

    def __init__(self, home: str | os.PathLike, staging: str | os.PathLike, writer: str, *, begin=None, commit=None):
        self.home, self.staging, self.writer = Path(home), Path(staging), writer
        self.old = self.staging.with_name(self.staging.name.removesuffix("-new") + "-old")
        self.name = " ".join(writer.split()[:2])  # "klane synth 0.3.0" -> "klane synth", in messages
        self.begin, self.commit = begin, commit
        self.parts: tuple[str, ...] = ()
        self.created: list[str] = []
        self._lock: FolderLock | None = None
        self._phase: str | None = None

    # -- marker ------------------------------------------------------------------------------------------------
    def _save_mark(self, phase: str, present: list[str] | None = None, replace: bool = True) -> None:
        from klane.atomic import atomic_write_text

        mark = {"writer": self.writer, "phase": phase, "parts": list(self.parts), "created": self.created}
        if present is not None:
            mark.update(present=present, replace=replace)
        atomic_write_text(self.staging / MARK_NAME, json.dumps(mark) + "\n", overwrite=True)
        self._phase = phase

    def _read_mark(self) -> dict | None:
        try:
            mark = json.loads((self.staging / MARK_NAME).read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            return None
        ok = isinstance(mark, dict) and str(mark.get("writer", "")).split()[:2] == self.name.split()
        return mark if ok and mark.get("phase") in (_BUILDING, _COMPLETE) else None

    # -- the steps ---------------------------------------------------------------------------------------------
    def recover(self) -> None:
        """Finish or undo what a killed run of this writer left (see the class docstring); nothing when clean.

        Raises:
            InputError: the staging folder is held by a running writer, or is not one klane made (named).
        """
        if os.path.lexists(self.staging):
            self._recover_staging()
        elif os.path.lexists(self.old) and self.old.is_dir() and not self.old.is_symlink():
            log.warning("removing %s, old outputs left by an interrupted %s", self.old, self.name)
            shutil.rmtree(self.old)

    def _recover_staging(self) -> None:
        foreign = InputError(f"{self.staging}: in the way of {self.name} and not its build folder; remove it")
        if self.staging.is_symlink() or not self.staging.is_dir():
            raise foreign
        self._lock = FolderLock(self.staging, self.name)
        try:
            mark = self._read_mark()
            if mark is None:
                entries = list(self.staging.iterdir())
                if not all(self._marker_temp(p) for p in entries):  # a marker klane did not write, other content
                    raise foreign
                # empty (a run killed while removing it) or only the temp of its first marker (killed while
                # writing it, before anything was built)
                log.warning("removing %s, left by an interrupted %s", self.staging, self.name)
                for p in entries:
                    p.unlink()
                self.staging.rmdir()
                return
            parts, created, present = mark.get("parts"), mark.get("created", []), mark.get("present", [])
            if not (_relative_names(parts) and _relative_names(present) and self._ancestors(created)):
                raise foreign  # a marker klane did not write: never move or remove what it names
            self.parts, self.created = tuple(parts), list(created)
            if mark["phase"] == _COMPLETE:
                log.warning("completing the swap of %s into %s, interrupted by a kill", self.staging, self.home)
                self._swap(present, replace=bool(mark.get("replace", True)))
            else:
                log.warning("removing %s, left by an interrupted %s", self.staging, self.name)
                self._discard()
        finally:
            self.release()

    @staticmethod
    def _marker_temp(path: Path) -> bool:
        """Whether ``path`` is the temp file klane.atomic writes the marker through (a plain file, no link)."""
        from klane.atomic import TEMP_NAME

        return (
            TEMP_NAME.match(path.name) is not None
            and path.name.startswith(f".{MARK_NAME}.")
            and path.is_file()
            and not path.is_symlink()
        )

    def _ancestors(self, folders) -> bool:
        return isinstance(folders, list) and all(
            isinstance(f, str) and Path(f) in self.staging.parents for f in folders
        )

    def start(self, parts: tuple[str, ...] | list[str]) -> Path:
        """Create, lock and mark the staging folder (and ``home`` and the folders above it, noted to remove again
        when a failed run leaves them empty). Returns the staging folder."""
        self.parts = tuple(parts)
        missing = [p for p in (self.staging.parent, *self.staging.parent.parents) if not p.exists()]
        self.created = [str(p) for p in missing]
        self.staging.parent.mkdir(parents=True, exist_ok=True)
        try:
            self.staging.mkdir()
        except FileExistsError:
            raise InputError(f"{self.staging}: another {self.name} is writing there; wait for it or stop it") from None
        self._lock = FolderLock(self.staging, self.name)
        self._save_mark(_BUILDING)
        return self.staging

    def finish(self, replace: bool = True) -> None:
        """Swap the complete successor in (``replace=False``: refuse, naming it, a part that exists in ``home``)."""
        present = [p for p in self.parts if os.path.lexists(self.staging / p)]
        appeared = [p for p in present if not replace and os.path.lexists(self.home / p)]
        if appeared:
            raise FileExistsError(f"{self.home / appeared[0]}: appeared while {self.name} ran; nothing was replaced")
        self._save_mark(_COMPLETE, present, replace)
        self._swap(present, replace)
        self.release()

    def release(self) -> None:
        """Let go of the lock (a staging folder left behind is the next run's to recover)."""
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def abort(self) -> None:
        """After a failure: a successor still being built is removed (and the folders ``start`` created, when
        empty), so ``home`` is as it was; one already being swapped in is left for :meth:`recover` to complete."""
        if self._phase == _BUILDING:
            self._discard()
        self.release()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, kind, exc, tb) -> None:
        if kind is not None:
            self.abort()
        self.release()

    # -- internals ---------------------------------------------------------------------------------------------
    def _swap(self, present: list[str], replace: bool) -> None:
        for part in reversed(self.parts):  # the commit part (last) leaves first
            here, gone = self.home / part, self.old / part
            still_old = part not in present or os.path.lexists(self.staging / part)
            if replace and still_old and os.path.lexists(here) and not os.path.lexists(gone):
                gone.parent.mkdir(parents=True, exist_ok=True)
                os.rename(here, gone)
        if self.begin is not None:
            self.begin(self)
        for part in self.parts:
            new = self.staging / part
            if os.path.lexists(new):
                if not replace and os.path.lexists(self.home / part):  # a rename would replace it silently
                    raise FileExistsError(f"{self.home / part}: appeared while {self.name} ran; nothing was replaced")
                (self.home / part).parent.mkdir(parents=True, exist_ok=True)
                os.rename(new, self.home / part)
        if self.commit is not None:
            self.commit(self)
        if os.path.lexists(self.old):
            shutil.rmtree(self.old)
        self._remove_staging()

    def _discard(self) -> None:
        self._remove_staging()
        for folder in sorted(self.created, key=len, reverse=True):  # deepest first
            try:
                os.rmdir(folder)  # only when empty: never delete what the run did not write
            except OSError:
                pass
        self._phase = None

    def _remove_staging(self) -> None:
        """Everything but the marker, then the marker, then the folder: a kill in between leaves a folder the next
        run still recognises (marked, or empty)."""
        for p in self.staging.iterdir():
            if p.name == MARK_NAME:
                continue
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
        (self.staging / MARK_NAME).unlink(missing_ok=True)
        self.staging.rmdir()
        self._phase = None
