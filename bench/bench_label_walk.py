"""How many labels klane's former rounded-DDA rasterisation gave differently from the published labelling tool's.

    python bench/bench_label_walk.py [--frames 200] [--seed 0]

Random frames of 2 to 6 well separated lanes (3.5 m apart, gently curved, a vertex every 3 to 10 m as a labeller
clicks them, every vertex inside the image). Each frame is rasterised twice: the former klane rule (metre-clipped segments, a DDA walk rounding
halves up, each lane counted alone, existence from the grid) and the tool's (klane.labels.rasterize_polylines:
cv2.line LINE_8 and the tool's counting). Prints the share of segments whose pixels differ, of frames whose label
differs, of lanes and of lane rows whose cells or existence differ.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from klane import constants as C
from klane.geometry import labels as L
from klane.geometry.raster import line_pixels


def dda_walk(r0, c0, r1, c1) -> np.ndarray:
    """The former klane walk: n = max(|dr|, |dc|) steps, each coordinate rounded half up."""
    n = max(abs(r1 - r0), abs(c1 - c0))
    t = np.arange(n + 1) / max(n, 1)
    return np.stack([np.floor(r0 + t * (r1 - r0) + 0.5), np.floor(c0 + t * (c1 - c0) + 0.5)], axis=1).astype(int)


def old_pixels(xy: np.ndarray) -> np.ndarray:
    """The former polyline pixels: segments clipped in metres to the ROI (Liang-Barsky), then the DDA walk."""
    eps = 1e-9
    lo = np.array([C.ROI_X[0] + eps, C.ROI_Y[0] + eps])
    hi = np.array([C.ROI_X[1] - eps, C.ROI_Y[1] - eps])
    out = []
    for a, b in itertools.pairwise(xy):
        d, t0, t1 = b - a, 0.0, 1.0
        for axis in range(2):
            for p, q in ((-d[axis], a[axis] - lo[axis]), (d[axis], hi[axis] - a[axis])):
                if p == 0:
                    if q < 0:
                        t0, t1 = 1.0, 0.0
                elif p < 0:
                    t0 = max(t0, q / p)
                else:
                    t1 = min(t1, q / p)
        if t0 > t1:
            continue
        (r0, c0), (r1, c1) = (L.xy_to_image_pixel(*(a + t * d)) for t in (t0, t1))
        out.append(dda_walk(r0, c0, r1, c1))
    px = np.concatenate(out) if out else np.zeros((0, 2), int)
    return np.unique(np.clip(px, 0, [C.LABEL_IMAGE_ROWS - 1, C.LABEL_IMAGE_COLS - 1]), axis=0)


def old_label(lanes: dict[int, np.ndarray], pixels=old_pixels) -> np.ndarray:
    grid = np.full((144, 144), 255, np.uint8)
    for k in sorted(lanes):
        px = pixels(lanes[k])
        counts = np.zeros((144, 144), int)
        np.add.at(counts, (px[:, 0] // 8, px[:, 1] // 4), 1)
        rows = np.flatnonzero(counts.any(axis=1))
        grid[rows, counts[rows].argmax(axis=1)] = k
    return L.label_from_grid(grid)


def random_frame(rng) -> dict[int, np.ndarray]:
    count = int(rng.integers(2, 7))
    first = int(rng.integers(0, 7 - count))
    bend, tilt = rng.normal(0, 0.002), rng.normal(0, 0.02)
    lanes = {}
    for k in range(first, first + count):
        x = [rng.uniform(0.05, 1.0)]
        while x[-1] < 46.0:
            x.append(x[-1] + rng.uniform(3.0, 10.0))
        x = np.minimum(np.array(x), rng.uniform(45.1, 46.05))
        y = (2.5 - k) * 3.5 + tilt * x + bend * x**2 + rng.normal(0, 0.03, len(x))
        lanes[k] = np.stack([x, np.clip(y, -11.5, 11.5)], axis=1)  # clicks: every vertex inside the image
    return lanes


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    segments = seg_diff = frames_diff = walk_diff = rows = rows_diff = lanes_total = lanes_diff = 0
    for _ in range(args.frames):
        lanes = random_frame(rng)
        for xy in lanes.values():  # the two walks on the same in-image end pixels
            r, c = L.xy_to_image_pixel(xy[:, 0], xy[:, 1])
            for i in range(len(xy) - 1):
                if not (0 <= min(r[i], r[i + 1]) and max(r[i], r[i + 1]) < 1152 and 0 <= min(c[i], c[i + 1])):
                    continue
                if max(c[i], c[i + 1]) >= 576:
                    continue
                _, bx, by = line_pixels([c[i + 1]], [r[i + 1]], [c[i]], [r[i]], 576, 1152)
                new = set(zip(by.tolist(), bx.tolist()))
                old = set(map(tuple, dda_walk(r[i], c[i], r[i + 1], c[i + 1]).tolist()))
                segments += 1
                seg_diff += new != old
        a, b = old_label(lanes), L.rasterize_polylines(lanes)
        frames_diff += not np.array_equal(a, b)
        walk_diff += not np.array_equal(a, old_label(lanes, L.polyline_pixels))  # the former counting, new walk
        for k in lanes:
            lanes_total += 1
            lanes_diff += not (
                np.array_equal(a[:, :144] == k, b[:, :144] == k) and (a[:, 144 + k] == b[:, 144 + k]).all()
            )
            for j in range(144):
                rows += 1
                rows_diff += not (np.array_equal(a[j, :144] == k, b[j, :144] == k) and a[j, 144 + k] == b[j, 144 + k])
    print(f"{args.frames} random frames, seed {args.seed}")
    print(
        f"segments whose pixels differ (DDA vs cv2.line): {seg_diff} of {segments} ({100 * seg_diff / segments:.1f} %)"
    )
    print(f"frames whose label differs: {frames_diff} of {args.frames} ({100 * frames_diff / args.frames:.1f} %)")
    print(f"  of which the walk alone changes: {walk_diff} ({100 * walk_diff / args.frames:.1f} %)")
    print(
        f"lanes whose cells or existence differ: {lanes_diff} of {lanes_total} ({100 * lanes_diff / lanes_total:.1f} %)"
    )
    print(f"lane rows whose cell or existence differs: {rows_diff} of {rows} ({100 * rows_diff / rows:.2f} %)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
