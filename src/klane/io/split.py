"""Moving labelled frames between the train and test splits of a tree (``klane split``), all or nothing.

A frame is a test frame exactly when its label lives in ``test/`` and description_frames_test.txt has its line
(docs/format.md). :func:`split_frames` moves the labels of the frames asked for (single frames or whole sequences)
from ``train/seq_N/bev_tensor_label/`` to ``test/`` and appends their lines, or back (``to="train"``: the labels
return and their lines go; every other line stays byte for byte). A test frame's conditions are its sequence's
time and road words (description.txt) followed by the words given (e.g. ``occ0`` or ``curve,occ1``); the lane
count is the label's.

All or nothing: before the first move a journal (``.klane-split.json`` in the root) records every move and the
old description file; a failure puts everything back, and a run killed mid-way is undone by the next
``klane split`` of the tree (or by :func:`recover_split`). The tree is locked while it changes.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from klane.atomic import atomic_write_bytes, atomic_write_text
from klane.constants import BACKGROUND, GRID_COLS, HELDOUT_FRACTION, ROAD_CONDITIONS, TIME_CONDITIONS
from klane.errors import InputError
from klane.io.index import SEQ_PATTERN, TEST_DESCRIPTIONS, DatasetIndex, FrameRecord, frame_paths
from klane.io.pickles import read_label
from klane.io.text import MAX_TEST_DESCRIPTIONS_BYTES, TestDescription, read_text_bytes
from klane.outputs import FolderLock

JOURNAL = ".klane-split.json"
WRITERS = "klane writer (klane split, a klane app save, klane upgrade)"  # who else flocks the tree
SPLIT_TARGETS = ("test", "train")


@dataclass(frozen=True)
class SplitResult:
    """What :func:`split_frames` did: the frames moved (seq, ts) into ``to``, and frames already there."""

    to: str
    moved: tuple[tuple[str, str], ...]
    already: tuple[tuple[str, str], ...] = ()

    def render(self) -> str:
        seqs = sorted({seq for seq, _ in self.moved})
        line = f"moved {len(self.moved)} frames into {self.to}" + (f" ({', '.join(seqs)})" if seqs else "")
        if self.already:
            line += f"; {len(self.already)} already in {self.to}"
        return line


def heldout_frames(records: Iterable[FrameRecord], fraction: float = HELDOUT_FRACTION) -> set[str]:
    """Time strings of the train frames held out of training for validation (``data.val_split="heldout"``).

    Whole sequences: of two or more sequences, the last ``fraction * n`` (rounded half up) by number (at least
    one, never all). A tree of one train sequence holds out its last ``ceil(fraction * frames)`` frames by time (one stretch of
    the drive, at least one, never all). A single frame holds out nothing.
    """
    records = list(records)
    seqs = sorted({r.seq for r in records}, key=lambda s: int(s[4:]) if SEQ_PATTERN.match(s) else 1 << 30)
    if len(seqs) >= 2:
        held_seqs = set(seqs[len(seqs) - min(len(seqs) - 1, max(1, int(fraction * len(seqs) + 0.5))) :])
        return {r.ts for r in records if r.seq in held_seqs}
    if len(records) < 2:
        return set()
    k = min(len(records) - 1, max(1, math.ceil(fraction * len(records))))
    return {r.ts for r in sorted(records, key=lambda r: r.ts)[-k:]}


def lane_count(label) -> int:
    """The number of lanes a label draws (distinct lane ids in its grid)."""
    import numpy as np

    grid = np.asarray(label)[:, :GRID_COLS]
    return len({int(v) for v in np.unique(grid) if v != BACKGROUND})


def _seq_name(value: str) -> str:
    name = value if value.startswith("seq_") else f"seq_{value}"
    if not SEQ_PATTERN.match(name):
        raise InputError(f"--seq {value!r}: expected a sequence number or seq_N")
    return name


def _select(index: DatasetIndex, seqs: Iterable[str], frames: Iterable[str]) -> list[FrameRecord]:
    chosen: dict[str, FrameRecord] = {}
    for value in seqs:
        name = _seq_name(str(value))
        records = [r for r in index if r.seq == name]
        if not records:
            raise InputError(f"--seq {value}: no sequence {name} under {index.root / 'train'}")
        chosen.update((r.ts, r) for r in records if r.split != "unlabelled")  # a whole drive: its labelled frames
    for ts in frames:
        try:
            record = index.frame(str(ts))
        except KeyError:
            raise InputError(f"--frame {ts}: no frame with that time string under {index.root}") from None
        if record.split == "unlabelled":
            raise InputError(f"--frame {ts}: the frame has no label yet; label it first (klane app)")
        chosen[record.ts] = record
    if not chosen:
        raise InputError("nothing to move: name labelled frames (--frame TS) or sequences (--seq N)")
    return list(chosen.values())


def _description_lines(raw: bytes) -> list[bytes]:
    return raw.splitlines(keepends=True)


def _line_ts(line: bytes) -> str:
    return line.split(b",", 1)[0].strip().decode("ascii", "replace")


def _new_descriptions(raw: bytes, add: list[TestDescription], drop: set[str]) -> bytes:
    """The description file with the lines of ``drop`` removed and ``add`` appended (no newline after the last
    line, as the published tool writes it); other lines byte for byte."""
    lines = [line for line in _description_lines(raw) if _line_ts(line) not in drop]
    for desc in add:
        if lines and not lines[-1].endswith((b"\n", b"\r")):
            lines[-1] += b"\n"
        lines.append(desc.to_line().encode("ascii"))
    if lines and not add:
        lines[-1] = lines[-1].rstrip(b"\r\n")
    return b"".join(lines)


def _sequence_words(index: DatasetIndex, seq: str) -> tuple[str, ...]:
    return tuple(w for w in index.description(seq) if w in TIME_CONDITIONS + ROAD_CONDITIONS)


def recover_split(root: str | os.PathLike) -> bool:
    """Undo a split that stopped mid-way (its journal is still there); True when there was one."""
    root = Path(root)
    journal = root / JOURNAL
    if not journal.exists():
        return False
    plan = json.loads(journal.read_text(encoding="utf-8"))
    _roll_back(root, [(root / a, root / b) for a, b in plan["moves"]], plan["descriptions"])
    return True


def undo_unfinished(root: str | os.PathLike) -> bool:
    """:func:`recover_split` under the tree's lock (``klane split ROOT`` with nothing named)."""
    root = Path(root)
    if not (root / "train").is_dir():
        raise InputError(f"{root}: not a K-Lane tree (no train/ folder)")
    lock = FolderLock(root, WRITERS)
    try:
        return recover_split(root)
    finally:
        lock.close()


