"""Validate a whole K-Lane tree (``klane check``): layout, names, every file of every frame, text files.

Three depths for the point clouds, which dominate the cost (6 MB of ASCII per frame):
- quick: header, point count in the header, and the last line only; pickles larger than the label
  (pillar tensor, BEV images) are only checked to be whole pickles of the right size class, not loaded;
  camera images by their header and end marker.
- default: also counts the lines of every ASCII point cloud and loads every pickle (pillar values included).
- deep: parses every point cloud in full (every value, NaN and inf reported) and decodes every image.
At every depth: the manifest of a klane writer (an unfinished writer, listed files missing), the six data
folders of every sequence, and entries the published loaders would fail on. Where the published loaders would
read a text file differently from klane (an older layout klane still reads), the report carries a note, and so
for bev_image / bev_image_label files in the forms older klane wrote (RGB pictures; not problems: ``klane
upgrade ROOT`` rewrites them in the released form; quick mode tells the bev_image forms apart by file size only).
A label save cut short by a kill (its journal, klane.journal) is finished or rolled back first, holding the tree
lock, as any writer of the tree would: the one write check makes (when the lock is held by another writer for 2 s,
or the tree is read-only, check only reports it). At the default and deep depths each label is compared with the
labelling tool's count of its label image. Bad data never raises: each file's problem is recorded and the scan
goes on. Memory stays bounded whatever a
header claims (``max_points``; see klane.io.pcd_header).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from klane.constants import (
    BEV_IMAGE_LEGACY_RGB,
    CAMERA_SIZE,
    LABEL_IMAGE_COLS,
    LABEL_IMAGE_LEGACY_RGB,
    LABEL_IMAGE_ROWS,
    LABELLED_SPLITS,
    NUM_PILLARS,
    PCD_FIELDS,
    PILLAR_FEATURES,
    POINTS_PER_FRAME,
    POINTS_PER_PILLAR,
    SPLITS,
)
from klane.geometry.labels import count_label_image
from klane.io import devkit_text
from klane.io.files import open_regular
from klane.io.index import (
    CALIB_FILE,
    FILE_KINDS,
    SEQ_DATA_FOLDERS,
    TEST_DESCRIPTIONS,
    DatasetIndex,
    FrameRecord,
    sequence_paths,
)
from klane.io.labels_check import validate_label_array
from klane.io.manifest import manifest_problems
from klane.io.pcd import DEFAULT_MAX_POINTS, check_pcd_quick, read_pcd
from klane.io.pickles import (
    label_image_form,
    pillar_problems,
    read_bev_image,
    read_bev_image_label,
    read_label,
    read_pillars,
    upgrade_label_image,
)
from klane.io.sensor import KLANE_SENSOR, SensorSpec, sequence_sensors
from klane.io.text import (
    MAX_TEST_DESCRIPTIONS_BYTES,
    SEQUENCE_WORDS,
    parse_calib,
    parse_description,
    read_text_bytes,
    text_lines,
)
from klane.journal import TreeBusyError, TreeLock
from klane.journal import journals as journal_files
from klane.journal import plan as journal_plan

log = logging.getLogger(__name__)

FRONTAL_SIZE = CAMERA_SIZE
_OPTIONAL_KINDS = ("bev_tensor", "bev_image", "bev_image_label", "frontal_img")
# Smallest whole pickle of each large kind: its array data alone (quick mode checks sizes, not contents).
_MIN_PICKLE_BYTES = {
    "bev_tensor": NUM_PILLARS * POINTS_PER_PILLAR * PILLAR_FEATURES * 4,
    "bev_image": LABEL_IMAGE_ROWS * LABEL_IMAGE_COLS * 3,
    "bev_image_label": LABEL_IMAGE_ROWS * LABEL_IMAGE_COLS * 3,
}
# A released bev_image (float32) takes 4 bytes a pixel, the older RGB picture 3: quick mode tells them by size.
_RELEASED_BEV_IMAGE_BYTES = LABEL_IMAGE_ROWS * LABEL_IMAGE_COLS * 4
UPGRADE_COMMAND = "klane upgrade"
CHECK_LOCK_WAIT_S = 2.0  # the longest check waits for another writer's save before it only reports a torn save
_LEGACY_WHAT = {
    "bev_image": "bev_image file(s) in the RGB picture form older klane wrote (the released form is the "
    "(1152, 576) float32 intensity raster)",
    "bev_image_label": "bev_image_label file(s) in older klane's RGB lane colours (the released form is the "
    "labelling tool's BGR colours)",
}
_PICKLE_STOP = 0x2E  # every pickle ends with the STOP opcode "."
_JPEG_END = b"\xff\xd9"  # the EOI marker: a cut JPEG lacks it
_COORDINATES = ("x", "y", "z")


@dataclass
class CheckReport:
    """Result of :func:`check_tree`.

    Attributes:
        root: the dataset root.
        frames, sequences: counts; splits: frames per split.
        broken: {(seq, ts): [reasons]} for every broken frame.
        tree_problems: problems not tied to one frame (layout, sequence files, description lines, manifest).
        missing: {kind: number of frames without that file} (informational, not a problem by itself).
        notes: findings that are not problems for klane, e.g. a text file the published loaders would read
            differently (not counted: ``ok`` ignores them).
    """

    root: Path
    frames: int = 0
    sequences: int = 0
    splits: dict[str, int] = field(default_factory=dict)
    broken: dict[tuple[str, str], list[str]] = field(default_factory=dict)
    tree_problems: list[str] = field(default_factory=list)
    missing: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    invalid_description_ts: set[str] = field(default_factory=set, repr=False)
    legacy: dict[str, list[Path]] = field(default_factory=dict, repr=False)  # kind -> files in an older form

    @property
    def ok(self) -> bool:
        return not self.broken and not self.tree_problems

    def add(self, frame: FrameRecord, reason: str) -> None:
        self.broken.setdefault((frame.seq, frame.ts), []).append(self._short(reason))

    def add_tree(self, reason: str) -> None:
        self.tree_problems.append(self._short(reason))

    def add_legacy(self, kind: str, path: Path) -> None:
        self.legacy.setdefault(kind, []).append(path)

    def add_note(self, note: str) -> None:
        self.notes.append(self._short(note))

    def _short(self, reason: str) -> str:
        prefix = str(self.root) + os.sep
        return reason.replace(prefix, "")

    def to_json(self) -> dict:
        return {
            "root": str(self.root),
            "ok": self.ok,
            "frames": self.frames,
            "sequences": self.sequences,
            "splits": self.splits,
            "broken_frames": [
                {"seq": seq, "ts": ts, "problems": reasons} for (seq, ts), reasons in sorted(self.broken.items())
            ],
            "tree_problems": self.tree_problems,
            "missing": self.missing,
            "notes": self.notes,
        }

    def render(self) -> str:
        """Summary, then every broken frame by sequence and ts with its reasons."""
        splits = ", ".join(f"{k} {v}" for k, v in self.splits.items())
        lines = [
            f"{self.root}: {self.frames} frames in {self.sequences} sequences ({splits})",
            f"problems: {len(self.broken)} broken frame(s), {len(self.tree_problems)} other problem(s)",
        ]
        if any(self.missing.values()):
            lines.append(
                "missing (not counted as problems): " + ", ".join(f"{k} {v}" for k, v in self.missing.items() if v)
            )
        if self.notes:
            lines.append("")
            lines.append("notes (not counted as problems):")
            lines.extend(f"  {n}" for n in self.notes)
        if self.tree_problems:
            lines.append("")
            lines.append("tree:")
            lines.extend(f"  {p}" for p in self.tree_problems)
        current = None
        for (seq, ts), reasons in sorted(self.broken.items(), key=lambda kv: (kv[0][0] == "", kv[0])):
            if seq != current:
                lines.append("")
                lines.append(f"{seq or '(no sequence: test label without raw data)'}:")
                current = seq
            for reason in reasons:
                lines.append(f"  {ts}  {reason}")
        lines.append("")
        lines.append("OK: no problems found" if self.ok else "BROKEN: see above")
        return "\n".join(lines)


def _check_pc(path: Path, depth: str, max_points: int | None, expected: int = POINTS_PER_FRAME) -> None:
    # The header first at every depth: a count other than a frame's is refused before any data is read.
    header = check_pcd_quick(path, expected_points=expected, count_lines=depth != "quick", max_points=max_points)
    missing = [f for f in PCD_FIELDS if f not in header.fields]
    if missing:
        raise ValueError(f"{path}: missing field(s) {', '.join(missing)}; expected {' '.join(PCD_FIELDS)}")
    if depth == "deep":
        points = read_pcd(path, max_points=max_points)
        bad = np.zeros(len(points), dtype=bool)
        for name in _COORDINATES:
            bad |= ~np.isfinite(points[name])
        if bad.any():
            raise ValueError(
                f"{path}: {int(bad.sum())} point(s) with NaN or infinite x, y or z (first: point {int(np.argmax(bad))}); "
                "K-Lane stores a point without return as x = y = z = 0"
            )


def _check_pickle_quick(path: Path, kind: str) -> None:
    """Cheap plausibility check without loading: a whole pickle (first and last byte) of at least the array size."""
    size = path.stat().st_size
    if size == 0:
        raise ValueError(f"{path}: empty file, expected a pickle of numpy arrays")
    with open_regular(path) as f:
        head = f.read(2)
        f.seek(size - 1)
        last = f.read(1)
    if len(head) < 2 or head[0] != 0x80:
        raise ValueError(f"{path}: not a pickle (first bytes {head!r})")
    if last[0] != _PICKLE_STOP:
        raise ValueError(f"{path}: truncated pickle (it does not end with the STOP opcode)")
    if size < _MIN_PICKLE_BYTES[kind]:
        raise ValueError(f"{path}: truncated pickle: {size} bytes, a {kind} takes at least {_MIN_PICKLE_BYTES[kind]}")


def _check_bev_image(path: Path, report: CheckReport, quick: bool) -> None:
    if quick:
        _check_pickle_quick(path, "bev_image")
        legacy = path.stat().st_size < _RELEASED_BEV_IMAGE_BYTES
    else:
        legacy = read_bev_image(path).form == BEV_IMAGE_LEGACY_RGB
    if legacy:
        report.add_legacy("bev_image", path)


def _check_label_image(path: Path, report: CheckReport, quick: bool) -> np.ndarray | None:
    if quick:
        _check_pickle_quick(path, "bev_image_label")
        return None
    image = read_bev_image_label(path)
    form = label_image_form(image)
    if form is None:
        raise ValueError(
            f"{path}: holds colours other than black and the labelling tool's lane colours (BGR "
            "klane.constants.TOOL_LANE_COLOURS_BGR); the tool's counting would not see those pixels"
        )
    if form == LABEL_IMAGE_LEGACY_RGB:
        report.add_legacy("bev_image_label", path)
        return upgrade_label_image(image)
    return image


def _compare_label_image(label: np.ndarray, image: np.ndarray, path: Path) -> None:
    """The label must be what the labelling tool counts from its label image (klane.geometry.labels.
    count_label_image): a torn save, or a label or image edited alone, leaves cells that disagree."""
    counted = count_label_image(image)
    differ = int(np.count_nonzero(counted != label))
    if differ:
        raise ValueError(
            f"{path}: {differ} of the label's {label.size} cells disagree with the label image (the labelling tool's "
            "count of it); the label and its image were not saved together"
        )


def _check_pillars(path: Path) -> None:
    problems = pillar_problems(*read_pillars(path, strict=True))
    if problems:
        raise ValueError(f"{path}: invalid pillar tensor: " + "; ".join(problems))


def _check_frontal(path: Path, depth: str, expected: tuple[int, int] | None = FRONTAL_SIZE) -> None:
    from PIL import Image, UnidentifiedImageError

    size = path.stat().st_size
    if size == 0:
        raise ValueError(f"{path}: empty file, expected a JPEG image")
    try:
        with open_regular(path) as raw, Image.open(raw) as img:
            img_size, fmt, mode = img.size, img.format, img.mode
            if depth == "deep" and fmt == "JPEG" and img_size == expected:
                img.load()
    except (UnidentifiedImageError, Image.DecompressionBombError, OSError, SyntaxError) as exc:
        raise ValueError(f"{path}: not a readable image ({exc})") from None
    if fmt != "JPEG":
        raise ValueError(f"{path}: image format {fmt}, expected JPEG")
    if mode != "RGB":
        raise ValueError(f"{path}: image mode {mode}, expected RGB")
    if expected is None:
        raise ValueError(f"{path}: a camera image in a sequence whose sensor.txt says 'camera: none'")
    if img_size != expected:
        raise ValueError(f"{path}: image size {img_size[0]} x {img_size[1]}, expected {expected[0]} x {expected[1]}")
    with open_regular(path) as f:
        f.seek(max(0, size - 64))
        tail = f.read()
    if _JPEG_END not in tail:
        raise ValueError(f"{path}: truncated JPEG (no end-of-image marker)")


def check_frame(
    frame: FrameRecord,
    index: DatasetIndex,
    report: CheckReport,
    depth: str = "default",
    max_points: int | None = DEFAULT_MAX_POINTS,
    sensor: SensorSpec = KLANE_SENSOR,
) -> None:
    """Check every present file of one frame against its sequence's ``sensor``, recording problems in ``report``."""
    quick = depth == "quick"
    checks = {
        "pc": lambda p: _check_pc(p, depth, max_points, sensor.points_per_frame),
        "label": _check_label,
        "bev_tensor": (lambda p: _check_pickle_quick(p, "bev_tensor")) if quick else _check_pillars,
        "bev_image": lambda p: _check_bev_image(p, report, quick),
        "bev_image_label": lambda p: _check_label_image(p, report, quick),
        "frontal_img": lambda p: _check_frontal(p, depth, sensor.camera_size),
    }
    loaded = {}  # kind -> the array its check read (label, label image), for the checks across files
    for kind in FILE_KINDS:
        path = frame.paths.get(kind)
        if path is None:
            continue
        if not path.is_file():  # a FIFO would block the reader, a folder cannot be read
            report.add(frame, f"{kind}: {path}: not a regular file")
            continue
        try:
            loaded[kind] = checks[kind](path)
        except (ValueError, OSError) as exc:
            report.add(frame, f"{kind}: {exc}")
        except Exception as exc:  # noqa: BLE001 - bad data must never stop the scan
            report.add(frame, f"{kind}: {path}: unreadable ({type(exc).__name__}: {exc})")
    if loaded.get("label") is not None and loaded.get("bev_image_label") is not None:
        try:
            _compare_label_image(loaded["label"], loaded["bev_image_label"], frame.paths["bev_image_label"])
        except ValueError as exc:
            report.add(frame, f"bev_image_label: {exc}")
    if frame.split in LABELLED_SPLITS and not frame.has("pc"):
        where = "no raw data in any train/seq_*/ folder" if not frame.seq else "no point cloud"
        report.add(frame, f"{frame.split} label has {where}")
    if frame.split == "test" and frame.seq and not frame.has("bev_tensor"):
        report.add(
            frame,
            "test frame has no bev_tensor: the published test loader finds a test frame's sequence "
            "by its bev_tensor file and fails without it",
        )
    if frame.split == "test" and frame.ts not in index.test_descriptions:
        if frame.ts in report.invalid_description_ts:
            report.add(frame, "its line in description_frames_test.txt is invalid (see above)")
        else:
            report.add(frame, "test label has no line in description_frames_test.txt")


