"""Lanes, frames and camera calibration for viewers: what ``klane export-bag --lanes`` adds to a bag.

- ``LaneSource``: the lanes of each frame, from the tree's labels (``klane.io.lanes.label_runs``) or from a
  prediction folder (``<ts>.npz`` -> ``prediction_runs``, or ``<ts>.json`` polylines as ``klane infer`` writes
  them), named for the marker namespace ("labels" or the folder's name).
- ``lane_heights(cloud_xyz, xy)``: the road's height under each lane point, a local fit of the cloud's road points,
  falling back to klane.constants.ROAD_Z_M where the cloud has none there.
- ``camera_pose(calib)``: the camera's optical frame (z forward, x right, y down, as CameraInfo means it) in the
  lidar frame, as a rotation and translation, and ``quaternion(R)`` for the transform message.
- ``camera_info_topic(image_topic)``: where CameraInfo goes beside an image topic (image_transport's rule).

No torch.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from klane import constants as C
from klane import io as kio
from klane.errors import InputError
from klane.geometry.camera import Calibration, camera_from_lidar
from klane.io.lanes import Lane, label_runs, prediction_runs, read_lanes
from klane.io.prediction import read_prediction

LABELS = "labels"
ROAD_BAND_M = 0.4  # road points: within this of ROAD_Z_M (the sensor's nominal road)
FIT_CELL_M = 1.0  # the local fit averages road points in the 3 x 3 cells of this size around a lane point
MIN_ROAD_POINTS = 3
# klane's camera frame keeps the lidar's axes (x forward, y left, z up); the optical frame a CameraInfo refers to
# has z forward, x right, y down. Columns: the optical axes in klane's camera frame.
OPTICAL_IN_CAMERA = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


class LaneSource:
    """The lanes of a tree's frames: ``LaneSource("labels")`` or ``LaneSource(PRED_DIR)``.

    ``lanes(frame)`` -> list of Lane for a klane.io.FrameRecord, or None where the frame has none (an unlabelled
    frame). ``check(frames)`` raises InputError naming the prediction folder when frames have no prediction file.
    """

    def __init__(self, spec: str | os.PathLike):
        self.spec = str(spec)
        if self.spec == LABELS:
            self.folder, self.name = None, LABELS
            return
        folder = Path(spec)
        if not folder.is_dir():
            what = "not a folder" if folder.exists() else "folder not found"
            raise InputError(f"--lanes {spec}: {what}; expected 'labels' or a prediction folder (<ts>.npz or .json)")
        self.folder = folder
        self.name = folder.resolve().name or "prediction"

    def _path(self, ts: str) -> Path | None:
        for ext in ("npz", "json"):
            path = self.folder / f"{ts}.{ext}"
            if path.is_file():
                return path
        return None

    def check(self, frames) -> None:
        if self.folder is None:
            return
        missing = [f.ts for f in frames if self._path(f.ts) is None]
        if missing:
            shown = ", ".join(missing[:10]) + (f", ... ({len(missing) - 10} more)" if len(missing) > 10 else "")
            raise InputError(f"--lanes {self.spec}: {len(missing)} of {len(frames)} frames have no prediction "
                             f"<ts>.npz or <ts>.json: {shown}")  # fmt: skip

    def lanes(self, frame) -> list[Lane] | None:
        if self.folder is None:
            if not frame.has("label"):
                return None
            return label_runs(kio.read_label(frame.paths["label"]))
        path = self._path(frame.ts)
        if path is None:
            return None
        if path.suffix == ".npz":
            return prediction_runs(read_prediction(path))
        lanes = read_lanes(path)
        if isinstance(lanes, dict):
            raise InputError(f'{path}: several frames; a <ts>.json holds one frame, {{"lanes": [...]}}')
        return lanes


def lane_heights(cloud_xyz: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """z (metres, lidar frame) of the road under each (x, y) of ``xy`` (N, 2): the mean height of the cloud's road
    points (within ROAD_BAND_M of ROAD_Z_M) in the 3 x 3 FIT_CELL_M cells around the point; ROAD_Z_M where fewer
    than MIN_ROAD_POINTS are there."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    z = np.full(len(xy), C.ROAD_Z_M)
    pts = np.asarray(cloud_xyz, dtype=np.float64).reshape(-1, 3)
    if len(xy) == 0 or len(pts) == 0:
        return z
    lo = xy.min(axis=0) - 2 * FIT_CELL_M
    hi = xy.max(axis=0) + 2 * FIT_CELL_M
    keep = (np.abs(pts[:, 2] - C.ROAD_Z_M) <= ROAD_BAND_M) & np.all((pts[:, :2] >= lo) & (pts[:, :2] <= hi), axis=1)
    pts = pts[keep]
    if len(pts) == 0:
        return z
    shape = np.floor((hi - lo) / FIT_CELL_M).astype(np.int64) + 1
    cell = np.floor((pts[:, :2] - lo) / FIT_CELL_M).astype(np.int64)
    flat = cell[:, 0] * shape[1] + cell[:, 1]
    count = np.bincount(flat, minlength=shape[0] * shape[1]).reshape(shape).astype(np.float64)
    total = np.bincount(flat, weights=pts[:, 2], minlength=shape[0] * shape[1]).reshape(shape)
    # 3 x 3 neighbourhood sums (cells of the lane's own points are at least one cell from the edges)
    pad_n, pad_t = np.pad(count, 1), np.pad(total, 1)
    n3 = sum(pad_n[1 + i : 1 + i + shape[0], 1 + j : 1 + j + shape[1]] for i in (-1, 0, 1) for j in (-1, 0, 1))
    t3 = sum(pad_t[1 + i : 1 + i + shape[0], 1 + j : 1 + j + shape[1]] for i in (-1, 0, 1) for j in (-1, 0, 1))
    at = np.floor((xy - lo) / FIT_CELL_M).astype(np.int64)
    n, t = n3[at[:, 0], at[:, 1]], t3[at[:, 0], at[:, 1]]
    ok = n >= MIN_ROAD_POINTS
    z[ok] = t[ok] / n[ok]
    return z


