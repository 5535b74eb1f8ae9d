"""Where a frame's files live (``frame_paths``) and an index over a K-Lane tree (``DatasetIndex``).

Layout (docs/format.md): ``train/seq_N/{pc,bev_tensor,bev_tensor_label,bev_image,bev_image_label,frontal_img}/``,
``test/bev_tensor_label_<ts>.pickle`` and ``description_frames_test.txt``. The index only lists folders and
parses the small text files; it never opens point clouds or pickles.
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

from klane.constants import FILE_KINDS, SPLITS
from klane.errors import UnknownNameError
from klane.io.sensor import SENSOR_FILE
from klane.io.text import (
    MAX_TEST_DESCRIPTIONS_BYTES,
    Calibration,
    TestDescription,
    parse_test_descriptions,
    read_calib,
    read_description,
    read_text_bytes,
)

log = logging.getLogger(__name__)

RAW_KINDS = ("pc", "bev_tensor", "bev_image", "bev_image_label", "frontal_img")
# kind -> (folder inside train/seq_N, file prefix, extension)
_SEQ_FOLDERS = {
    "pc": ("pc", "pc_", ".pcd"),
    "bev_tensor": ("bev_tensor", "bev_tensor_", ".pickle"),
    "label": ("bev_tensor_label", "bev_tensor_label_", ".pickle"),
    "bev_image": ("bev_image", "bev_image_", ".pickle"),
    "bev_image_label": ("bev_image_label", "bev_image_label_", ".pickle"),
    "frontal_img": ("frontal_img", "frontal_img_", ".jpg"),
}
_FOLDER_KIND = {folder: kind for kind, (folder, _, _) in _SEQ_FOLDERS.items()}
SEQ_DATA_FOLDERS = tuple(folder for folder, _, _ in _SEQ_FOLDERS.values())
SEQ_PATTERN = re.compile(r"^seq_([0-9]+)$")  # ASCII digits only
DESCRIPTION_FILE = "description.txt"
CALIB_FILE = "calib_seq.txt"
SEQ_FILES = (DESCRIPTION_FILE, CALIB_FILE, SENSOR_FILE)
TEST_DESCRIPTIONS = "description_frames_test.txt"


@dataclass(frozen=True)
class SequencePaths:
    """The paths of a sequence's folder and files (``sequence_paths``), whether or not they exist."""

    dir: Path  # train/seq_N
    description: Path  # train/seq_N/description.txt
    calib: Path  # train/seq_N/calib_seq.txt
    sensor: Path  # train/seq_N/sensor.json (K-Lane-Sim and imported sequences)
    folders: dict[str, Path]  # kind -> data folder (klane.constants.FILE_KINDS: pc, bev_tensor, label, ...)


def sequence_paths(root: str | os.PathLike, seq: str) -> SequencePaths:
    """The paths of sequence ``seq`` ("seq_N") of the tree at ``root``: with ``frame_paths`` the one owner of the
    tree's names (docs/format.md)."""
    seq_dir = Path(root) / "train" / seq
    folders = {kind: seq_dir / folder for kind, (folder, _, _) in _SEQ_FOLDERS.items()}
    return SequencePaths(seq_dir, seq_dir / DESCRIPTION_FILE, seq_dir / CALIB_FILE, seq_dir / SENSOR_FILE, folders)


def frame_paths(root: str | os.PathLike, seq: str, ts: str, split: str) -> dict[str, Path]:
    """Every file path of frame (seq, ts), whether or not it exists.

    Args:
        root: the dataset root (holds train/, test/).
        seq: "seq_N".
        ts: the 15-digit time string.
        split: "test" puts the label in test/; "train" or "unlabelled" in train/seq_N/bev_tensor_label/.
    """
    if split not in SPLITS:
        raise ValueError(f"split {split!r}; choose from train, test, unlabelled")
    folders = sequence_paths(root, seq).folders
    paths = {kind: folders[kind] / f"{prefix}{ts}{ext}" for kind, (_, prefix, ext) in _SEQ_FOLDERS.items()}
    if split == "test":
        _, prefix, ext = _SEQ_FOLDERS["label"]
        paths["label"] = Path(root) / "test" / f"{prefix}{ts}{ext}"
    return {kind: paths[kind] for kind in FILE_KINDS}


def make_sequence_dirs(root: str | os.PathLike, seq: str) -> Path:
    """Create ``train/<seq>/`` with all six data folders (the published loader fails on a missing one).

    Returns:
        The sequence folder.
    """
    if not SEQ_PATTERN.match(seq):
        raise ValueError(f"sequence name {seq!r}; expected seq_<number>")
    paths = sequence_paths(root, seq)
    for folder in paths.folders.values():
        folder.mkdir(parents=True, exist_ok=True)
    return paths.dir


