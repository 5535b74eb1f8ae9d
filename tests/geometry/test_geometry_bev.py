"""klane.bev: one-point axis pins, spec edge rules, and agreement with straightforward per-point loops."""

from __future__ import annotations

import math

import numpy as np
import pytest

from klane import bev
from klane import constants as C


def _cloud(rows):
    """Dict of float64 columns from [(x, y, z, intensity, reflectivity), ...]."""
    a = np.array(rows, dtype=np.float64).reshape(-1, 5)
    return {name: a[:, i] for i, name in enumerate(C.PCD_FIELDS)}


def _structured(cols):
    dtype = [("x", "f8"), ("y", "f8"), ("z", "f8"), ("intensity", "f8"), ("reflectivity", "u2")]
    out = np.zeros(len(cols["x"]), dtype=dtype)
    for name in C.PCD_FIELDS:
        out[name] = cols[name]
    return out


def _random_cloud(rng, n, spread=1.0):
    return {
        "x": rng.uniform(-1, 47, n) * spread,
        "y": rng.uniform(-12, 12, n) * spread,
        "z": rng.uniform(-4, 2, n),
        "intensity": rng.uniform(0, 200, n),
        "reflectivity": rng.integers(0, 40000, n).astype(np.float64),
    }


# ------------------------------------------------------------------ reference loops (the spec, point by point)
def _project_loop(cols):
    img = np.zeros((3, 1152, 1152), dtype=np.float32)
    for x, y, z, i, r in zip(*(cols[f].tolist() for f in C.PCD_FIELDS)):
        if 0.02 < x < 46.08 and -11.52 < y < 11.52 and -2.0 < z < 1.5:
            row, col = int(x / 0.04), int((y + 11.52) / 0.02)
            img[0, row, col] = min(max((z + 2.0) / 3.5, 0.0), 1.0)
            img[1, row, col] = min(max(i / 128.0, 0.0), 1.0)
            img[2, row, col] = min(max(r / 32768.0, 0.0), 1.0)
    return img


def _pillarize_loop(cols):
    cells: dict[tuple[int, int], list] = {}
    for x, y, z, i in zip(*(cols[f].tolist() for f in ("x", "y", "z", "intensity"))):
        if 0 <= x <= 46.08 and -11.52 <= y <= 11.52 and -3.5 <= z <= 0.5:
            key = (math.floor(x / 0.32), math.floor((y + 11.52) / 0.16))
            pts = cells.setdefault(key, [])
            if len(pts) < 32:
                pts.append((x, y, z, i))
    pillars = np.zeros((20736, 32, 7), dtype=np.float32)
    indices = np.zeros((20736, 3), dtype=np.int32)
    for p, key in enumerate(sorted(cells)):
        pts = np.array(cells[key])
        mx, my, mz = pts[:, 0].mean(), pts[:, 1].mean(), pts[:, 2].mean()
        indices[p] = (0, math.floor(mx / 0.32), math.floor((my + 11.52) / 0.16))
        for s, (x, y, z, i) in enumerate(cells[key]):
            pillars[p, s] = (
                x - key[0] * 0.32,
                y - (key[1] * 0.16 - 11.52),
                z - 2.0,
                min(i, 128.0) / 128.0,
                x - mx,
                y - my,
                z - mz,
            )
    return pillars, indices


# ------------------------------------------------------------------ project
def test_project_one_point_pins_axes():
    # x = 1.0 m ahead, y = 2.0 m left: row int(1.0 / 0.04) = 25, col int(13.52 / 0.02) = 676 (col 0 is rightmost).
    img = bev.project(_cloud([(1.0, 2.0, -0.25, 64.0, 16384)]))
    assert img.shape == (3, 1152, 1152) and img.dtype == np.float32
    nz = np.argwhere(img.any(axis=0))
    assert nz.tolist() == [[25, 676]]
    np.testing.assert_allclose(img[:, 25, 676], [0.5, 0.5, 0.5], rtol=0, atol=1e-7)