def _check_label(path: Path) -> np.ndarray:
    label = read_label(path)
    problems = validate_label_array(label)
    if problems:
        raise ValueError(f"{path}: invalid label: " + "; ".join(problems))
    return label


def check_sequences(index: DatasetIndex, report: CheckReport) -> None:
    """Each sequence's six data folders, calib_seq.txt and description.txt (and how the published loaders read them)."""
    for seq in index.sequences:
        seq_dir = index.sequence_dir(seq)
        absent = [folder for folder in SEQ_DATA_FOLDERS if not (seq_dir / folder).is_dir()]
        if absent:
            report.add_tree(
                f"{seq}: missing folder(s) {', '.join(absent)} in {seq_dir}: the published loader lists all six data "
                "folders of every sequence and fails without one (klane.io.make_sequence_dirs creates them)"
            )
        _check_sequence_file(seq, sequence_paths(index.root, seq).calib, report)
        _check_sequence_file(seq, sequence_paths(index.root, seq).description, report)


def _check_sequence_file(seq: str, path: Path, report: CheckReport) -> None:
    if not path.is_file():
        report.add_tree(f"{seq}: missing {path}")
        return
    try:
        text = read_text_bytes(path).decode("utf-8")
        if path.name == CALIB_FILE:
            note = devkit_text.calib_mismatch(text, parse_calib(text, path))
        else:
            words = parse_description(text, path)
            if not words:
                report.add_tree(f"{seq}: {path} is empty; expected words from {', '.join(SEQUENCE_WORDS)}")
                return
            note = devkit_text.description_mismatch(text, words)
    except UnicodeDecodeError as exc:
        report.add_tree(f"{seq}: {path}: not UTF-8 text ({exc})")
    except (ValueError, OSError) as exc:
        report.add_tree(f"{seq}: {exc}")
    else:
        if note:
            report.add_note(f"{path}: {note}")


