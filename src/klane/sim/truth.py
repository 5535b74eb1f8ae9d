"""Ground truth of a frame: lane polylines by K-Lane id, conditions, and ray-measured occlusion."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from klane.constants import ROI_X, ROI_Y
from klane.sim import raycast as R
from klane.sim.road import NONE
from klane.sim.scene import FrameScene
from klane.sim.sensor import SensorModel

LIGHTCURVE_MAX_RADIUS_M = 1000.0  # a radius above this counts as straight
CURVE_RADIUS_M = 160.0  # below: sharp "curve"; between: "lightcurve"
OCCLUDED_STRETCH_M = 4.0  # a line is occluded when at least this much of it (in the ROI) is shadowed
LOOK_BEHIND_M, LOOK_AHEAD_M = 6.0, 70.0
SAMPLE_M = 0.5


@dataclass
class LaneTruth:
    polylines: dict[int, np.ndarray]  # id -> (N, 2) x, y metres in the sensor frame (ROI-clipped runs)
    boundary: dict[int, int]  # id -> index into road.lines
    occluded: dict[int, float]  # id -> shadowed length inside the ROI (metres)
    occluded_samples: dict[int, np.ndarray]  # id -> (K, 2) shadowed sample points (x, y)
    radius_m: float  # smallest radius of the ego lane inside the ROI
    merging: bool

    @property
    def occ_count(self) -> int:
        return sum(1 for v in self.occluded.values() if v >= OCCLUDED_STRETCH_M)

    def conditions(self, urban: bool, night: bool) -> tuple[str, ...]:
        words = ["night" if night else "daylight", "urban" if urban else "highway"]
        if self.radius_m < CURVE_RADIUS_M:
            words.append("curve")
        elif self.radius_m < LIGHTCURVE_MAX_RADIUS_M:
            words.append("lightcurve")
        if self.merging:
            words.append("merging")
        words.append(f"occ{min(self.occ_count, 6)}")
        return tuple(words)


def _in_roi(xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
    return (
        (xy[:, 0] >= ROI_X[0] - margin)
        & (xy[:, 0] <= ROI_X[1] + margin)
        & (xy[:, 1] >= ROI_Y[0] - margin)
        & (xy[:, 1] <= ROI_Y[1] + margin)
    )


def lane_ids(scene: FrameScene) -> dict[int, int]:
    """K-Lane id of each boundary index: 2 = ego lane's left line, 3 = its right line, then outwards."""
    ego = scene.world.ego_lane
    out = {}
    for k in range(len(scene.world.road.lines)):
        lid = 2 - (k - (ego + 1)) if k > ego else 3 + (ego - k)
        if 0 <= lid <= 5:
            out[k] = lid
    return out


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    idx = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return list(zip(idx[::2], idx[1::2]))


def lane_truth(scene: FrameScene, sensor: SensorModel) -> LaneTruth:
    """Labelled lines of the frame, the smallest radius and merges in the ROI, and ray-measured occlusion."""
    road = scene.world.road
    s = np.arange(scene.ego_s - LOOK_BEHIND_M, scene.ego_s + LOOK_AHEAD_M, SAMPLE_M)
    s = s[(s >= 0) & (s <= road.length_m)]
    idx = road.index(s)
    polylines, boundary = {}, {}
    for k, lid in lane_ids(scene).items():
        line = road.lines[k]
        if not line.labelled:
            continue
        exists = line.kind[idx] != NONE
        pos, _ = road.pose(s, np.interp(s, road.s, line.offset))
        xy = scene.to_local(pos)
        inside = _in_roi(xy, margin=1.0) & exists
        if inside.sum() < 2:
            continue
        # The longest run inside the ROI (a line that leaves and re-enters would be drawn as a chord).
        a, b = max(_runs(inside), key=lambda r: r[1] - r[0])
        if b - a < 2:
            continue
        polylines[lid] = xy[a:b]
        boundary[lid] = k

    # Smallest radius along the ego lane where it is inside the ROI.
    centre = scene.to_local(road.pose(s, road.lane_centre(scene.world.ego_lane, s))[0])
    in_roi = _in_roi(centre)
    kmax = np.abs(road.kappa[idx[in_roi]]).max() if in_roi.any() else 0.0
    radius = 1.0 / kmax if kmax > 1e-9 else np.inf

    # Merging: a taper whose converging line passes through the ROI.
    merging = False
    for t0, t1 in road.tapers:
        st = np.arange(t0, t1, SAMPLE_M)
        if len(st) == 0:
            continue
        for line in road.lines:
            pts = scene.to_local(road.pose(st, np.interp(st, road.s, line.offset))[0])
            if _in_roi(pts).any() and (line.kind[road.index(st)] != NONE).any():
                merging = True
                break

    occluded, occ_samples = _occlusion(scene, sensor, polylines)
    return LaneTruth(polylines, boundary, occluded, occ_samples, float(radius), merging)


def _occlusion(scene: FrameScene, sensor: SensorModel, polylines: dict[int, np.ndarray]):
    """Shadowed length of each line inside the ROI, measured by casting rays at points along the line.

    A sample point counts as shadowed when the ray from the sensor towards it (the same ray caster as the
    scan) stops at an object clearly before reaching it. Points nearer than the lowest beam's ground
    distance are skipped: the road is invisible there whatever blocks it.
    """
    min_elev = np.deg2rad(min(sensor.elevations_deg))
    near_limit = scene.height_m / np.tan(-min_elev) if min_elev < 0 else np.inf
    occluded, samples = {}, {}
    ids, pts = [], []
    for lid, xy in polylines.items():
        seg = np.diff(xy, axis=0)
        seg_len = np.hypot(seg[:, 0], seg[:, 1])
        n_sub = np.maximum(np.ceil(seg_len / 0.25).astype(int), 1)
        fine = np.concatenate([xy[i] + np.outer(np.arange(n) / n, seg[i]) for i, n in enumerate(n_sub)] + [xy[-1:]])
        fine = fine[_in_roi(fine) & (np.hypot(fine[:, 0], fine[:, 1]) > near_limit)]
        ids.append(np.full(len(fine), lid))
        pts.append(fine)
        occluded[lid] = 0.0
        samples[lid] = np.zeros((0, 2))
    if not pts:
        return occluded, samples
    ids, pts = np.concatenate(ids), np.concatenate(pts)
    if len(pts) == 0:
        return occluded, samples
    s, d = scene.road_coords(pts)
    z = scene.ground_z(s, d)
    target = np.concatenate([pts, z[:, None]], axis=1)
    dist = np.linalg.norm(target, axis=1)
    dirs = target / dist[:, None]
    hits = R.cast(scene, np.zeros(3), dirs, ground=False, max_range_m=sensor.max_range_m)
    shadow = (hits.kind != R.NONE) & (hits.t < dist - 0.3)
    for lid in occluded:
        m = (ids == lid) & shadow
        occluded[lid] = 0.25 * float(m.sum())
        samples[lid] = pts[m]
    return occluded, samples