def test_project_strict_roi_and_no_return_points():
    edge = [
        (0.0, 0.0, 0.0, 50, 50),  # no return
        (0.02, 1.0, 0.0, 50, 50),  # x == 0.02 excluded (strict)
        (46.08, 1.0, 0.0, 50, 50),
        (5.0, -11.52, 0.0, 50, 50),
        (5.0, 11.52, 0.0, 50, 50),
        (5.0, 1.0, -2.0, 50, 50),
        (5.0, 1.0, 1.5, 50, 50),
    ]
    assert not bev.project(_cloud(edge)).any()
    inside = bev.project(_cloud([(0.021, -11.519, -1.999, 50, 50), (46.079, 11.519, 1.499, 50, 50)]))
    assert np.argwhere(inside.any(axis=0)).tolist() == [[0, 0], [1151, 1151]]


def test_project_clips_channels():
    img = bev.project(_cloud([(10.0, 0.0, 0.0, 500.0, 65535)]))
    r, c = int(10.0 / 0.04), int(11.52 / 0.02)
    assert img[1, r, c] == 1.0 and img[2, r, c] == 1.0


def test_project_last_point_wins():
    pts = [(10.0 + 0.001 * k, 3.0, 0.0, float(k), 0) for k in range(20)]  # all in one pixel
    img = bev.project(_cloud(pts))
    r, c = int(10.0 / 0.04), int(14.52 / 0.02)
    assert img[1, r, c] == np.float32(19 / 128)


def test_project_matches_point_loop_with_collisions(rng):
    cols = _random_cloud(rng, 4000)
    # Many repeats of a few pixels to exercise the last-wins rule.
    cols = {k: np.concatenate([v, np.repeat(v[:50], 7)]) for k, v in cols.items()}
    perm = rng.permutation(len(cols["x"]))
    cols = {k: v[perm] for k, v in cols.items()}
    np.testing.assert_array_equal(bev.project(cols), _project_loop(cols))


def test_project_accepts_structured_array(rng):
    cols = _random_cloud(rng, 500)
    np.testing.assert_array_equal(
        bev.project(_structured(cols)),
        bev.project(_cloud(np.stack([_structured(cols)[f].astype(np.float64) for f in C.PCD_FIELDS], axis=1))),
    )


def test_project_missing_field_is_clear():
    with pytest.raises(KeyError, match="reflectivity"):
        bev.project({"x": np.zeros(2), "y": np.zeros(2), "z": np.zeros(2), "intensity": np.zeros(2)})
    with pytest.raises(ValueError, match="lengths"):
        bev.project({f: np.zeros(2 + (f == "z")) for f in C.PCD_FIELDS})


# ------------------------------------------------------------------ pillarize
def test_pillarize_one_point():
    pillars, indices = bev.pillarize(_cloud([(1.0, 0.1, -1.5, 200.0, 0)]))
    assert pillars.shape == (20736, 32, 7) and pillars.dtype == np.float32
    assert indices.shape == (20736, 3) and indices.dtype == np.int32
    # x cell floor(1.0 / 0.32) = 3, y cell floor(11.62 / 0.16) = 72.
    assert indices[0].tolist() == [0, 3, 72]
    np.testing.assert_allclose(pillars[0, 0], [1.0 - 0.96, 0.1 - (72 * 0.16 - 11.52), -3.5, 1.0, 0, 0, 0], atol=1e-6)
    assert not pillars[0, 1:].any() and not pillars[1:].any() and not indices[1:].any()


def test_pillarize_inclusive_roi_and_cap():
    pts = [(46.08, 11.52, 0.5, 1, 0), (0.0, -11.52, -3.5, 1, 0), (5.0, 0.0, 0.51, 1, 0), (5.0, 0.0, -3.51, 1, 0)]
    pts += [(5.0 + 0.001 * k, 0.05, -1.0, float(k), 0) for k in range(40)]
    pillars, indices = bev.pillarize(_cloud(pts))
    rows = {tuple(r) for r in indices[:3].tolist()}
    assert rows == {(0, 0, 0), (0, 15, 72), (0, 144, 144)}
    big = next(p for p in range(3) if indices[p, 1] == 15)
    # First 32 in file order: intensities 0..31.
    np.testing.assert_allclose(pillars[big, :, 3], np.arange(32) / 128.0, atol=1e-7)


