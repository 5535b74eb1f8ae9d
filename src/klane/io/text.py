"""K-Lane's small text files: description.txt, calib_seq.txt and description_frames_test.txt.

Each is written in the layout the published devkit's loaders read back to the same values (``devkit_text``
checks that); each reader also accepts the looser forms klane 0.1 and hand editing produce. A file larger
than its kind can plausibly be is refused before it is read.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from klane.atomic import atomic_write_bytes, atomic_write_text, numbered_backup
from klane.constants import CONDITION_WORDS, NUM_LANES, OCC_CONDITIONS, ROAD_CONDITIONS, TIME_CONDITIONS
from klane.geometry.camera import Calibration
from klane.io.files import read_regular

TS_PATTERN = re.compile(r"^[0-9]{15}$")  # ASCII digits only (\d takes any script's digits)
LANE_COUNT = re.compile(r"^-?[0-9]+$")
SEQUENCE_WORDS = tuple(w for w in CONDITION_WORDS if w not in OCC_CONDITIONS)
MAX_SEQUENCE_FILE_BYTES = 64 << 10  # description.txt, calib_seq.txt: one short line
MAX_TEST_DESCRIPTIONS_BYTES = 64 << 20  # K-Lane's 7695 lines take 0.3 MB
# Published layout of a description_frames_test.txt line: fields joined by a comma and one space.
DESCRIPTION_SEP = ", "
# What klane's editor (the app) writes beyond what a file may hold: at most one word of each of these groups, and
# at most this many lanes. A reader accepts more (the published tool's check boxes allowed daylight and night).
EXCLUSIVE_CONDITIONS = (TIME_CONDITIONS, ROAD_CONDITIONS, ("lightcurve", "curve"))
MAX_EDITED_LANES = 2 * NUM_LANES


def read_text_bytes(path: str | os.PathLike, max_bytes: int = MAX_SEQUENCE_FILE_BYTES) -> bytes:
    """The bytes of a small text file, refusing one larger than ``max_bytes`` without reading it."""
    return read_regular(Path(path), max_bytes)


def _read_text(path: Path, max_bytes: int = MAX_SEQUENCE_FILE_BYTES) -> str:
    try:
        return read_text_bytes(path, max_bytes).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not UTF-8 text ({exc})") from None


_LINE_END = re.compile(r"(\r\n|\r|\n)")


def text_lines(text: str, keepends: bool = False) -> list[str]:
    """The lines of a text file, the one line rule of klane's readers and writers: a line ends at "\n", "\r\n" or
    "\r" only, as Python's text mode (the published loaders) and ``bytes.splitlines`` (klane's writers) see it.
    ``str.splitlines`` also breaks at a form feed, \v, \x1c-\x1e, \x85, \u2028 and \u2029, which the others keep
    inside a line: a reader using it saw two lines where the writer replaced one."""
    parts = _LINE_END.split(text)  # [line, ending, line, ending, ..., last]
    lines = [parts[k] + (parts[k + 1] if keepends else "") for k in range(0, len(parts) - 1, 2)]
    if parts[-1]:
        lines.append(parts[-1])
    return lines


# ------------------------------------------------------------------------------------------ description.txt


def parse_description(text: str, path: Path | str = "description.txt", strict: bool = True) -> list[str]:
    words = [w.strip() for line in text_lines(text) for w in line.split(",")]
    words = [w for w in words if w]
    if strict:
        unknown = [w for w in words if w not in SEQUENCE_WORDS]
        if unknown:
            raise ValueError(
                f"{path}: unknown condition word(s) {', '.join(map(repr, unknown))}; expected words from "
                f"{', '.join(SEQUENCE_WORDS)}"
            )
    return words


def read_description(path: str | os.PathLike, strict: bool = True) -> list[str]:
    """Read a sequence's description.txt (one comma-separated line, e.g. ``urban,daylight``).

    Raises:
        ValueError: (``strict``) a word outside the condition vocabulary.
    """
    path = Path(path)
    return parse_description(_read_text(path), path, strict=strict)


def write_description(path: str | os.PathLike, words: Iterable[str], overwrite: bool = False) -> Path:
    """Write description.txt as one comma-separated line; refuses to replace one unless ``overwrite``."""
    words = [str(w).strip() for w in words]
    parse_description(",".join(words), path)  # validates the vocabulary
    return atomic_write_text(path, ",".join(words) + "\n", overwrite=overwrite)


# ------------------------------------------------------------------------------------------------ calib_seq.txt


def parse_calib(text: str, path: Path | str = "calib_seq.txt") -> Calibration:
    tokens = [t.strip() for t in text.replace("\n", ",").split(",")]
    tokens = [t for t in tokens if t]
    if len(tokens) != 10:
        raise ValueError(
            f"{path}: expected 10 calibration values (fx,fy,px,py,roll,pitch,yaw,x,y,z,), found {len(tokens)}"
        )
    values = []
    for k, token in enumerate(tokens):
        try:
            value = float(token)
        except ValueError:
            raise ValueError(f"{path}: calibration value {k + 1} is {token!r}, expected a number") from None
        if not math.isfinite(value):
            raise ValueError(f"{path}: calibration value {k + 1} is {token!r}, expected a finite number")
        values.append(value)
    return Calibration(*values)


def read_calib(path: str | os.PathLike) -> Calibration:
    """Read calib_seq.txt: one line ``fx,fy,px,py,roll,pitch,yaw,x,y,z,`` (trailing comma).

    Raises:
        ValueError: not exactly 10 finite numbers.
    """
    path = Path(path)
    return parse_calib(_read_text(path), path)


def format_calib(calib: Calibration) -> str:
    return "".join(f"{v!r}," for v in calib.as_list()) + "\n"


def write_calib(path: str | os.PathLike, calib: Calibration, overwrite: bool = True, backup: bool = True) -> Path:
    """Write calib_seq.txt (shortest round-trip decimals, trailing comma).

    Args:
        backup: when replacing a file, keep the previous one as ``calib_seq.txt.<n>.bak`` (n = 1, 2, ...; an
            older backup is never overwritten).
    """
    path = Path(path)
    if not isinstance(calib, Calibration):
        calib = Calibration(*calib)
    if not overwrite and path.exists():
        raise FileExistsError(f"{path}: already exists; pass overwrite=True (--overwrite) to replace it")
    if backup and path.exists():
        numbered_backup(path)
    return atomic_write_text(path, format_calib(calib), overwrite=overwrite)


# ------------------------------------------------------------------------------ description_frames_test.txt


@dataclass(frozen=True)
class TestDescription:
    """One line of description_frames_test.txt: ``<ts>, <number of lanes>, cond, cond, ...``."""

    __test__ = False  # not a pytest test class

    ts: str
    num_lanes: int
    conditions: tuple[str, ...]

    def __post_init__(self):
        object.__setattr__(self, "conditions", tuple(self.conditions))
        problem = _description_problem(self.ts, self.num_lanes, self.conditions)
        if problem:
            raise ValueError(problem)

    @property
    def occlusion(self) -> str:
        return next(c for c in self.conditions if c in OCC_CONDITIONS)

    def to_line(self) -> str:
        """The file line (no newline): ts, lane count and each condition, joined by ", " as the published
        labelling tool writes them (the published training loader splits on ", ")."""
        return DESCRIPTION_SEP.join((self.ts, str(self.num_lanes), *self.conditions))


def conditions_problem(conditions: Iterable[str], num_lanes, editing: bool = False) -> str | None:
    """What is wrong with a test frame's condition words and lane count, or None: the one rule, used by the reader
    (``editing=False``: known words, none repeated, exactly one of occ0..occ6, a non-negative lane count) and by
    the app's editor (``editing=True``: also at most one word of each EXCLUSIVE_CONDITIONS group and at most
    MAX_EDITED_LANES lanes)."""
    conditions = tuple(conditions)
    unknown = [c for c in conditions if c not in CONDITION_WORDS]
    if unknown:
        return f"unknown condition word(s) {', '.join(map(repr, unknown))}; expected {', '.join(CONDITION_WORDS)}"
    if len(set(conditions)) != len(conditions):
        return f"repeated condition word in {', '.join(conditions)}"
    if editing:
        for group in EXCLUSIVE_CONDITIONS:
            both = [c for c in conditions if c in group]
            if len(both) > 1:
                return f"conditions {' and '.join(both)} exclude each other; choose one"
    occ = [c for c in conditions if c in OCC_CONDITIONS]
    if len(occ) != 1:
        return f"expected exactly one of occ0..occ6, found {len(occ)} ({', '.join(occ) or 'none'})"
    if not isinstance(num_lanes, int) or isinstance(num_lanes, bool) or num_lanes < 0:
        return f"number of lanes {num_lanes!r} is not a non-negative integer"
    if editing and num_lanes > MAX_EDITED_LANES:
        return f"number of lanes {num_lanes} out of range; expected 0..{MAX_EDITED_LANES}"
    return None


def _description_problem(ts: str, num_lanes, conditions: tuple[str, ...]) -> str | None:
    if not isinstance(ts, str) or not TS_PATTERN.match(ts):
        return f"time string {ts!r} is not 15 digits"
    return conditions_problem(conditions, num_lanes)


def parse_test_description_line(line: str) -> TestDescription:
    """Parse one line, ``<ts>, <n>, cond, ...`` or the older ``<ts>,<n>, cond, ...`` (any spacing).

    ValueError says what is wrong (without the file and line, added by the caller).
    """
    parts = [p.strip() for p in line.strip().split(",")]
    if parts and parts[-1] == "":
        parts = parts[:-1]  # tolerate a trailing comma
    if len(parts) < 3:
        raise ValueError(f"expected '<ts>, <number of lanes>, cond, ...', found {line.strip()!r}")
    ts, num, conditions = parts[0], parts[1], tuple(parts[2:])
    if not LANE_COUNT.match(num):  # int() would also take "٣", "3_0" and " 3"
        raise ValueError(f"number of lanes {num!r} is not an integer (ASCII digits)")
    num_lanes = int(num)
    return TestDescription(ts, num_lanes, conditions)


def parse_test_descriptions(text: str, path: Path | str) -> tuple[dict[str, TestDescription], list[str]]:
    """All valid lines and the problems of the others (each naming the file and line)."""
    descs: dict[str, TestDescription] = {}
    problems: list[str] = []
    first_line: dict[str, int] = {}
    for line_no, line in enumerate(text_lines(text), start=1):
        if not line.strip():
            continue
        try:
            desc = parse_test_description_line(line)
        except ValueError as exc:
            problems.append(f"{path}: line {line_no}: {exc}")
            continue
        if desc.ts in descs:
            problems.append(
                f"{path}: line {line_no}: time string {desc.ts} already described on line {first_line[desc.ts]}"
            )
            continue
        descs[desc.ts] = desc
        first_line[desc.ts] = line_no
    return descs, problems


def read_test_descriptions(path: str | os.PathLike) -> dict[str, TestDescription]:
    """Read description_frames_test.txt into {ts: TestDescription}, in file order.

    Raises:
        ValueError: the first bad line (unknown word, not exactly one occN, bad ts, duplicate), with its number.
    """
    path = Path(path)
    descs, problems = parse_test_descriptions(_read_text(path, MAX_TEST_DESCRIPTIONS_BYTES), path)
    if problems:
        raise ValueError(problems[0] + (f" (and {len(problems) - 1} more bad lines)" if len(problems) > 1 else ""))
    return descs


def _as_descriptions(descs: Mapping[str, TestDescription] | Iterable[TestDescription]) -> list[TestDescription]:
    items = list(descs.values()) if isinstance(descs, Mapping) else list(descs)
    for item in items:
        if not isinstance(item, TestDescription):
            raise TypeError(f"expected TestDescription, got {type(item).__name__}")
    return items


def write_test_descriptions(
    path: str | os.PathLike, descs: Mapping[str, TestDescription] | Iterable[TestDescription], overwrite: bool = False
) -> Path:
    """Write description_frames_test.txt, one line per frame in the given order.

    Lines are ``<ts>, <n>, cond, ...`` joined by newlines, with none after the last line, as the published
    labelling tool saves the file: the published visualisation loader strips the newline of every line
    but the last, so a final newline would end up in the last frame's last condition.
    """
    items = _as_descriptions(descs)
    seen = set()
    for item in items:
        if item.ts in seen:
            raise ValueError(f"{path}: time string {item.ts} given twice")
        seen.add(item.ts)
    return atomic_write_text(path, "\n".join(item.to_line() for item in items), overwrite=overwrite)


def update_test_description(path: str | os.PathLike, desc: TestDescription) -> Path:
    """Replace the line of ``desc.ts`` (or append one), keeping every other line byte for byte.

    The new line is written in the published form. As in :func:`write_test_descriptions` the file's last
    line gets no newline: an appended line goes last without one (the line before it gets its missing
    newline), and a replaced last line loses a trailing newline.
    """
    path = Path(path)
    raw = read_text_bytes(path, MAX_TEST_DESCRIPTIONS_BYTES) if path.exists() else b""
    lines = raw.splitlines(keepends=True)
    key = desc.ts.encode("ascii")
    new_line = desc.to_line().encode("ascii")
    replaced = False
    for k, line in enumerate(lines):
        if line.split(b",", 1)[0].strip() == key:
            ending = line[len(line.rstrip(b"\r\n")) :] or b"\n"
            if not replaced:
                lines[k] = new_line + ending
                replaced = True
            else:
                lines[k] = b""  # a duplicate line of the same frame would contradict the new one
    if not replaced:
        if lines and not lines[-1].endswith((b"\n", b"\r")):
            lines[-1] += b"\n"
        lines.append(new_line)
    while lines and not lines[-1]:
        lines.pop()  # a removed duplicate at the end
    if lines and lines[-1].rstrip(b"\r\n") == new_line:
        lines[-1] = new_line  # the changed line is the last one: no newline after it
    return atomic_write_bytes(path, b"".join(lines), overwrite=True)
