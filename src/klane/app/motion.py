"""Ego motion in the app: the sequence's poses (klane.io.poses), the transform between two frames, and the
accumulated BEV (the labelling view of a frame's neighbours registered into it by the ego motion, so that far
paint, a few isolated returns per frame, shows as lines)."""

from __future__ import annotations

import os

import numpy as np

from klane.app import reading
from klane.app.palette import BEV_STYLES, recolour_bev
from klane.app.panel import png_bytes
from klane.app.safety import AppError, check_inside
from klane.app.state import AppState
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
            pts = reading.cloud(state, r)
            x, y = (np.asarray(pts[k], dtype=np.float64) for k in ("x", "y"))
            returned = (x != 0) | (y != 0) | (np.asarray(pts["z"]) != 0)
            m = relative_pose(pose, poses[r.ts])
            xy = np.stack([x[returned], y[returned]], axis=1) @ m[:2, :2].T + m[:2, 2]
            parts["x"].append(xy[:, 0])
            parts["y"].append(xy[:, 1])
            parts["z"].append(np.asarray(pts["z"], dtype=np.float64)[returned])
            parts["intensity"].append(np.asarray(pts["intensity"], dtype=np.float64)[returned])
        merged = {k: np.concatenate(v) for k, v in parts.items()}
        rgb = render_bev_image(merged)
        png = png_bytes(recolour_bev(rgb) if style == "grey" else rgb)
        state.bev_cache.put(key, png)
    return png, len(recs)
