"""Lanes as polylines in metres: the lane instances of a label or a prediction, and the polyline file form
(docs/benchmark.md#lane-files). No torch.

A lane is ``Lane(id, points, score)``: lane id 0..5, (N, 2) float64 x, y in metres (lidar frame, x forward, y
left), ordered along the lane, and a score in [0, 1] (None where the source has none).

- ``label_lanes(label)``: one lane per lane id, its points the cell centres row by row
  (``klane.geometry.labels.grid_to_polylines``, the one grid -> polyline rule).
- ``prediction_lanes(prediction)``: the same rule over the decoded lane ids (``lane_ids``: the class where
  conf > 0.5); the score is the mean conf over that id's lane cells.
- ``prediction_runs(prediction)``: what ``klane infer`` writes: one lane per connected run of a lane id
  (``klane.geometry.labels.grid_run_cells``), ordered along the lane, score = mean conf over the run's cells.
  ``label_runs(label)``: the same rule over a label (what ``klane export-bag --lanes labels`` draws).

The polyline file form, one frame: ``{"lanes": [{"id": k, "points": [[x, y], ...], "score": s}, ...]}`` ("score"
optional, "id" 0..5). Several frames in one file: ``{"frames": {"<ts>": {"lanes": [...]}, ...}}`` (other keys,
e.g. "model", "pcd", are ignored when read).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from klane import constants as C
from klane.atomic import atomic_write_text
from klane.errors import InputError
from klane.geometry.labels import cell_center_xy, cells_to_polylines, grid_run_cells, grid_to_polylines
from klane.io.prediction import lane_cells, lane_ids

__all__ = [
    "LANES_FORMAT",
    "LANES_FORMAT_VERSION",
    "Lane",
    "frame_name",
    "label_lanes",
    "label_runs",
    "lanes_from_json",
    "lanes_to_json",
    "prediction_lanes",
    "prediction_runs",
    "read_lanes",
    "write_lanes",
]

LANES_FORMAT = "klane-lanes"
LANES_FORMAT_VERSION = 1
MAX_POINTS_PER_LANE = 100_000  # a polyline file is read whole: refuse absurd lanes with one line
MAX_LANE_FILE_BYTES = 512 * 1024 * 1024


def frame_name(path: str | os.PathLike) -> str:
    """The frame a point-cloud file holds, as predictions are named: a K-Lane ``pc_<ts>.pcd`` gives ``<ts>`` (what
    ``klane evaluate`` looks for), any other file its name without the extension."""
    stem = Path(path).stem
    return stem[3:] if stem.startswith("pc_") and len(stem) > 3 else stem


@dataclass(frozen=True, eq=False)  # points are arrays: compare lanes by their fields, not with ==
class Lane:
    """One lane: ``id`` 0..5, ``points`` (N, 2) float64 x, y in metres ordered along the lane, ``score`` or None."""

    id: int
    points: np.ndarray
    score: float | None = None


def label_lanes(label) -> list[Lane]:
    """The lanes of a (144, 150) label or (144, 144) id grid: one per lane id, x ascending (no score)."""
    return [Lane(k, xy) for k, xy in sorted(grid_to_polylines(label).items())]


def _conf_and_ids(prediction: dict) -> tuple[np.ndarray, np.ndarray]:
    conf = np.asarray(prediction["conf"], dtype=np.float64)
    return conf, lane_ids(prediction["conf"], prediction["cls"])


def prediction_lanes(prediction: dict) -> list[Lane]:
    """The lanes of a prediction {"conf", "cls"} by the label's rule (one per lane id of the decoded lane cells),
    each scored with the mean conf over its cells."""
    # the decoded lane cells (lane_ids' rule: the class where conf > 0.5), row-major, without a grid of ids
    conf = np.asarray(prediction["conf"])
    flat = np.flatnonzero(lane_cells(conf))
    lane_of = np.asarray(prediction["cls"]).ravel()[flat].astype(np.uint8)
    flat, lane_of = flat[lane_of < C.NUM_LANES], lane_of[lane_of < C.NUM_LANES]
    rows, cols = np.divmod(flat, conf.shape[1])
    polylines = cells_to_polylines(rows, cols, lane_of)
    # each lane's confs (as float64) in row-major order, as conf[ids == k] lists them: the same mean, bit for bit
    values = conf.ravel()[flat[np.argsort(lane_of, kind="stable")]].astype(np.float64)
    ends = np.cumsum(np.bincount(lane_of, minlength=C.NUM_LANES))
    starts = np.concatenate([[0], ends[:-1]])
    return [Lane(k, xy, float(values[starts[k] : ends[k]].mean())) for k, xy in sorted(polylines.items())]


def prediction_runs(prediction: dict) -> list[Lane]:
    """The lanes of a prediction as ``klane infer`` writes them: one per connected run of a lane id (8-connected
    cells, split at a skipped grid row), its points one per grid row (the centre of the run's cells there) ordered
    along the lane (x ascending), scored with the mean conf over the run's cells."""
    conf, ids = _conf_and_ids(prediction)
    return _runs(ids, conf)


def label_runs(label) -> list[Lane]:
    """The lanes of a (144, 150) label or (144, 144) id grid by ``prediction_runs``' rule: one per connected run of
    a lane id, ordered along the lane (no score)."""
    return _runs(label, None)


def _runs(ids, conf) -> list[Lane]:
    lanes = []
    for k, rows, cols in grid_run_cells(ids):
        uniq, inverse = np.unique(rows, return_inverse=True)
        mean_col = np.bincount(inverse, weights=cols) / np.bincount(inverse)
        x, y = cell_center_xy(uniq[::-1], mean_col[::-1])
        xy = np.stack([np.atleast_1d(x), np.atleast_1d(y)], axis=1)
        lanes.append(Lane(k, xy, None if conf is None else float(conf[rows, cols].mean())))
    return lanes


def lanes_to_json(lanes: list[Lane], digits: int = 3) -> dict:
    """One frame in the polyline file form: {"lanes": [{"id", "points", "score"}, ...]} (score omitted when None)."""
    out = []
    for lane in lanes:
        item = {"id": int(lane.id), "points": np.round(np.asarray(lane.points, np.float64), digits).tolist()}
        if lane.score is not None:
            item["score"] = round(float(lane.score), 6)
        out.append(item)
    return {"lanes": out}


def _bad(where: str, what: str) -> InputError:
    return InputError(f"{where}: {what}")


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def lanes_from_json(data, where: str = "lanes") -> list[Lane]:
    """Lanes of one frame in the polyline file form; InputError naming ``where`` and the bad lane otherwise."""
    if not isinstance(data, dict) or not isinstance(data.get("lanes"), list):
        raise _bad(where, 'expected {"lanes": [{"id": k, "points": [[x, y], ...], "score": s}, ...]}')
    lanes = []
    for i, item in enumerate(data["lanes"]):
        at = f"lanes[{i}]"
        if not isinstance(item, dict):
            raise _bad(where, f"{at} is {type(item).__name__}, expected an object with id and points")
        k = item.get("id")
        if not isinstance(k, int) or isinstance(k, bool) or not 0 <= k < C.NUM_LANES:
            raise _bad(where, f"{at}.id = {k!r:.40}, expected a lane id 0..{C.NUM_LANES - 1}")
        pts = item.get("points")
        ok = (
            isinstance(pts, list)
            and 0 < len(pts) <= MAX_POINTS_PER_LANE
            and all(isinstance(p, list) and len(p) == 2 and _number(p[0]) and _number(p[1]) for p in pts)
        )
        if not ok:
            raise _bad(
                where,
                f"{at}.points must be a list of 1..{MAX_POINTS_PER_LANE} [x, y] pairs of finite numbers in metres",
            )
        score = item.get("score")
        if score is not None and not (_number(score) and 0 <= score <= 1):
            raise _bad(where, f"{at}.score = {score!r:.40}, expected a number in [0, 1] or no score")
        lanes.append(Lane(k, np.asarray(pts, dtype=np.float64), None if score is None else float(score)))
    return lanes


def _load_json(path: Path):
    if not path.is_file():
        raise FileNotFoundError(f"{path}: lane file not found")
    if path.stat().st_size > MAX_LANE_FILE_BYTES:
        raise _bad(str(path), f"larger than {MAX_LANE_FILE_BYTES >> 20} MiB, expected a lane file")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise _bad(str(path), f"not a JSON lane file ({exc})") from None


def read_lanes(path: str | os.PathLike) -> dict[str, list[Lane]] | list[Lane]:
    """Read a polyline file: one frame ({"lanes": ...}) -> its lanes; several ({"frames": {ts: {"lanes": ...}}})
    -> {ts: lanes}. InputError naming the file (and the frame) for anything else."""
    path = Path(path)
    data = _load_json(path)
    if isinstance(data, dict) and "frames" in data and "lanes" not in data:
        frames = data["frames"]
        if not isinstance(frames, dict):
            raise _bad(str(path), '"frames" must map frame names (<ts>) to {"lanes": [...]}')
        return {str(ts): lanes_from_json(v, f"{path}: frames[{ts!r}]") for ts, v in frames.items()}
    return lanes_from_json(data, str(path))


def write_lanes(
    path: str | os.PathLike, lanes: list[Lane] | dict[str, list[Lane]], overwrite: bool = True, **extra
) -> Path:
    """Write one frame's lanes (a list) or several frames' ({ts: lanes}) in the polyline file form, atomically.
    ``extra`` keys (e.g. model="heuristic") are written beside "lanes" / "frames"."""
    head = {"format": LANES_FORMAT, "version": LANES_FORMAT_VERSION, "units": "m", **extra}
    if isinstance(lanes, dict):
        data = {**head, "frames": {str(ts): lanes_to_json(v) for ts, v in lanes.items()}}
    else:
        data = {**head, **lanes_to_json(lanes)}
    return atomic_write_text(path, json.dumps(data, indent=1) + "\n", overwrite=overwrite)
