"""A small drive for the ego-motion tests: one sequence of frames of a car drifting sideways on a straight road
with four painted lines, each frame's cloud the world seen from that frame's pose, and the poses as the
sequence's ego-motion sidecar (klane.io.poses). As a lidar's rings do, a frame hits the paint only at a few
ranges that move with the car (RINGS_M), so one frame shows each line as a few short marks."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

import klane.io
import klane.labels
from klane.io.poses import poses_path, write_poses
from tests.app.tree import CALIB

SEQ = "seq_1"
LINES_Y = (5.25, 1.75, -1.75, -5.25)  # world y of the painted lines
RINGS_M = np.array([6.0, 10.0, 15.0, 21.0, 28.0, 36.0, 44.0])  # where a frame's rings cross the paint
RING_HALF_M = 0.2


def pose(k: int) -> tuple[float, float, float]:
    """Frame k: 1.5 m forward a frame, drifting 0.3 m left a frame, heading 1 degree left."""
    return (1.5 * k, 0.3 * k, math.radians(1.0))


def ts_of(k: int) -> str:
    return f"{10 + k:06d}000000000"


def world_points(rng: np.random.Generator) -> dict[str, np.ndarray]:
    xs, ys, inten = [rng.uniform(-20, 80, 8000)], [rng.uniform(-12, 12, 8000)], [rng.uniform(0, 8, 8000)]
    for y in LINES_Y:
        x = np.arange(-20.0, 80.0, 0.05)
        xs.append(x)
        ys.append(np.full_like(x, y))
        inten.append(np.full_like(x, 60.0))
    return {"x": np.concatenate(xs), "y": np.concatenate(ys), "intensity": np.concatenate(inten)}


def to_frame(world: dict, p: tuple[float, float, float]) -> dict[str, np.ndarray]:
    c, s = math.cos(p[2]), math.sin(p[2])
    dx, dy = world["x"] - p[0], world["y"] - p[1]
    x, y = c * dx + s * dy, -s * dx + c * dy
    paint = world["intensity"] > 30
    on_ring = np.abs(x[:, None] - RINGS_M[None, :]).min(axis=1) <= RING_HALF_M
    keep = (x > 0.5) & (x < 46) & (np.abs(y) < 11.5) & (on_ring | ~paint)
    n = int(keep.sum())
    return {
        "x": x[keep],
        "y": y[keep],
        "z": np.full(n, -1.5),
        "intensity": world["intensity"][keep],
        "reflectivity": np.zeros(n, np.uint16),
    }


def lanes_in_frame(p: tuple[float, float, float]) -> dict[int, np.ndarray]:
    """The painted lines (lane ids 1-4) as frame p sees them, 2 to 44 m ahead."""
    c, s = math.cos(p[2]), math.sin(p[2])
    out = {}
    for k, y in enumerate(LINES_Y, start=1):
        wx = np.linspace(p[0] - 5, p[0] + 60, 14)
        dx, dy = wx - p[0], y - p[1]
        x, yy = c * dx + s * dy, -s * dx + c * dy
        out[k] = np.stack([x, yy], axis=1)
    return out


def build_drive(root: Path, frames: int = 5, poses: bool = True, labelled: tuple[int, ...] = ()) -> Path:
    rng = np.random.default_rng(0)
    world = world_points(rng)
    (root / "train" / SEQ).mkdir(parents=True, exist_ok=True)
    (root / "test").mkdir(exist_ok=True)
    klane.io.write_description(root / "train" / SEQ / "description.txt", ["highway", "daylight"])
    klane.io.write_calib(root / "train" / SEQ / "calib_seq.txt", CALIB, backup=False)
    for k in range(frames):
        paths = klane.io.frame_paths(root, SEQ, ts_of(k), "train")
        klane.io.write_pcd(paths["pc"], to_frame(world, pose(k)))
        if k in labelled:
            lanes = lanes_in_frame(pose(k))
            klane.io.write_label(paths["label"], klane.labels.rasterize_polylines(lanes))
            klane.io.write_bev_image_label(paths["bev_image_label"], klane.labels.render_label_image(lanes))
    (root / "description_frames_test.txt").write_text("")
    if poses:
        write_poses(poses_path(root, SEQ), {ts_of(k): pose(k) for k in range(frames)}, "sim")
    return root