def check_tree(
    root: str | os.PathLike,
    depth: str = "default",
    progress: bool = False,
    max_points: int | None = DEFAULT_MAX_POINTS,
) -> CheckReport:
    """Validate the tree under ``root``; never raises for bad data (FileNotFoundError if root is absent).

    Args:
        depth: "quick", "default" or "deep" (see the module docstring).
        progress: show a tqdm bar over frames on stderr.
        max_points: a point cloud whose header claims more points is reported without being read (memory
            bound); None: no limit.
    """
    if depth not in ("quick", "default", "deep"):
        raise ValueError(f"depth {depth!r}; choose from quick, default, deep")
    if max_points is not None and (isinstance(max_points, bool) or not isinstance(max_points, int) or max_points < 1):
        raise ValueError(f"max_points={max_points!r}; expected a positive integer or None")
    index = DatasetIndex(root, strict=False)
    finished = _finish_torn_saves(index)
    report = CheckReport(root=index.root, frames=len(index.frames), sequences=len(index.sequences))
    report.splits = {s: len(index.split(s)) for s in SPLITS}
    report.missing = {k: sum(1 for f in index.frames if f.seq and not f.has(k)) for k in ("pc", *_OPTIONAL_KINDS)}
    for problem in index.problems:
        if problem.ts:
            frame = index._by_ts.get(problem.ts)
            if frame is not None:
                report.add(frame, problem.message)
                continue
        report.add_tree(problem.message)
    _check_manifest(index.root, report)
    _check_journals(index.root, report, finished)
    _check_descriptions_file(index, report)
    check_sequences(index, report)
    sensors = sequence_sensors(index.root, index.sequences, report.add_tree)
    frames = index.frames
    if progress:
        from tqdm import tqdm

        frames = tqdm(frames, desc="checking frames", unit="frame", disable=None)
    for frame in frames:
        check_frame(frame, index, report, depth, max_points, sensors.get(frame.seq, KLANE_SENSOR))
    _note_legacy_forms(report)
    return report