@dataclass(frozen=True)
class FrameRecord:
    """One frame of the index.

    Attributes:
        seq: "seq_N" where the frame's raw files live ("" for a test label without any raw file).
        ts: the 15-digit time string (unique in the dataset).
        split: "test" (label in test/), "train" (label in train/seq_N/bev_tensor_label/) or "unlabelled".
        conditions: test frames' words from description_frames_test.txt, else ().
        num_lanes: number of lanes from description_frames_test.txt (test frames), else None.
        paths: the files PRESENT, keyed by "pc", "bev_tensor", "label", "bev_image", "bev_image_label", "frontal_img".
    """

    seq: str
    ts: str
    split: str
    conditions: tuple[str, ...] = ()
    num_lanes: int | None = None
    paths: dict[str, Path] = field(default_factory=dict, compare=False, hash=False)

    def has(self, kind: str) -> bool:
        """Whether the frame's file of ``kind`` (one of FILE_KINDS) is present."""
        if kind not in FILE_KINDS:
            raise UnknownNameError(f"unknown file kind {kind!r}; choose from {', '.join(FILE_KINDS)}")
        return kind in self.paths


@dataclass(frozen=True)
class IndexProblem:
    """Something the scan found wrong with the tree's layout (reported by ``klane check``)."""

    seq: str
    ts: str
    message: str


def _seq_number(seq: str) -> int:
    m = SEQ_PATTERN.match(seq)
    return int(m.group(1)) if m else 1 << 30


def _scan_kind_folder(folder: Path, kind: str, problems: list[IndexProblem], seq: str) -> dict[str, Path]:
    _, prefix, ext = _SEQ_FOLDERS[kind]
    start, end = len(prefix), -len(ext)
    found: dict[str, Path] = {}
    # Path.iterdir builds child paths without re-parsing them (much faster than Path(entry.path) for 90k files).
    for child in folder.iterdir():
        name = child.name
        ts = name[start:end]
        if len(ts) == 15 and ts.isdigit() and name.startswith(prefix) and name.endswith(ext) and ts.isascii():
            found[ts] = child
        elif not name.startswith("."):
            problems.append(IndexProblem(seq, "", f"{child}: unexpected name, expected {prefix}<15-digit ts>{ext}"))
        elif kind == "label":
            problems.append(IndexProblem(seq, "", _hidden_entry_problem(child)))
    return found


def _hidden_entry_problem(path: Path) -> str:
    """Hidden entries of train/, test/ and bev_tensor_label/: the published loaders take every entry there."""
    what = "a temporary file left by an interrupted write" if path.name.endswith(".tmp") else "a hidden entry"
    return f"{path}: {what}; the published loader reads every entry of {path.parent.name}/ and fails on it"


