"""Ego motion in the app: the sequence's poses (klane.io.poses), the transform between two frames, and the
accumulated BEV (the labelling view of a frame's neighbours registered into it by the ego motion, so that far
paint, a few isolated returns per frame, shows as lines)."""

from __future__ import annotations

import itertools
import os
import weakref

import numpy as np

from klane.app import reading
from klane.app.palette import BEV_STYLES, recolour_bev
from klane.app.panel import png_bytes
from klane.app.safety import AppError, check_inside
from klane.app.state import AppState, Lru
from klane.constants import LABELLING_Z_RANGE, ROI_X, ROI_Y, VIEW_GREEN_MIN
from klane.errors import InputError
from klane.geometry.bev import render_bev_image
from klane.io.poses import poses_path, read_poses, relative_pose

MAX_SPAN = 10  # frames before and after


def sequence_poses(state: AppState, seq: str):
    """The poses of ``seq`` (klane.io.poses.Poses) or None without a sidecar; 422 on a bad one (its line)."""
    path = check_inside(state.root_real, poses_path(state.root, seq), state.root)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    key = ("poses", str(path), st.st_size, st.st_mtime_ns)
    poses = state.desc_cache.get(key)
    if poses is None:
        try:
            poses = read_poses(path)
        except InputError as exc:
            raise AppError(422, str(exc)) from None
        state.desc_cache.put(key, poses)
    return poses


def _pose(state: AppState, rec):
    poses = sequence_poses(state, rec.seq) if rec.seq else None
    if poses is None:
        raise AppError(404, f"{rec.seq or rec.ts}: no ego motion ({state.rel(poses_path(state.root, rec.seq))})")
    if rec.ts not in poses:
        raise AppError(404, f"frame {rec.ts}: no pose in {state.rel(poses_path(state.root, rec.seq))}")
    return poses, poses[rec.ts]


def transform(state: AppState, rec, src) -> np.ndarray:
    """(3, 3): points of frame ``src`` in frame ``rec``'s lidar coordinates (both of one sequence)."""
    if src.seq != rec.seq:
        raise AppError(400, f"frames {src.ts} ({src.seq}) and {rec.ts} ({rec.seq}) are not of one sequence")
    poses, pose = _pose(state, rec)
    if src.ts not in poses:
        raise AppError(404, f"frame {src.ts}: no pose in {state.rel(poses_path(state.root, rec.seq))}")
    return relative_pose(pose, poses[src.ts])


def neighbours(state: AppState, rec, span: int) -> list:
    """Up to ``span`` frames of ``rec``'s sequence before it and after it (time order) that have a point cloud
    and a pose, then ``rec`` itself last."""
    poses, _ = _pose(state, rec)
    seq = sorted((r for r in state.frames if r.seq == rec.seq and r.has("pc") and r.ts in poses), key=lambda r: r.ts)
    pos = next(i for i, r in enumerate(seq) if r.ts == rec.ts) if rec.has("pc") else None
    if pos is None:
        raise AppError(404, f"frame {rec.ts}: no point cloud to accumulate")
    return seq[max(pos - span, 0) : pos] + seq[pos + 1 : pos + 1 + span] + [rec]


_NEAR = weakref.WeakKeyDictionary()  # AppState -> Lru of the frames' points that can land in a neighbour's view
NEAR_FRAMES = 24  # the frames of a +-8 span and the next frame's, about 1 MB each
NEAR_MARGIN_M = 25.0  # how far outside the view a point may lie and still be moved into a neighbour's


def _near_points(state: AppState, rec) -> tuple[np.ndarray, ...]:
    """x, y, z, intensity (float64) of the frame's returns within the labelling heights and 25 m of its view:
    what registering it into a neighbour can use, cached apart from the app's few whole clouds."""
    cache = _NEAR.get(state)
    if cache is None:
        cache = _NEAR[state] = Lru(NEAR_FRAMES)
    key = reading._stat_key(state.frame_file(rec, "pc"))
    got = cache.get(key)
    if got is None:
        pts = reading.cloud(state, rec)
        x, y, z, i = (np.asarray(pts[k], dtype=np.float64) for k in ("x", "y", "z", "intensity"))
        keep = (x != 0) | (y != 0) | (z != 0)
        keep &= (z >= LABELLING_Z_RANGE[0]) & (z <= LABELLING_Z_RANGE[1])
        keep &= (x > ROI_X[0] - NEAR_MARGIN_M) & (x < ROI_X[1] + NEAR_MARGIN_M) & (np.abs(y) < ROI_Y[1] + NEAR_MARGIN_M)
        got = (x[keep], y[keep], z[keep], i[keep])
        cache.put(key, got)
    return got


