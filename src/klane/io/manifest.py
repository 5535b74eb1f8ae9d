"""A tree's manifest: which files a klane writer wrote there, and whether it finished.

``ROOT/klane-manifest.json`` (format "klane-manifest-1") is written atomically, once with ``"complete": false``
when a writer (``klane synth``, ``klane import-bag``, ...) starts on a tree and again with ``"complete": true``
after its last file. So a tree cut short by a kill or a full disk says so (``klane check`` reports it), and a
later ``--overwrite`` can tell the files klane wrote (listed, same size and mtime) from files it must not delete
(hand labels saved since, files put there by someone else). The published loaders ignore the file.

    manifest = start_manifest(root, "klane synth 0.2.0")
    ... write files ...; manifest.record(root / name) for each
    manifest.finish()
"""

from __future__ import annotations

import datetime as _dt
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from klane.atomic import atomic_write_text
from klane.io.files import read_regular

MANIFEST_NAME = "klane-manifest.json"
FORMAT = "klane-manifest-1"


@dataclass(frozen=True)
class FileEntry:
    """What a writer left: the size in bytes and the modification time (ns) right after writing."""

    size: int
    mtime_ns: int


@dataclass
class Manifest:
    """The manifest of the tree at ``root``; ``files`` maps POSIX paths relative to ``root`` to their entries."""

    root: Path
    writer: str
    complete: bool = False
    started: str = ""
    finished: str | None = None
    files: dict[str, FileEntry] = field(default_factory=dict)

    @property
    def path(self) -> Path:
        return self.root / MANIFEST_NAME

    def record(self, *paths: str | os.PathLike) -> None:
        """Add files this writer just wrote; they must exist and lie in the tree.

        A path is a filesystem path as ``open`` takes it (absolute, or relative to the current folder, as
        ``root / name`` is when ``root`` itself is relative), never relative to ``root``: with a relative root
        the two readings differ, and joining ``root`` twice made every relative OUT fail after the work.
        """
        for p in paths:
            full = Path(p)
            st = full.stat()
            self.files[self._rel(full)] = FileEntry(st.st_size, st.st_mtime_ns)

    def save(self) -> None:
        data = {
            "format": FORMAT,
            "writer": self.writer,
            "complete": self.complete,
            "started": self.started,
            "finished": self.finished,
            "files": {rel: [e.size, e.mtime_ns] for rel, e in sorted(self.files.items())},
        }
        atomic_write_text(self.path, json.dumps(data, indent=1) + "\n", overwrite=True)

    def finish(self) -> None:
        """Mark the tree complete (call after the last file is written and recorded)."""
        self.complete = True
        self.finished = _now()
        self.save()

    def missing(self) -> list[str]:
        """Listed files that are gone."""
        return [rel for rel in sorted(self.files) if not (self.root / rel).exists()]

    def unchanged(self, path: str | os.PathLike) -> bool:
        """Whether ``path`` (a filesystem path, as for :meth:`record`) is listed, with the size and mtime it had."""
        full = Path(path)
        entry = self.files.get(self._rel(full))
        if entry is None:
            return False
        try:
            st = full.stat()
        except FileNotFoundError:
            return False
        return (st.st_size, st.st_mtime_ns) == (entry.size, entry.mtime_ns)

    def not_written_by_klane(self, under: str | os.PathLike = ".") -> list[Path]:
        """Files below ``root/under`` that are not listed, or changed since written (the manifest itself aside)."""
        base = self.root / under
        found = []
        for dirpath, _, names in os.walk(base):
            for name in names:
                full = Path(dirpath) / name
                if full != self.path and not self.unchanged(full):
                    found.append(full)
        return sorted(found)

    def _rel(self, full: Path) -> str:
        try:
            return full.resolve().relative_to(self.root.resolve()).as_posix()
        except ValueError:
            raise ValueError(f"{full}: outside the tree {self.root}") from None


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def read_manifest(root: str | os.PathLike) -> Manifest | None:
    """The manifest of the tree at ``root``, or None when it has none (a real K-Lane tree, a klane 0.1 tree).

    Raises:
        ValueError: the file is not a klane manifest (names the file and what was expected).
    """
    root = Path(root)
    path = root / MANIFEST_NAME
    if not path.exists():
        return None
    try:
        data = json.loads(read_regular(path).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not a klane manifest ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError(f"{path}: not a klane manifest (expected format {FORMAT!r})")
    try:
        files = {str(rel): FileEntry(int(size), int(mtime)) for rel, (size, mtime) in dict(data["files"]).items()}
        return Manifest(
            root=root,
            writer=str(data["writer"]),
            complete=bool(data["complete"]),
            started=str(data.get("started") or ""),
            finished=data.get("finished"),
            files=files,
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: malformed klane manifest ({exc!r})") from None


def start_manifest(root: str | os.PathLike, writer: str) -> Manifest:
    """Begin writing into the tree at ``root``: saves the manifest as incomplete before any file is written.

    An existing manifest's entries are kept (appending to a tree, e.g. ``import-bag --append``).
    """
    root = Path(root)
    manifest = read_manifest(root) or Manifest(root=root, writer=writer)
    manifest.writer = writer
    manifest.complete = False
    manifest.started = _now()
    manifest.finished = None
    manifest.save()
    return manifest


def manifest_problems(root: str | os.PathLike) -> list[str]:
    """What ``klane check`` reports about the manifest: an unfinished writer, listed files that are missing."""
    manifest = read_manifest(root)
    if manifest is None:
        return []
    problems = []
    if not manifest.complete:
        problems.append(
            f"{manifest.path}: incomplete tree: {manifest.writer} started {manifest.started} and did not finish"
        )
    problems += [f"{manifest.root / rel}: listed in {MANIFEST_NAME} but missing" for rel in manifest.missing()]
    return problems
