"""Lanes, frames and camera calibration for viewers: what ``klane export-bag --lanes`` adds to a bag.

- ``LaneSource``: the lanes of each frame, from the tree's labels (``klane.io.lanes.label_runs``) or from a
  prediction folder (``<ts>.npz`` -> ``prediction_runs``, or ``<ts>.json`` polylines as ``klane infer`` writes
  them), named for the marker namespace ("labels" or the folder's name).
- ``lane_heights(cloud_xyz, xy)``: the road's height under each lane point, a local fit of the cloud's road points
  (interpolated along the lane where the cloud has none), klane.constants.ROAD_Z_M for a lane with none at all.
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
FIT_CELL_M = 1.0  # the local fit: the road points in the 3 x 3 cells of this size around a lane point
PLANE_TOLERANCE_M = 0.08  # road points: within this of a robust plane through the band (not a car's low edge)
MIN_ROAD_POINTS = 10  # fewer in the 3 x 3 m around a point: no fit there (a kerb, a stray return)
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
                if self.folder.resolve() not in path.resolve().parents:
                    raise InputError(f"{path}: a link out of the prediction folder; copy the file in instead")
                return path
        return None

    def check(self, frames) -> None:
        if self.folder is None:
            return
        missing = [f.ts for f in frames if self._path(f.ts) is None]
        if missing:
            shown = ", ".join(missing[:10]) + (f", ... ({len(missing) - 10} more)" if len(missing) > 10 else "")
            raise InputError(
                f"--lanes {self.spec}: {len(missing)} of {len(frames)} frames have no prediction "
                f"<ts>.npz or <ts>.json: {shown}"
            )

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
    """z (metres, lidar frame) of the road under each (x, y) of one lane's ``xy`` (N, 2), ordered along the lane.

    Road points: within ROAD_BAND_M of ROAD_Z_M and within PLANE_TOLERANCE_M of a plane fitted robustly through
    those around the lane (which leaves out the low edges of cars and kerbs). Where the cloud has at least
    MIN_ROAD_POINTS of them in the 3 x 3
    FIT_CELL_M cells around a point, their median height; between such points (the lidar's blind zone near the car,
    the gaps between far scan rings) interpolated along the lane; ROAD_Z_M for a lane with no road points at all.
    """
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    z = np.full(len(xy), C.ROAD_Z_M)
    pts = np.asarray(cloud_xyz, dtype=np.float64).reshape(-1, 3)
    if len(xy) == 0 or len(pts) == 0:
        return z
    lo = xy.min(axis=0) - 2 * FIT_CELL_M
    hi = xy.max(axis=0) + 2 * FIT_CELL_M
    keep = (np.abs(pts[:, 2] - C.ROAD_Z_M) <= ROAD_BAND_M) & np.all((pts[:, :2] >= lo) & (pts[:, :2] <= hi), axis=1)
    pts = _near_road_plane(pts[keep])
    if len(pts) == 0:
        return z
    shape = np.floor((hi - lo) / FIT_CELL_M).astype(np.int64) + 1
    cell = np.floor((pts[:, :2] - lo) / FIT_CELL_M).astype(np.int64)
    flat = cell[:, 0] * shape[1] + cell[:, 1]
    order = np.argsort(flat, kind="stable")
    flat, heights = flat[order], pts[order, 2]
    at = np.floor((xy - lo) / FIT_CELL_M).astype(np.int64)  # at least one cell from the edges
    fit = np.full(len(xy), np.nan)
    for i, (r, c) in enumerate(at):
        # the 3 x 3 cells around the point: three runs of consecutive cell numbers, one per cell row
        starts = (r + np.arange(-1, 2)) * shape[1] + c - 1
        lo_i, hi_i = np.searchsorted(flat, starts), np.searchsorted(flat, starts + 3)
        near = np.concatenate([heights[a:b] for a, b in zip(lo_i, hi_i)])
        if len(near) >= MIN_ROAD_POINTS:
            fit[i] = np.median(near)
    ok = np.isfinite(fit)
    if not ok.any():
        return z
    index = np.arange(len(xy))
    return np.interp(index, index[ok], fit[ok])  # np.interp holds the end values past the last fit


def _near_road_plane(pts: np.ndarray) -> np.ndarray:
    """The points within PLANE_TOLERANCE_M of z = a + b x + c y fitted to them, refitted on the inliers."""
    keep = np.ones(len(pts), bool)
    for tolerance in (2 * PLANE_TOLERANCE_M, PLANE_TOLERANCE_M, PLANE_TOLERANCE_M):
        if keep.sum() < MIN_ROAD_POINTS:
            return pts[keep]
        design = np.column_stack([np.ones(len(pts)), pts[:, 0], pts[:, 1]])
        coef, *_ = np.linalg.lstsq(design[keep], pts[keep, 2], rcond=None)
        keep = np.abs(design @ coef - pts[:, 2]) <= tolerance
    return pts[keep]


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