def accumulated_png(state: AppState, rec, span: int, style: str = "tool") -> tuple[bytes, int]:
    """The labelling view of ``rec`` and its ``span`` neighbours each side registered into ``rec`` (PNG) and the
    number of frames drawn."""
    if style not in BEV_STYLES:
        raise AppError(400, f"style {style!r}; choose from {', '.join(BEV_STYLES)}")
    if not 0 <= span <= MAX_SPAN:
        raise AppError(400, f"n={span}: expected 0 to {MAX_SPAN} frames each side")
    recs = neighbours(state, rec, span)
    poses, pose = _pose(state, rec)
    sidecar = reading._stat_key(poses_path(state.root, rec.seq))
    key = ("accum", rec.ts, span, style, sidecar, *(reading._stat_key(state.frame_file(r, "pc")) for r in recs))
    png = state.bev_cache.get(key)
    if png is None:
        parts = {k: [] for k in ("x", "y", "z", "intensity")}
        for r in recs:
            x, y, z, i = _near_points(state, r)
            m = relative_pose(pose, poses[r.ts])
            parts["x"].append(m[0, 0] * x + m[0, 1] * y + m[0, 2])
            parts["y"].append(m[1, 0] * x + m[1, 1] * y + m[1, 2])
            parts["z"].append(z)
            parts["intensity"].append(i)
        merged = {k: np.concatenate(v) for k, v in parts.items()}
        rgb = render_bev_image(merged)
        png = png_bytes(recolour_bev(rgb) if style == "grey" else rgb)
        state.bev_cache.put(key, png)
        shown = {r.ts for r in recs}  # the frames a step either way adds, read while the labeller looks
        state.prefetch(_near_points, [r for r in neighbours(state, rec, span + 1) if r.ts not in shown])
    return png, len(recs)


# -- motion-aware propagation ----------------------------------------------------------------------------------
EDGE_M = 1.0  # a lane end this close to the view's near or far edge ran out of the view, not out of the road
DRIFT_M = 0.12  # a propagated lane whose paint sits farther off than this (3/4 of a label cell) is named
PAINT_BAND_M = 0.6  # paint points within this of a lane count as its paint
MIN_PAINT = 8


def _extend(pts: np.ndarray, edge_x: float, at_end: bool) -> np.ndarray:
    """The polyline with its last (``at_end``) or first point moved along its end segment to x = ``edge_x``: the
    same line, no vertex added (a vertex left a metre short of the edge would be a second one to drag when the
    labeller moves the lane's end)."""
    a, b = (pts[-2], pts[-1]) if at_end else (pts[1], pts[0])
    d = b - a
    if abs(d[0]) < 1e-9 or (edge_x - b[0]) * d[0] <= 0:  # the end segment does not run towards the edge
        return pts
    far = b + d * (edge_x - b[0]) / d[0]
    return np.vstack([pts[:-1], far]) if at_end else np.vstack([far, pts[1:]])