def camera_pose(calib: Calibration) -> tuple[np.ndarray, np.ndarray]:
    """(R, t): the camera's optical frame in the lidar frame, p_lidar = R @ p_optical + t (calib_seq.txt gives
    p_camera = Rc @ p_lidar + tc, klane.geometry.camera)."""
    m = camera_from_lidar(calib)
    rc, tc = m[:3, :3], m[:3, 3]
    return rc.T @ OPTICAL_IN_CAMERA, -rc.T @ tc


def quaternion(r: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (w >= 0)."""
    m = np.asarray(r, dtype=np.float64)
    trace = np.trace(m)
    if trace > 0:
        s = 2 * np.sqrt(1 + trace)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
    else:  # Shepperd: divide by the largest diagonal term's component
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2 * np.sqrt(max(1e-300, 1 + m[i, i] - m[j, j] - m[k, k]))
        q = [0.0, 0.0, 0.0, (m[k, j] - m[j, k]) / s]
        q[i], q[j], q[k] = s / 4, (m[j, i] + m[i, j]) / s, (m[k, i] + m[i, k]) / s
    q = np.array(q)
    q = q / np.linalg.norm(q) * (1 if q[3] >= 0 else -1)
    return tuple(float(v) for v in q)


def camera_info_topic(image_topic: str) -> str:
    """/ns/image_color/compressed -> /ns/camera_info (image_transport: the camera_info beside the image)."""
    parts = image_topic.rstrip("/").split("/")
    if parts[-1] == "compressed" and len(parts) > 2:
        parts = parts[:-1]
    return "/".join([*parts[:-1], "camera_info"]) or "/camera_info"


def lane_colour(lane_id: int) -> tuple[float, float, float]:
    """RGB in 0..1 of a lane id in the published visualisation's colours (klane.constants.LANE_COLOURS)."""
    return tuple(v / 255.0 for v in C.LANE_COLOURS[int(lane_id)])
