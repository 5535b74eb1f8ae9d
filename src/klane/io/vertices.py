"""The labeller's own vertices of a saved label: a sidecar file the published loaders never read.

A label pickle holds one cell per lane and row; the polyline a labeller clicked (a 4-point lane, say) cannot be
read back from it, only refitted. The app therefore keeps the clicked vertices beside the label:

    train/seq_N/.klane-vertices/vertices_<ts>.json

A hidden folder inside the sequence folder, for train and test frames alike (a test frame's raw files live in its
sequence). The published loaders (baseline/datasets/klane.py, avelane_vis.py) list only ``train/``, the six data
folders of each sequence by name and ``test/``, so they never see it; klane's index skips hidden entries of a
sequence folder. Every entry of ``train/``, ``test/`` and ``bev_tensor_label/`` is read by the published loaders,
so the sidecar must never go there.

The file names the SHA-256 of the label pickle it was written with: when the label is changed by another tool,
the sidecar no longer matches and is ignored (the label is refitted), so a stale sidecar can never show lanes
that are not in the label. Format ``klane-vertices-1``::

    {"format": "klane-vertices-1", "ts": "<ts>", "label_sha256": "<hex>",
     "lanes": {"2": [[x, y], ...], ...}}            # x, y in metres (lidar frame), as the app sent them
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
from pathlib import Path

from klane.atomic import atomic_write_text
from klane.constants import NUM_LANES, ROI_X, ROI_Y
from klane.errors import InputError
from klane.io.files import open_regular
from klane.io.index import sequence_paths

log = logging.getLogger(__name__)

FORMAT = "klane-vertices-1"
FOLDER = ".klane-vertices"
MAX_BYTES = 1 << 20  # a label's vertices are a few kB; refuse to parse anything much larger
MAX_POINTS_PER_LANE = 4000  # what the app's editor accepts for one lane (klane.app.validate)


def _first_line(exc: BaseException) -> str:
    return str(exc).splitlines()[0][:200] if str(exc) else type(exc).__name__


__all__ = ["FOLDER", "FORMAT", "label_digest", "read_vertices", "vertices_path", "write_vertices"]


def vertices_path(root: str | os.PathLike, seq: str, ts: str) -> Path:
    """Where the vertices of frame (seq, ts) are kept (see the module docstring)."""
    if not seq:
        raise ValueError(f"frame {ts}: no sequence folder, nowhere to keep its vertices")
    return sequence_paths(root, seq).dir / FOLDER / f"vertices_{ts}.json"


def label_digest(label_bytes: bytes) -> str:
    """SHA-256 (hex) of a label pickle's bytes: what a sidecar is tied to."""
    return hashlib.sha256(label_bytes).hexdigest()


def write_vertices(path: str | os.PathLike, ts: str, lanes: dict[int, list], label_bytes: bytes) -> Path:
    """Write the vertices of the label whose pickle bytes are ``label_bytes`` (atomically, replacing the last).

    Args:
        path: the sidecar (:func:`vertices_path`).
        ts: the frame's time string.
        lanes: lane id -> [[x, y], ...] metres, the polylines the label was rasterised from.
        label_bytes: the label pickle's bytes as written.
    """
    data = {
        "format": FORMAT,
        "ts": ts,
        "label_sha256": label_digest(label_bytes),
        "lanes": {str(int(k)): [[float(x), float(y)] for x, y in pts] for k, pts in sorted(lanes.items()) if len(pts)},
    }
    return atomic_write_text(path, json.dumps(data, separators=(",", ":")) + "\n", overwrite=True)


def _point(p) -> list[float] | None:
    """[x, y] floats of one vertex when it is two finite numbers inside the ROI (as the app's editor sends them)."""
    if not (
        isinstance(p, list) and len(p) == 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p)
    ):
        return None
    try:
        x, y = float(p[0]), float(p[1])  # a 400-digit integer overflows here
    except OverflowError:
        return None
    (x0, x1), (y0, y1) = ROI_X, ROI_Y
    return [x, y] if math.isfinite(x) and math.isfinite(y) and x0 <= x <= x1 and y0 <= y <= y1 else None


def _lanes(value, path: Path) -> dict[int, list[list[float]]]:
    if not isinstance(value, dict):
        raise InputError(f"{path}: 'lanes' is {type(value).__name__}, expected an object of lane id -> points")
    out = {}
    for key, pts in value.items():
        if not (key.isdigit() and int(key) < NUM_LANES):
            raise InputError(f"{path}: lane id {key!r}, expected 0..{NUM_LANES - 1}")
        if not isinstance(pts, list) or not 2 <= len(pts) <= MAX_POINTS_PER_LANE:
            raise InputError(f"{path}: lane {key}: expected a list of 2 to {MAX_POINTS_PER_LANE} [x, y] points")
        points = [_point(p) for p in pts]
        if None in points:
            raise InputError(
                f"{path}: lane {key}: expected [x, y] finite numbers in metres inside the ROI x {ROI_X}, y {ROI_Y}"
            )
        out[int(key)] = points
    return out


def read_vertices(path: str | os.PathLike, label_bytes: bytes) -> dict[int, list[list[float]]] | None:
    """The vertices kept for the label whose pickle bytes are ``label_bytes``; None when there is no sidecar or it
    belongs to another version of the label (changed by another tool since).

    Raises:
        InputError (a ValueError): the sidecar is not a klane-vertices-1 file, or holds more or other than the
            app writes (the message names it).
    """
    path = Path(path)
    try:
        with open_regular(path) as f:
            raw = f.read(MAX_BYTES + 1)
    except (FileNotFoundError, NotADirectoryError):
        return None
    if len(raw) > MAX_BYTES:
        raise InputError(f"{path}: larger than {MAX_BYTES} bytes, not a vertices file")
    try:
        data = json.loads(raw.decode("utf-8"))
    except RecursionError:
        raise InputError(f"{path}: nested deeper than JSON of a {FORMAT} file can be") from None
    except (UnicodeDecodeError, ValueError) as exc:  # JSONDecodeError; an integer of over 4300 digits
        raise InputError(f"{path}: not JSON ({_first_line(exc)}), expected a {FORMAT} file") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise InputError(f"{path}: expected a {FORMAT} file")
    if data.get("label_sha256") != label_digest(label_bytes):
        log.info("%s: written for another version of the label; refitting the lanes", path)
        return None
    return _lanes(data.get("lanes"), path)