def _note_legacy_forms(report: CheckReport) -> None:
    """One note per kind of file in an older klane form, naming the command that rewrites them (and the links
    among them, which it refuses to rewrite)."""
    real_root = os.path.realpath(report.root)
    for kind, paths in sorted(report.legacy.items()):
        report.add_note(
            f"{len(paths)} {_LEGACY_WHAT[kind]}, e.g. {paths[0]}: `{UPGRADE_COMMAND} {report.root}` rewrites them "
            "in place"
        )
        for path in paths:
            real = os.path.realpath(path)
            if os.path.islink(path) or os.path.commonpath([real_root, real]) != real_root:
                report.add_note(
                    f"{path}: a link (to {real}); `{UPGRADE_COMMAND}` writes nothing through a link and refuses "
                    "the tree until it is replaced by a copy of the file"
                )


def _check_manifest(root: Path, report: CheckReport) -> None:
    try:
        for problem in manifest_problems(root):
            report.add_tree(problem)
    except (ValueError, OSError) as exc:
        report.add_tree(str(exc))


def _finish_torn_saves(index: DatasetIndex) -> list | None:
    """A torn save's journal in the tree (klane.journal): finished or rolled back as any writer of the tree does,
    holding the tree lock, before the files are checked (the index scanned again). Returns what was done, [] when
    there was nothing to do, None when it could not be tried (another writer holds the lock, a read-only tree):
    then the check only reports the journals."""
    if not journal_files(index.root):
        return []
    try:
        with TreeLock(index.root, wait_s=CHECK_LOCK_WAIT_S) as lock:
            done = lock.recovered
    except (TreeBusyError, OSError):
        return None
    if any(r.action != "left" for r in done):
        index.reload()
    return done


