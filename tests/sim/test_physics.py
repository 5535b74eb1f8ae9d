"""Point-cloud physics of K-Lane-Sim: geometry of the scan, intensity bands, drops, occlusion."""

from __future__ import annotations

import numpy as np

from klane.sim import SENSORS
from klane.sim import materials as M
from tests.sim.conftest import roi_mask


def test_organised_cloud_layout(frames):
    sensor = SENSORS["os2-64"]
    for fr in frames:
        pts = fr.points
        assert len(pts["x"]) == sensor.num_points == 131072
        # No-return points are exactly zero in every field.
        miss = ~fr.scan.returned
        for name in ("x", "y", "z", "intensity", "reflectivity"):
            assert np.all(pts[name][miss] == 0)
        # Beam-major: row i of the organised cloud has the elevation of beam i.
        rng_ = np.sqrt(pts["x"] ** 2 + pts["y"] ** 2 + pts["z"] ** 2)
        ok = fr.scan.returned & (rng_ > 1.0)
        elev = np.rad2deg(np.arcsin(pts["z"][ok] / rng_[ok]))
        beam = np.nonzero(ok)[0] // sensor.columns
        expected = np.asarray(sensor.elevations_deg)[beam]
        assert np.percentile(np.abs(elev - expected), 99) < 1.5  # mount pitch/roll is below a degree


def test_ground_near_minus_1_55(frames):
    for fr in frames:
        road = fr.scan.material[:] == M.ASPHALT
        near = roi_mask(fr.points, fr.scan.returned) & road & (fr.points["x"] < 30)
        z = fr.points["z"][near]
        assert len(z) > 1000
        assert abs(np.median(z) + 1.55) < 0.12, np.median(z)


def test_first_road_ring_about_7_5_m_ahead(frames):
    for fr in frames:
        p = fr.points
        ahead = fr.scan.returned & (np.abs(p["y"]) < 1.0) & (p["x"] > 0.5) & (p["z"] < -1.2)
        first = p["x"][ahead].min()
        assert 6.5 < first < 8.5, first
        # And nothing on the road in the near field in front of the car.
        assert not np.any(ahead & (p["x"] < 6.0))


def test_intensity_bands_and_reflectivity(frames):
    for fr in frames:
        p, mat = fr.points, fr.scan.material
        roi = roi_mask(p, fr.scan.returned)
        asphalt = roi & (mat == M.ASPHALT)
        paint = roi & (mat == M.PAINT) & (p["x"] < 30)
        assert np.mean(p["intensity"][asphalt] < 10) > 0.85
        assert paint.sum() > 20
        assert np.mean(p["intensity"][paint] >= 30) > 0.6
        # Range-compensated reflectivity separates paint from asphalt at every range.
        far_paint = roi & (mat == M.PAINT) & (p["x"] > 25)
        if far_paint.sum() > 5:
            assert np.median(p["reflectivity"][far_paint]) > 10 * np.median(p["reflectivity"][asphalt])


def test_lane_cells_brighter_than_neighbouring_road(frames):
    """Reflectivity in label cells beats the road cells two cells to either side (same row)."""
    from klane.geometry.labels import xy_to_cell
    from klane.labels import rasterize_polylines

    for fr in frames:
        grid = rasterize_polylines(fr.truth.polylines)[:, :144]
        p = fr.points
        roi = roi_mask(p, fr.scan.returned) & (p["z"] < -1.2) & (p["x"] < 35)
        r, c = xy_to_cell(p["x"][roi], p["y"][roi])
        r, c = np.asarray(r), np.asarray(c)
        ok = (r >= 0) & (r < 144) & (c >= 0) & (c < 144)
        refl = np.zeros((144, 144))
        np.maximum.at(refl, (r[ok], c[ok]), p["reflectivity"][roi][ok].astype(float))
        lane_rows, lane_cols = np.nonzero(grid != 255)
        inside, beside = [], []
        for rr, cc in zip(lane_rows, lane_cols):
            if refl[rr, cc] > 0:
                inside.append(refl[rr, cc])
            for dc in (-3, 3):
                if 0 <= cc + dc < 144 and refl[rr, cc + dc] > 0 and grid[rr, cc + dc] == 255:
                    beside.append(refl[rr, cc + dc])
        assert len(inside) > 10 and len(beside) > 10
        inside, beside = np.asarray(inside), np.asarray(beside)
        # Dash gaps and cells that a ring only grazes read as road, so compare shares of bright cells.
        assert np.mean(inside > 5000) > 0.25
        assert np.mean(inside > 5000) > 4 * np.mean(beside > 5000)
        assert np.mean(inside) > 5 * np.mean(beside)


def test_no_return_share_plausible(frames):
    for fr in frames:
        share = 1 - fr.scan.returned.mean()
        # Upper beams see sky; the far road at grazing incidence drops out. Real OS2-64 frames: ~30-60 %.
        assert 0.1 < share < 0.7, share
        roi = roi_mask(fr.points) & fr.scan.returned
        assert roi.sum() > 15000


def test_occluded_lines_lack_returns():
    """Where the ray-measured occlusion says a line is shadowed, the cloud has (almost) no road return there."""
    from tests.sim.conftest import _frame

    found = 0
    for seed in range(4):
        for seq in range(3):
            fr = _frame(seed, seq, 0, frames=45)
            p = fr.points
            ground = fr.scan.returned & (p["z"] < -1.2)
            gxy = np.stack([p["x"][ground], p["y"][ground]], axis=-1)
            for lid, length in fr.truth.occluded.items():
                if length < 3.0:
                    continue
                found += 1
                shadow = fr.truth.occluded_samples[lid]
                # Nearest ground return to each shadowed sample point.
                from scipy.spatial import cKDTree

                dist, _ = cKDTree(gxy).query(shadow)
                line = fr.truth.polylines[lid]
                dist_vis, _ = cKDTree(gxy).query(line[(line[:, 0] > 8) & (line[:, 0] < 40)])
                assert np.mean(dist < 0.1) < 0.1
                assert np.median(dist) > np.median(dist_vis)
            if found >= 3:
                return
    assert found > 0, "no occluded line found in the sampled frames"


def test_camera_matches_lidar_through_calibration():
    """Lidar paint returns projected with klane.geometry.camera land on bright paint pixels of the render."""
    from klane.geometry.camera import project_to_image
    from klane.sim import build_world, plan_dataset, simulate_frame, world_rng
    from klane.sim.camera import draw_calibration
    from klane.sim.generate import calib_rng

    plan = plan_dataset(30, 5, "klane")[0]
    world = build_world(world_rng(5, plan.spec.index), plan.spec)
    fr = simulate_frame(world, plan, 0, 5, SENSORS["os2-64"], camera=True, keep_scan=True)
    assert fr.camera.shape == (1200, 1920, 3)
    calib = draw_calibration(calib_rng(5, plan.spec.index))
    xyz = np.stack([fr.points[k] for k in "xyz"], axis=1)
    uv, valid = project_to_image(calib, xyz, (1920, 1200))
    gray = fr.camera.mean(axis=2)
    med = {}
    for mat in (M.PAINT, M.ASPHALT):
        sel = valid & fr.scan.returned & (fr.scan.material == mat) & (fr.points["x"] < 25)
        assert sel.sum() > 20
        u = uv[sel].astype(int)
        med[mat] = np.median(gray[u[:, 1], u[:, 0]])
    assert med[M.PAINT] > med[M.ASPHALT] + 40