class DatasetIndex:
    """Index of the frames of a K-Lane tree.

    Args:
        root: dataset root holding train/ (and test/, description_frames_test.txt).
        strict: raise on a malformed description_frames_test.txt (False: record it in ``problems``).

    Attributes:
        root: the root Path.
        frames: every frame, sorted by sequence number then ts.
        sequences: ["seq_1", ...] sorted by number.
        problems: layout problems found by the scan (bad names, ts in two sequences, ...).
        test_descriptions: {ts: TestDescription} from description_frames_test.txt.
    """

    def __init__(self, root: str | os.PathLike, strict: bool = True):
        self.root = Path(root)
        self.strict = strict
        if not self.root.is_dir():
            raise FileNotFoundError(f"{self.root}: dataset root not found (expected a folder with train/, test/)")
        self.reload()

    def reload(self) -> None:
        """Scan the tree again."""
        self.problems: list[IndexProblem] = []
        self.test_descriptions = self._read_test_descriptions()
        raw: dict[str, dict[str, Path]] = {}  # ts -> kind -> path
        seq_of: dict[str, str] = {}
        train_labels: dict[str, Path] = {}
        self.sequences = self._scan_train(raw, seq_of, train_labels)
        test_labels = self._scan_test()
        self.frames = self._build(raw, seq_of, train_labels, test_labels)
        self._by_ts = {f.ts: f for f in self.frames}
        self._calib_cache: dict[str, Calibration | None] = {}

    def _read_test_descriptions(self) -> dict[str, TestDescription]:
        path = self.root / TEST_DESCRIPTIONS
        if not path.is_file():
            return {}
        try:
            text = read_text_bytes(path, MAX_TEST_DESCRIPTIONS_BYTES).decode("utf-8", errors="replace")
        except (ValueError, OSError) as exc:
            if self.strict:
                raise
            self.problems.append(IndexProblem("", "", str(exc)))
            return {}
        descs, problems = parse_test_descriptions(text, path)
        if problems and self.strict:
            raise ValueError(problems[0] + (f" (and {len(problems) - 1} more bad lines)" if len(problems) > 1 else ""))
        self.problems.extend(IndexProblem("", "", p) for p in problems)
        return descs

    def _scan_train(self, raw, seq_of, train_labels) -> list[str]:
        train = self.root / "train"
        if not train.is_dir():
            self.problems.append(IndexProblem("", "", f"{train}: missing train/ folder"))
            return []
        sequences = []
        with os.scandir(train) as entries:
            for entry in entries:
                if entry.is_dir() and SEQ_PATTERN.match(entry.name):
                    sequences.append(entry.name)
                elif entry.name.startswith("."):
                    self.problems.append(IndexProblem("", "", _hidden_entry_problem(Path(entry.path))))
                else:
                    self.problems.append(
                        IndexProblem("", "", f"{entry.path}: unexpected entry, expected seq_<N> folders")
                    )
        sequences.sort(key=_seq_number)
        for seq in sequences:
            try:
                self._scan_sequence(train / seq, seq, raw, seq_of, train_labels)
            except OSError as exc:  # unreadable folder: report it, index the rest
                self.problems.append(IndexProblem(seq, "", f"{train / seq}: cannot list ({exc.strerror or exc})"))
        return sequences

    def _scan_sequence(self, seq_dir: Path, seq: str, raw, seq_of, train_labels) -> None:
        with os.scandir(seq_dir) as entries:
            for entry in entries:
                if entry.is_dir() and entry.name in _FOLDER_KIND:
                    kind = _FOLDER_KIND[entry.name]
                    found = _scan_kind_folder(seq_dir / entry.name, kind, self.problems, seq)
                    self._add_seq_files(seq, kind, found, raw, seq_of, train_labels)
                elif entry.name not in SEQ_FILES and not entry.name.startswith(".") and not entry.name.endswith(".bak"):
                    self.problems.append(IndexProblem(seq, "", f"{entry.path}: unexpected entry in a sequence folder"))

    def _add_seq_files(self, seq, kind, found, raw, seq_of, train_labels) -> None:
        for ts, path in found.items():
            other = seq_of.get(ts)
            if other is not None and other != seq:
                self.problems.append(IndexProblem(seq, ts, f"{path}: frame {ts} also has files in {other}"))
                continue
            seq_of[ts] = seq
            if kind == "label":
                train_labels[ts] = path
            else:
                raw.setdefault(ts, {})[kind] = path

    def _scan_test(self) -> dict[str, Path]:
        test = self.root / "test"
        if not test.is_dir():
            return {}
        found = _scan_kind_folder(test, "label", self.problems, "")
        return found

    def _build(self, raw, seq_of, train_labels, test_labels) -> list[FrameRecord]:
        frames = []
        for ts in set(seq_of) | set(test_labels):
            paths = dict(raw.get(ts, {}))
            if ts in test_labels:
                split, paths["label"] = "test", test_labels[ts]
                if ts in train_labels:
                    self.problems.append(
                        IndexProblem(seq_of.get(ts, ""), ts, f"label in both test/ and {train_labels[ts].parent}")
                    )
            elif ts in train_labels:
                split, paths["label"] = "train", train_labels[ts]
            else:
                split = "unlabelled"
            desc = self.test_descriptions.get(ts) if split == "test" else None
            frames.append(
                FrameRecord(
                    seq=seq_of.get(ts, ""),
                    ts=ts,
                    split=split,
                    conditions=desc.conditions if desc else (),
                    num_lanes=desc.num_lanes if desc else None,
                    paths={k: paths[k] for k in FILE_KINDS if k in paths},
                )
            )
        frames.sort(key=lambda f: (_seq_number(f.seq) if f.seq else 1 << 31, f.ts))
        return frames

    # ---------------------------------------------------------------------------------------------- queries

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self):
        return iter(self.frames)

    def frame(self, ts: str) -> FrameRecord:
        """The frame with time string ``ts`` (KeyError naming it when absent)."""
        try:
            return self._by_ts[ts]
        except KeyError:
            raise UnknownNameError(f"no frame with time string {ts!r} under {self.root}") from None

    def split(self, name: str) -> list[FrameRecord]:
        """Frames of split "train", "test" or "unlabelled", in index order."""
        if name not in SPLITS:
            raise ValueError(f"split {name!r}; choose from train, test, unlabelled")
        return [f for f in self.frames if f.split == name]

    def sequence_dir(self, seq: str) -> Path:
        return sequence_paths(self.root, seq).dir

    def calibration(self, seq: str) -> Calibration | None:
        """The sequence's calibration (None if calib_seq.txt is missing; ValueError if malformed)."""
        if seq not in self._calib_cache:
            path = sequence_paths(self.root, seq).calib
            self._calib_cache[seq] = read_calib(path) if path.is_file() else None
        return self._calib_cache[seq]

    def description(self, seq: str) -> list[str]:
        """The sequence's description.txt words ([] if missing; words outside the vocabulary are kept)."""
        path = sequence_paths(self.root, seq).description
        return read_description(path, strict=False) if path.is_file() else []

    def __repr__(self) -> str:
        counts = {s: sum(f.split == s for f in self.frames) for s in SPLITS}
        return f"DatasetIndex({str(self.root)!r}, frames={len(self.frames)}, sequences={len(self.sequences)}, {counts})"