def test_pillarize_matches_point_loop(rng):
    cols = _random_cloud(rng, 6000)
    # Crowd a few cells past 32 points.
    extra = {k: np.repeat(v[:20], 40) for k, v in cols.items()}
    extra["x"] = extra["x"] + rng.uniform(0, 0.01, len(extra["x"]))
    cols = {k: np.concatenate([v, extra[k]]) for k, v in cols.items()}
    p, i = bev.pillarize(cols)
    rp, ri = _pillarize_loop(cols)
    np.testing.assert_array_equal(i, ri)
    np.testing.assert_allclose(p, rp, rtol=0, atol=2e-6)


# ------------------------------------------------------------------ labelling images
def test_labelling_images_one_point_each_pins_pixel_band_and_value():
    """The pre-processor's pixel (row 1151 - floor(x / 0.04), col 575 - floor((y + 11.52) / 0.04)), raw intensity
    in the raster, and the view's bands: a grey pixel, a red disc of 13 pixels, a green disc of 5."""
    pts = [(40.0, 5.0, -1.5, 5.0, 0), (30.0, -5.0, -1.5, 20.0, 0), (20.01, 0.11, -1.5, 140.0, 0)]
    raster = bev.bev_image_raster(_cloud(pts))
    view = bev.render_bev_image(_cloud(pts))
    assert raster.shape == (1152, 576) and raster.dtype == np.float32
    assert view.shape == (1152, 576, 3) and view.dtype == np.uint8
    (r0, c0), (r1, c1), (r2, c2) = [
        (1151 - math.floor(x / 0.04), 575 - math.floor((y + 11.52) / 0.04)) for x, y, *_ in pts
    ]
    assert (r0, c0) == (151, 162) and (r2, c2) == (651, 285)
    assert raster[r0, c0] == 5.0 and raster[r1, c1] == 20.0 and raster[r2, c2] == 140.0  # raw, not capped
    assert np.count_nonzero(raster) == 3
    assert view[r0, c0].tolist() == [12, 12, 12]  # floor(2.56 * 5)
    assert view[r1, c1].tolist() == [51, 0, 0] and (view[..., 0] == 51).sum() == 13  # red disc, radius 2
    assert view[r2, c2].tolist() == [0, 255, 0] and (view[..., 1] == 255).sum() == 5  # capped at 100: 255
    assert view[r1 - 2, c1].tolist() == [51, 0, 0] and not view[r1 - 2, c1 - 1].any()  # a diamond, not a square


def test_labelling_images_roi_last_point_and_edges():
    pts = [
        (10.0, 1.0, -1.5, 3.0, 0),
        (10.0, 1.0, -1.5, 7.0, 0),  # one pixel: the last point wins
        (12.0, 1.0, -3.6, 50.0, 0),
        (12.0, 2.0, 0.6, 50.0, 0),  # below / above the z range: dropped
        (13.0, 1.0, -3.5, 8.0, 0),
        (13.0, 2.0, 0.5, 9.0, 0),  # on the z bounds: kept (inclusive)
        (46.08, 0.0, -1.5, 5.0, 0),
        (5.0, 11.52, -1.5, 5.0, 0),  # on the far / left edge: outside the image
        (5.0, -11.52, -1.5, 6.0, 0),
        (0.0, 0.0, 0.0, 4.0, 0),  # right edge: column 575; a no-return point passes
        (float("nan"), 0.0, -1.5, 5.0, 0),
        (-0.01, 0.0, -1.5, 5.0, 0),  # NaN and behind the car: dropped
    ]
    raster = bev.bev_image_raster(_cloud(pts))
    assert raster[1151 - 250, 575 - 313] == 7.0
    assert np.count_nonzero(raster) == 5
    assert raster[1151 - 125, 575] == 6.0 and raster[1151, 575 - 288] == 4.0
    assert raster[1151 - 325, 575 - 313] == 8.0 and raster[1151 - 325, 575 - 338] == 9.0


def test_view_from_a_raster_treats_each_pixel_as_a_point():
    pts = [(10.0, 1.0, -1.5, 3.0, 0), (20.0, 2.0, -1.5, 15.0, 0), (30.0, -2.0, -1.5, 45.0, 0)]
    cloud = _cloud(pts)
    np.testing.assert_array_equal(
        bev.render_bev_view_from_raster(bev.bev_image_raster(cloud)), bev.render_bev_image(cloud)
    )
    with pytest.raises(ValueError, match=r"raster has shape \(576, 1152\), expected \(1152, 576\)"):
        bev.render_bev_view_from_raster(np.zeros((576, 1152), np.float32))
