"""klane's restatement of OpenCV's drawing against OpenCV itself (opencv-python-headless, the dev extra).

The published labelling pipeline drew with ``cv2.line`` (labels, annotation/src/gui_qt/mainframe.py) and
``cv::circle`` (the labelling view, annotation/src/pc_pre_processor/src/pc_pre_processor.cpp); klane draws without
OpenCV (klane.geometry.raster). Here thousands of random segments, polylines, discs and clouds are drawn both
ways, pixel for pixel, and the labels counted cell for cell as the tool counts them.
"""

from __future__ import annotations

import itertools
import os

import numpy as np
import pytest

from klane import constants as C
from klane.geometry import labels as L
from klane.geometry.bev import render_bev_image
from klane.geometry.raster import clip_segments, disc_offsets, line_pixels
from klane.io.labels_check import validate_label_array

try:
    import cv2
except ImportError:  # the dev extra installs it; CI must not skip these silently
    if os.environ.get("CI"):
        raise
    pytest.skip("opencv-python-headless (the dev extra) is not installed", allow_module_level=True)

H, W = C.LABEL_IMAGE_ROWS, C.LABEL_IMAGE_COLS


def _cv_line_flat(img: np.ndarray, p1, p2) -> np.ndarray:
    """Sorted flat indices of the pixels cv2.line paints on the (cleared again) uint8 image ``img``."""
    cv2.line(img, (int(p1[0]), int(p1[1])), (int(p2[0]), int(p2[1])), 255, thickness=1)
    flat = np.flatnonzero(img)
    img.reshape(-1)[flat] = 0
    return flat


@pytest.mark.parametrize("seed", [0, 1])
def test_segments_on_a_small_image_pixel_for_pixel_clipping_included(seed):
    """4000 segments on a 37 x 23 image, ends from far outside to inside (clipLine, every direction, ties)."""
    rng = np.random.default_rng(seed)
    h, w = 37, 23
    ends = rng.integers(-40, 70, (4000, 4))
    ends[:500] = rng.integers(0, 23, (500, 4))  # inside: pure Bresenham
    ends[500:600, 2:] = ends[500:600, :2]  # single points
    seg, xs, ys = line_pixels(ends[:, 0], ends[:, 1], ends[:, 2], ends[:, 3], w, h)
    flat = ys * w + xs
    starts = np.searchsorted(seg, np.arange(len(ends) + 1))  # pixels come segment by segment
    img = np.zeros((h, w), np.uint8)
    bad = [
        tuple(int(v) for v in e)
        for i, e in enumerate(ends)
        if not np.array_equal(np.unique(flat[starts[i] : starts[i + 1]]), _cv_line_flat(img, e[:2], e[2:]))
    ]
    assert bad == []


def test_segments_at_full_size_and_the_walk_order():
    rng = np.random.default_rng(2)
    ends = np.concatenate([rng.integers(0, 576, (200, 2)), rng.integers(0, 1152, (200, 2))], axis=1)[:, [0, 2, 1, 3]]
    ends[:50] = [[-500, -900, 900, 2000]] * 50 + rng.integers(-3, 3, (50, 4))  # through the whole image
    seg, xs, ys = line_pixels(ends[:, 0], ends[:, 1], ends[:, 2], ends[:, 3], W, H)
    flat = ys * W + xs
    img = np.zeros((H, W), np.uint8)
    for i, e in enumerate(ends):
        assert np.array_equal(np.unique(flat[seg == i]), _cv_line_flat(img, e[:2], e[2:])), e
    # The walk runs left to right, one pixel per step of the longer axis, 8-connected.
    _, x, y = line_pixels([10], [3], [2], [7], W, H)
    assert x.tolist() == list(range(2, 11)) and np.abs(np.diff(y)).max() == 1
    # Halves round toward the first end: (0, 0) -> (2, 1) steps down at the far end, a rounded DDA at the middle.
    _, x, y = line_pixels([0], [0], [2], [1], W, H)
    assert list(zip(x.tolist(), y.tolist())) == [(0, 0), (1, 0), (2, 1)]


def test_clip_matches_opencv_cliplines():
    rng = np.random.default_rng(3)
    ends = rng.integers(-2000, 3000, (3000, 4))
    x1, y1, x2, y2, visible = clip_segments(ends[:, 0], ends[:, 1], ends[:, 2], ends[:, 3], W, H)
    for i, e in enumerate(ends):
        ok, a, b = cv2.clipLine((0, 0, W, H), (int(e[0]), int(e[1])), (int(e[2]), int(e[3])))
        assert bool(visible[i]) == ok
        if ok:
            assert (x1[i], y1[i], x2[i], y2[i]) == (*a, *b)


