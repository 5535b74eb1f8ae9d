"""How the published devkit's loaders read K-Lane's text files, to find where they would get other values than klane.

klane's readers are lenient (any spacing, a missing newline); the published loaders are not. Both of them
(the training loader, baseline/datasets/klane.py, and the visualisation loader, baseline/datasets/avelane_vis.py)
open the files in text mode, so "\\r\\n" reads as "\\n". What they do with the lines, restated here:
- description.txt: the first line, split on ","; the last piece loses its last character (meant to be the
  newline, so a file without one loses a letter).
- calib_seq.txt (visualisation loader): the first line, split on ","; the piece after the last comma is
  dropped (meant to be the empty piece after the trailing comma) and float() reads the others.
- description_frames_test.txt: the training loader strips each line's newline and splits it on ", ", and
  matches the first piece to the frame's time string. The visualisation loader splits every line on ",",
  drops the last character of every line but the file's last (its newline), reads the count with int() and
  drops the first character of each condition (the space after the comma).

Each ``*_mismatch`` function returns a message when a loader would read other values than klane does (or fail),
and None when they agree. ``klane check`` reports these as notes.
"""

from __future__ import annotations

from collections.abc import Sequence

from klane.io.text import Calibration, TestDescription, parse_test_description_line, text_lines


def _universal_newlines(text: str) -> str:
    return text.replace("\r\n", "\n").replace("\r", "\n")


def _first_line(text: str) -> str:
    """What text-mode ``readline()`` returns: up to and including the first newline."""
    text = _universal_newlines(text)
    end = text.find("\n")
    return text if end < 0 else text[: end + 1]


def devkit_description(text: str) -> list[str]:
    """The words of a description.txt as both published loaders read them."""
    words = _first_line(text).split(",")
    words[-1] = words[-1][:-1]
    return words


def devkit_calib(text: str) -> list[float]:
    """The values of a calib_seq.txt as the published visualisation loader reads them.

    Raises:
        ValueError: where that loader's float() would fail.
    """
    return [float(v) for v in _first_line(text).split(",")[:-1]]


def description_mismatch(text: str, words: Sequence[str]) -> str | None:
    """Whether the published loaders read other words than ``words`` (klane's reading) from description.txt."""
    got = devkit_description(text)
    if got == list(words):
        return None
    return (
        f"the published loaders read the words {got}, not {list(words)} (they expect one line like "
        f"{','.join(words)!r} ending with a newline)"
    )


def calib_mismatch(text: str, calib: Calibration) -> str | None:
    """Whether the published visualisation loader reads other values than ``calib`` (klane's reading)."""
    expected = "one line of ten values, each followed by a comma"
    try:
        got = devkit_calib(text)
    except ValueError as exc:
        return f"the published visualisation loader fails on it ({exc}); it expects {expected}"
    if got == calib.as_list():
        return None
    return f"the published visualisation loader reads {len(got)} values {got}; it expects {expected}"


def _vis_reading(line: str, last: bool) -> tuple[str, int, list[str]]:
    """One line (with its newline, if any) as the visualisation loader reads it; ValueError/IndexError if it fails."""
    parts = line.split(",")
    if not last:
        parts[-1] = parts[-1][:-1]
    return parts[0], int(parts[1]), [p[1:] for p in parts[2:]]


def descriptions_file_mismatch(text: str) -> list[str]:
    """Where each published loader would read description_frames_test.txt differently from klane.

    Lines klane itself cannot parse are left out (``klane check`` reports them as problems).

    Returns:
        At most one message per loader, counting its misread lines and describing the first.
    """
    lines = text_lines(_universal_newlines(text), keepends=True)
    misread: dict[str, list[str]] = {"training": [], "visualisation": []}
    for number, line in enumerate(lines, start=1):
        ours = _parse_or_none(line)
        if ours is None and line.strip():
            continue
        expected = [ours.ts, str(ours.num_lanes), *ours.conditions] if ours else None
        if expected is not None and line.strip("\n").split(", ") != expected:
            misread["training"].append(f"line {number} splits on ', ' into {line.strip(chr(10)).split(', ')}")
        try:
            vis = _vis_reading(line, last=number == len(lines))
            vis_ok = ours is not None and vis == (ours.ts, ours.num_lanes, list(ours.conditions))
            problem = f"line {number} reads as {vis}"
        except (ValueError, IndexError) as exc:
            vis_ok, problem = False, f"line {number} makes it fail ({type(exc).__name__}: {exc})"
        if not vis_ok:
            misread["visualisation"].append(problem)
    return [
        f"the published {loader} loader reads {len(found)} of {len(lines)} line(s) differently ({found[0]}); "
        "rewrite it with klane.io.write_test_descriptions(path, klane.io.read_test_descriptions(path), overwrite=True)"
        for loader, found in misread.items()
        if found
    ]


def _parse_or_none(line: str) -> TestDescription | None:
    if not line.strip():
        return None
    try:
        return parse_test_description_line(line)
    except ValueError:
        return None