def _clip_x(pts: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """The longest run of the polyline inside lo <= x <= hi (by its length, so also with the columns swapped to cut
    at the view's sides), cut where it crosses the bounds."""
    runs, run = [], []
    for a, b in itertools.pairwise(pts):
        t0, t1 = 0.0, 1.0
        dx = b[0] - a[0]
        for bound, inside_above in ((lo, True), (hi, False)):
            if dx == 0:
                if (a[0] < bound) if inside_above else (a[0] > bound):
                    t0, t1 = 1.0, 0.0
                continue
            t = (bound - a[0]) / dx
            entering = (dx > 0) if inside_above else (dx < 0)
            t0, t1 = (max(t0, t), t1) if entering else (t0, min(t1, t))
        if t0 > t1:
            if run:
                runs.append(run)
            run = []
            continue
        p, q = a + (b - a) * t0, a + (b - a) * t1
        if not run:
            run = [p]
        elif np.abs(run[-1] - p).max() > 1e-9:
            runs.append(run)
            run = [p]
        run.append(q)
        if t1 < 1.0:
            runs.append(run)
            run = []
    if run:
        runs.append(run)
    best = max(runs, key=lambda r: float(np.hypot(*np.diff(np.asarray(r), axis=0).T).sum()), default=[])
    return np.asarray(best, dtype=np.float64).reshape(-1, 2)


def carry_lanes(state: AppState, rec, src, polylines: dict) -> tuple[dict, dict | None]:
    """The lanes of labelled frame ``src`` moved into frame ``rec`` by the ego motion between them, so they keep
    their place on the road: a lane end that ran out of ``src``'s view (within 1 m of its near or far edge) is
    carried on along its end segment to the same edge of ``rec``'s view, a lane end inside the view moves with the
    road, and what falls outside 0-46.08 m or beyond the view's sides (a bend) is cut. Without ego motion (no
    sidecar, or a frame without a pose) the lanes come as they are; returns (lanes, {"source": where the poses came
    from} or None)."""
    poses = sequence_poses(state, rec.seq) if rec.seq else None
    if poses is None or rec.ts not in poses or src.ts not in poses or src.seq != rec.seq:
        return polylines, None
    m = relative_pose(poses[rec.ts], poses[src.ts])
    lo, hi = ROI_X[0], ROI_X[1] - 1e-3
    out = {}
    for k, pts in polylines.items():
        pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        if len(pts) < 2:
            continue
        moved = pts @ m[:2, :2].T + m[:2, 2]
        for at_end in (False, True):
            x = pts[-1 if at_end else 0, 0]
            if x >= ROI_X[1] - EDGE_M:
                moved = _extend(moved, hi, at_end)
            elif x <= ROI_X[0] + EDGE_M:
                moved = _extend(moved, lo, at_end)
        moved = _clip_x(moved, lo, hi)
        moved = _clip_x(moved[:, ::-1], ROI_Y[0] + 1e-3, ROI_Y[1] - 1e-3)[:, ::-1]  # and at the sides (a bend)
        if len(moved) >= 2 and abs(moved[-1, 0] - moved[0, 0]) > 0.05:
            out[k] = np.round(moved, 4).tolist()
    return out, {"source": poses.source, "matrix": m.round(9).tolist()}


def paint_offsets(state: AppState, rec, polylines: dict) -> dict[str, float]:
    """Per lane, how far (metres, + left) the frame's paint points (intensity >= 30, the green discs of the
    labelling view) within 0.6 m of it sit off it, median over at least 8 of them; lanes without paint left out."""
    if not rec.has("pc"):
        return {}
    pts = reading.cloud(state, rec)
    x, y, z, i = (np.asarray(pts[k], dtype=np.float64) for k in ("x", "y", "z", "intensity"))
    keep = (i >= VIEW_GREEN_MIN) & (z >= LABELLING_Z_RANGE[0]) & (z <= LABELLING_Z_RANGE[1])
    keep &= (x > ROI_X[0]) & (x < ROI_X[1]) & (np.abs(y) < ROI_Y[1])
    x, y = x[keep], y[keep]
    out = {}
    for k, lane in polylines.items():
        lane = np.asarray(lane, dtype=np.float64).reshape(-1, 2)
        if len(lane) < 2:
            continue
        lane = lane[np.argsort(lane[:, 0], kind="stable")]
        inside = (x >= lane[0, 0]) & (x <= lane[-1, 0])
        dy = y[inside] - np.interp(x[inside], lane[:, 0], lane[:, 1])
        dy = dy[np.abs(dy) <= PAINT_BAND_M]
        if len(dy) >= MIN_PAINT:
            out[k] = round(float(np.median(dy)), 3)
    return out


def drift_of(state: AppState, rec, polylines: dict) -> dict[str, float]:
    """The lanes whose paint sits more than 12 cm off them (lane id -> offset m, + left)."""
    return {k: v for k, v in paint_offsets(state, rec, polylines).items() if abs(v) > DRIFT_M}