def _cv_label_image(polylines) -> np.ndarray:
    """The tool's drawing: cv2.line(img, new click, previous click) in the lane's BGR colour, lanes in id order."""
    img = np.zeros((H, W, 3), np.uint8)
    for k in sorted(polylines):
        r, c = L.xy_to_image_pixel(polylines[k][:, 0], polylines[k][:, 1])
        pts = list(zip(np.atleast_1d(c).tolist(), np.atleast_1d(r).tolist()))
        for p_old, p_new in itertools.pairwise(pts):
            cv2.line(img, p_new, p_old, C.TOOL_LANE_COLOURS_BGR[k], thickness=1)
    return img


def tool_counting(img: np.ndarray) -> np.ndarray:
    """The tool's "Finish" (mainframe.py): per lane, exact colour match, pixels per 8 x 4 cell, first argmax
    written in lane order 0..5 (a later lane overwrites), existence k where the lane has no pixel in the row."""
    label = np.full((144, 150), 255, np.uint8)
    code = (img[..., 0].astype(np.int32) << 16) | (img[..., 1].astype(np.int32) << 8) | img[..., 2]
    for k, (b, g, r) in enumerate(C.TOOL_LANE_COLOURS_BGR):
        counts = (code == (b << 16 | g << 8 | r)).reshape(144, 8, 144, 4).sum(axis=(1, 3))
        rows = np.flatnonzero(counts.sum(axis=1) > 0)
        label[rows, counts[rows].argmax(axis=1)] = k
        label[counts.sum(axis=1) == 0, 144 + k] = k
    return label


def random_lanes(rng, crossing: bool) -> dict[int, np.ndarray]:
    """Up to six polylines of 2..8 vertices, some leaving the ROI; ``crossing``: close, crossing lanes."""
    lanes = {}
    for k in sorted(rng.choice(6, rng.integers(1, 7), replace=False).tolist()):
        n = int(rng.integers(2, 9))
        x = np.sort(rng.uniform(-3.0, 49.0, n))
        base = (2.5 - k) * (0.5 if crossing else 3.5)
        y = base + np.cumsum(rng.normal(0, 0.8 if crossing else 0.15, n))
        lanes[k] = np.stack([x, y], axis=1)
    return lanes


@pytest.mark.parametrize(
    "crossing, frames",
    [
        (False, 8),
        (True, 8),
        pytest.param(False, 150, marks=pytest.mark.slow),
        pytest.param(True, 150, marks=pytest.mark.slow),
    ],
)
def test_polylines_pixel_for_pixel_and_labels_cell_for_cell(crossing, frames):
    """Frames of up to six lanes of 2..8 vertices (up to 1050 polylines in the slow runs)."""
    rng = np.random.default_rng(4 + crossing + frames)
    for _ in range(frames):
        lanes = random_lanes(rng, crossing)
        want = _cv_label_image(lanes)
        image = L.render_label_image(lanes)
        assert np.array_equal(image, want), lanes
        label = L.rasterize_polylines(lanes)
        assert np.array_equal(label, tool_counting(want)), lanes
        assert np.array_equal(L.count_label_image(image), label)
        assert L.validate_label(label) == []


def test_a_higher_lane_owns_a_crossing_pixel_and_a_shared_cell():
    crossing = {1: np.array([[5.0, 1.0], [40.0, -1.0]]), 4: np.array([[5.0, -1.0], [40.0, 1.0]])}
    image = L.render_label_image(crossing)
    np.testing.assert_array_equal(image, _cv_label_image(crossing))
    lane1, lane4 = (np.all(image == C.TOOL_LANE_COLOURS_BGR[k], axis=2) for k in (1, 4))
    drawn1 = L.polyline_pixels(crossing[1])
    assert not lane1[drawn1[:, 0], drawn1[:, 1]].all() and (lane4 & ~lane1).any()  # lane 4 took the crossing
    np.testing.assert_array_equal(L.rasterize_polylines(crossing), tool_counting(image))
    # Two lanes 8 cm apart share a cell in every row: lane 4 keeps it, lane 1 stays present (existence 255).
    shared = {1: np.array([[1.0, 0.10], [45.0, 0.10]]), 4: np.array([[1.0, 0.02], [45.0, 0.02]])}
    label = L.rasterize_polylines(shared)
    np.testing.assert_array_equal(label, tool_counting(_cv_label_image(shared)))
    rows = (label[:, :144] == 4).any(axis=1)
    assert rows.sum() > 130 and not (label[:, :144] == 1).any()
    np.testing.assert_array_equal(label[:, 145] == 255, rows)  # lane 1 present wherever lane 4 took its cell
    assert L.validate_label(label) == [] and validate_label_array(label) == []
    broken = label.copy()
    broken[:, :144][broken[:, :144] == 4] = 255  # no higher lane in the row: "present" without a cell is wrong
    assert any("existence column 145" in p for p in validate_label_array(broken))