def _check_journals(root: Path, report: CheckReport, finished: list | None) -> None:
    """What check did with a torn save's journal, or (when it could not) what the next writer of the tree will."""
    for torn in finished if finished is not None else journal_plan(root):
        if torn.action == "left":
            report.add_tree(f"{torn.describe()}; no klane writer will act on it: compare the files by hand")
        elif finished is not None:
            report.add_note(f"{torn.summary}: {torn.action} by this check, as the next klane writer would")
        else:
            will = "roll it forward" if torn.action == "rolled forward" else "roll it back"
            report.add_tree(f"{torn.summary}: the next `klane app {root}` or `{UPGRADE_COMMAND} {root}` will {will}")


def _check_descriptions_file(index: DatasetIndex, report: CheckReport) -> None:
    path = index.root / TEST_DESCRIPTIONS
    test_ts = {f.ts for f in index.split("test")}
    if not path.is_file():
        if test_ts:
            report.add_tree(f"missing {path} ({len(test_ts)} test labels need a description line each)")
        return
    try:
        text = read_text_bytes(path, MAX_TEST_DESCRIPTIONS_BYTES).decode("utf-8", errors="replace")
    except (ValueError, OSError):
        return  # the index reported it
    described = {line.split(",", 1)[0].strip() for line in text_lines(text)}
    report.invalid_description_ts = described - set(index.test_descriptions)
    for ts in index.test_descriptions:
        if ts not in test_ts:
            report.add_tree(f"{path}: frame {ts} is described but has no label in test/")
    for note in devkit_text.descriptions_file_mismatch(text):
        report.add_note(f"{path}: {note}")
