"""Review states of labelled frames: a sidecar file per sequence, beside the labeller's vertices, that the published
loaders never read.

    train/seq_N/.klane-vertices/review_states.json

Each frame is in one of four states:

- ``unlabelled``: no label file;
- ``labelled``: a label, not reviewed (or reviewed before the label last changed);
- ``reviewed``: a reviewer accepted this version of the label;
- ``needs-fix``: a reviewer sent this version of the label back to the labeller.

Only the last two are stored, each with the SHA-256 of the label pickle it was given for (as klane.io.vertices
ties the vertices to it): once the label changes, the entry no longer applies and the frame counts as
``labelled`` again (a fixed frame waits for the next review; a re-labelled reviewed frame is reviewed again).
Format ``klane-review-1``::

    {"format": "klane-review-1",
     "frames": {"<ts>": {"state": "reviewed", "label_sha256": "<hex>"}, ...}}

The folder is hidden and inside the sequence folder (see klane.io.vertices for why that is safe): klane's index
and ``klane check`` skip it, the published loaders never list it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from klane.atomic import atomic_write_text
from klane.errors import InputError
from klane.io.files import open_regular, read_regular
from klane.io.index import sequence_paths
from klane.io.pickles import MAX_PICKLE_BYTES
from klane.io.vertices import FOLDER, label_digest

__all__ = [
    "FILE",
    "FORMAT",
    "KEPT_STATES",
    "STATES",
    "frame_state",
    "read_review",
    "review_path",
    "sequence_states",
    "set_state",
]

FORMAT = "klane-review-1"
FILE = "review_states.json"
STATES = ("unlabelled", "labelled", "reviewed", "needs-fix")
KEPT_STATES = ("reviewed", "needs-fix")  # what the file holds; the other two follow from the label's presence
MAX_BYTES = 8 << 20  # ~80 bytes a frame: room for 100k frames of a sequence


def review_path(root: str | os.PathLike, seq: str) -> Path:
    """The review file of sequence ``seq``."""
    if not seq:
        raise ValueError("no sequence folder, nowhere to keep review states")
    return sequence_paths(root, seq).dir / FOLDER / FILE


def read_review(path: str | os.PathLike) -> dict[str, dict[str, str]]:
    """ts -> {"state", "label_sha256"} of a review file ({} when there is none).

    Raises:
        InputError (a ValueError): not a klane-review-1 file (the message names it).
    """
    path = Path(path)
    try:
        with open_regular(path) as f:
            raw = f.read(MAX_BYTES + 1)
    except (FileNotFoundError, NotADirectoryError):
        return {}
    if len(raw) > MAX_BYTES:
        raise InputError(f"{path}: larger than {MAX_BYTES} bytes, not a review file")
    try:
        data = json.loads(raw.decode("utf-8"))
    except (RecursionError, UnicodeDecodeError, ValueError):
        raise InputError(f"{path}: not JSON, expected a {FORMAT} file") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT or not isinstance(data.get("frames"), dict):
        raise InputError(f"{path}: expected a {FORMAT} file")
    out = {}
    for ts, entry in data["frames"].items():
        if not (
            isinstance(entry, dict) and entry.get("state") in KEPT_STATES and isinstance(entry.get("label_sha256"), str)
        ):
            raise InputError(
                f"{path}: frame {ts!r}: expected {{'state': one of {', '.join(KEPT_STATES)}, 'label_sha256': hex}}"
            )
        out[str(ts)] = {"state": entry["state"], "label_sha256": entry["label_sha256"]}
    return out


def frame_state(label_bytes: bytes | None, entry: dict | None) -> str:
    """A frame's state from its label pickle's bytes (None: no label) and its review entry (None: none)."""
    if label_bytes is None:
        return "unlabelled"
    if entry is None or entry.get("label_sha256") != label_digest(label_bytes):
        return "labelled"
    return entry["state"]


def sequence_states(root: str | os.PathLike, seq: str, labels: dict[str, Path | None]) -> dict[str, str]:
    """ts -> state of the frames of one sequence; ``labels``: ts -> its label pickle (None: no label). Only the
    labels of frames with a review entry are read."""
    entries = read_review(review_path(root, seq))
    out = {}
    for ts, label in labels.items():
        entry = entries.get(ts)
        if label is None:
            out[ts] = "unlabelled"
        elif entry is None:
            out[ts] = "labelled"
        else:
            out[ts] = frame_state(read_regular(label, MAX_PICKLE_BYTES["label"]), entry)
    return out


def set_state(path: str | os.PathLike, ts: str, state: str, label_bytes: bytes) -> Path:
    """Set frame ``ts``'s review state for the label whose pickle bytes are ``label_bytes`` and rewrite the file
    atomically (``labelled`` removes the entry). Call it holding the tree's write lock (read, change, replace).

    Raises:
        InputError: ``state`` is not reviewed, needs-fix or labelled.
    """
    if state not in (*KEPT_STATES, "labelled"):
        raise InputError(f"review state {state!r}: expected one of {', '.join((*KEPT_STATES, 'labelled'))}")
    path = Path(path)
    frames = read_review(path)
    if state == "labelled":
        frames.pop(ts, None)
    else:
        frames[ts] = {"state": state, "label_sha256": label_digest(label_bytes)}
    data = {"format": FORMAT, "frames": dict(sorted(frames.items()))}
    path.parent.mkdir(exist_ok=True)
    return atomic_write_text(path, json.dumps(data, indent=0, separators=(",", ":")) + "\n", overwrite=True)