def _roll_back(root: Path, moves: list[tuple[Path, Path]], old_descriptions: str | None) -> None:
    for src, dst in reversed(moves):
        if dst.exists() and not src.exists():
            os.replace(dst, src)
    path = root / TEST_DESCRIPTIONS
    if old_descriptions is None:
        path.unlink(missing_ok=True)
    else:
        atomic_write_bytes(path, old_descriptions.encode("latin-1"))
    (root / JOURNAL).unlink(missing_ok=True)  # last: a kill before this line is undone again next time


def split_frames(
    root: str | os.PathLike,
    *,
    seqs: Iterable[str] = (),
    frames: Iterable[str] = (),
    to: str = "test",
    conditions: Iterable[str] = (),
) -> SplitResult:
    """Move labelled frames (``frames``: time strings; ``seqs``: every labelled frame of each sequence) into split
    ``to`` ("test" or "train"), with their test conditions (``conditions``: e.g. ("occ0",); "test" only).

    Raises:
        InputError: an unknown frame or sequence, an unlabelled frame, conditions a test frame cannot have
            (exactly one occ0..occ6), conditions given for ``to="train"``. Nothing is changed then.
    """
    if to not in SPLIT_TARGETS:
        raise InputError(f"--to {to!r}: expected test or train")
    root = Path(root)
    if not (root / "train").is_dir():
        raise InputError(f"{root}: not a K-Lane tree (no train/ folder)")
    conditions = tuple(c.strip() for c in conditions if c.strip())
    if to == "train" and conditions:
        raise InputError("--conditions: only for frames moved into test")
    lock = FolderLock(root, WRITERS)
    try:
        return split_locked(root, seqs=seqs, frames=frames, to=to, conditions=conditions)
    finally:
        lock.close()


def split_locked(
    root: Path, *, seqs: Iterable[str] = (), frames: Iterable[str] = (), to: str = "test", conditions: tuple = ()
) -> SplitResult:
    """:func:`split_frames` for a caller that already holds the tree's lock (``klane app`` holds its save lock, the
    same flock on the root folder, around it): the same checks, journal and roll-back. ``root`` must be a tree,
    ``conditions`` stripped and empty for ``to="train"``."""
    recover_split(root)
    index = DatasetIndex(root)
    records = _select(index, seqs, frames)
    moving = [r for r in records if r.split != to]
    already = tuple((r.seq, r.ts) for r in records if r.split == to)
    add: list[TestDescription] = []
    moves: list[tuple[Path, Path]] = []
    for r in moving:
        if not r.seq:
            raise InputError(f"{r.paths['label']}: a test label without raw data in train/; it cannot move")
        src, dst = r.paths["label"], frame_paths(root, r.seq, r.ts, to)["label"]
        if dst.exists():
            raise InputError(f"{dst}: already exists; frame {r.ts} has labels in both splits (klane check)")
        moves.append((src, dst))
        if to == "test":
            words = (*_sequence_words(index, r.seq), *conditions)
            try:
                add.append(TestDescription(r.ts, lane_count(read_label(src)), words))
            except ValueError as exc:
                raise InputError(f"--conditions {','.join(conditions) or '(none)'}: {exc}") from None
    if moves:
        _apply(root, moves, add, {r.ts for r in moving} if to == "train" else set())
    return SplitResult(to, tuple((r.seq, r.ts) for r in moving), already)


def _apply(root: Path, moves: list[tuple[Path, Path]], add: list[TestDescription], drop: set[str]) -> None:
    path = root / TEST_DESCRIPTIONS
    old = read_text_bytes(path, MAX_TEST_DESCRIPTIONS_BYTES) if path.exists() else None
    new = _new_descriptions(old or b"", add, drop)
    plan = {
        "moves": [[str(a.relative_to(root)), str(b.relative_to(root))] for a, b in moves],
        "descriptions": None if old is None else old.decode("latin-1"),
    }
    atomic_write_text(root / JOURNAL, json.dumps(plan), overwrite=False)
    try:
        (root / "test").mkdir(exist_ok=True)
        for src, dst in moves:
            os.rename(src, dst)
        atomic_write_bytes(path, new)
    except BaseException:
        _roll_back(root, moves, plan["descriptions"])
        raise
    (root / JOURNAL).unlink()