def test_discs_as_cv2_circle_including_the_borders():
    for radius in (1, 2, 3, 4):
        dx, dy = disc_offsets(radius)
        for cx, cy in [(0, 0), (1, 5), (6, 0), (5, 5), (9, 11), (11, 3), (10, 10)]:
            img = np.zeros((12, 10), np.uint8)
            cv2.circle(img, (cx, cy), radius, 255, cv2.FILLED)
            mine = np.zeros((12, 10), bool)
            keep = (cx + dx >= 0) & (cx + dx < 10) & (cy + dy >= 0) & (cy + dy < 12)
            mine[(cy + dy)[keep], (cx + dx)[keep]] = True
            np.testing.assert_array_equal(mine, img > 0, err_msg=f"radius {radius} at {(cx, cy)}")


def _cv_view(cols: dict) -> np.ndarray:
    """The pre-processor's three passes (float32 maths, PCL PassThrough), drawn with OpenCV, as RGB."""
    f32 = np.float32
    x, y, z, i = (cols[k].astype(f32) for k in ("x", "y", "z", "intensity"))
    keep = (x >= 0) & (x <= f32(46.08)) & (y >= f32(-11.52)) & (y <= f32(11.52)) & (z >= f32(-3.5)) & (z <= f32(0.5))
    img = np.zeros((H, W, 3), np.uint8)
    idx = np.flatnonzero(keep)
    x_idx = np.floor(x[idx] / f32(0.04)).astype(int)
    y_idx = np.floor((y[idx] + f32(11.52)) / f32(0.04)).astype(int)
    rows, cols_ = 1151 - x_idx, 575 - y_idx
    inten = np.minimum(i[idx], f32(100))
    value = np.minimum(np.floor(f32(256) * inten / f32(100)), 255).astype(int)
    for band in range(3):
        for r, c, v, it in zip(rows, cols_, value, inten):
            if not (0 <= r < H and 0 <= c < W):
                continue
            if band == 0 and it < 10:
                img[r, c] = (v, v, v)
            elif band == 1 and 10 <= it < 30:
                cv2.circle(img, (int(c), int(r)), 2, (0, 0, int(v)), cv2.FILLED)
            elif band == 2 and it >= 30:
                cv2.circle(img, (int(c), int(r)), 1, (0, int(v), 0), cv2.FILLED)
    return img[..., ::-1]


def test_labelling_view_pixel_for_pixel_as_opencv_draws_it():
    rng = np.random.default_rng(5)
    n = 6000
    cols = {
        "x": rng.uniform(-1.0, 47.0, n),
        "y": rng.uniform(-12.0, 12.0, n),
        "z": rng.uniform(-4.0, 1.0, n),
        "intensity": rng.uniform(0.0, 130.0, n),
    }
    crowd = slice(0, 2000)  # overlapping discs of all bands in a small patch: file order decides
    cols["x"][crowd] = rng.uniform(20.0, 21.0, 2000)
    cols["y"][crowd] = rng.uniform(0.0, 0.5, 2000)
    cols["z"][crowd] = -1.5
    cols["x"][2000:2040] = 46.08  # the far edge: dropped
    cols["y"][2040:2080] = 11.52  # the left edge: dropped
    cols["y"][2080:2120] = -11.52  # the right edge: kept in column 575
    cols["x"][2120:2160], cols["y"][2120:2160], cols["z"][2120:2160] = 0.0, 0.0, 0.0  # no-return points pass
    cols["intensity"][2160:2260] = np.repeat([10.0, 30.0, 100.0, 99.99, 9.999], 20)
    cols["z"][2160:2260] = -1.5
    np.testing.assert_array_equal(render_bev_image(cols), _cv_view(cols))
