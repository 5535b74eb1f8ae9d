"""Point-cloud physics of K-Lane-Sim: geometry of the scan, intensity bands, drops, occlusion."""

from __future__ import annotations

import numpy as np
import pytest

from klane.sim import SENSORS
from klane.sim import materials as M
from tests.sim.conftest import roi_mask


@pytest.mark.slow  # ~0.7 s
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


def test_first_road_ring_about_8_6_m_ahead(frames):
    """The roof stops the lowest beams straight ahead: the first ground ring lies at about 8.4-8.9 m."""
    for fr in frames:
        p = fr.points
        ahead = fr.scan.returned & (np.abs(p["y"]) < 1.0) & (p["x"] > 0.5) & (p["z"] < -1.2)
        first = p["x"][ahead].min()
        assert 8.0 < first < 9.3, first
        # And nothing on the road in the near field in front of the car.
        assert not np.any(ahead & (p["x"] < 7.5))


def test_roof_blocks_only_steep_rays():
    sensor = SENSORS["os2-64"]
    dirs = sensor.ray_directions().reshape(sensor.beams, sensor.columns, 3)
    blocked = sensor.roof_blocked(dirs.reshape(-1, 3)).reshape(sensor.beams, sensor.columns)
    ahead = sensor.columns // 2
    assert blocked[-3:, ahead].all() and not blocked[:-3, ahead].any()  # three lowest beams straight ahead
    assert not blocked[: sensor.beams // 2].any()  # upper half never
    assert blocked[:, 0].sum() > blocked[:, ahead].sum()  # the roof reaches farther behind the sensor


def test_intensity_bands_and_reflectivity(frames):
    """Range-normalised intensity: asphalt about 3 near and far, paint mostly 10-30, reflectivity tracks it."""
    for fr in frames:
        p, mat = fr.points, fr.scan.material
        roi = roi_mask(p, fr.scan.returned)
        asphalt = roi & (mat == M.ASPHALT)
        paint = roi & (mat == M.PAINT) & (p["x"] < 30)
        assert np.mean(p["intensity"][asphalt] < 10) > 0.95
        near_a, far_a = asphalt & (p["x"] < 15), asphalt & (p["x"] > 25)
        ratio = np.median(p["intensity"][near_a]) / np.median(p["intensity"][far_a])
        assert 0.5 < ratio < 2.0, ratio  # no 1/r^2 fall
        assert paint.sum() > 20
        pi = p["intensity"][paint]
        assert 12 < np.median(pi) < 30, np.median(pi)
        assert 0.05 < np.mean(pi >= 30) < 0.4
        assert np.mean(pi < 10) > 0.03  # worn and missing paint reads grey
        # Reflectivity is the same return with the beam gain divided out: it tracks intensity closely.
        rel = p["reflectivity"][roi].astype(float)
        inten = p["intensity"][roi]
        assert np.corrcoef(np.log1p(rel), np.log1p(inten))[0, 1] > 0.95
        far_paint = roi & (mat == M.PAINT) & (p["x"] > 25)
        if far_paint.sum() > 5:
            assert np.median(p["reflectivity"][far_paint]) > 3 * np.median(p["reflectivity"][asphalt])


def test_lane_cells_brighter_than_neighbouring_road(frames):
    """Intensity in label cells beats the road cells three cells to either side (same row)."""
    from klane.geometry.labels import xy_to_cell
    from klane.labels import rasterize_polylines

    for fr in frames:
        grid = rasterize_polylines(fr.truth.polylines)[:, :144]
        p = fr.points
        roi = roi_mask(p, fr.scan.returned) & (p["z"] < -1.2) & (p["x"] < 35)
        r, c = xy_to_cell(p["x"][roi], p["y"][roi])
        r, c = np.asarray(r), np.asarray(c)
        ok = (r >= 0) & (r < 144) & (c >= 0) & (c < 144)
        inten = np.zeros((144, 144))
        np.maximum.at(inten, (r[ok], c[ok]), p["intensity"][roi][ok].astype(float))
        lane_rows, lane_cols = np.nonzero(grid != 255)
        inside, beside = [], []
        for rr, cc in zip(lane_rows, lane_cols):
            if inten[rr, cc] > 0:
                inside.append(inten[rr, cc])
            for dc in (-3, 3):
                if 0 <= cc + dc < 144 and inten[rr, cc + dc] > 0 and grid[rr, cc + dc] == 255:
                    beside.append(inten[rr, cc + dc])
        assert len(inside) > 10 and len(beside) > 10
        inside, beside = np.asarray(inside), np.asarray(beside)
        # Dash gaps and cells that a ring only grazes read as road, so compare shares of bright cells.
        assert np.mean(inside >= 10) > 0.2
        assert np.mean(inside >= 10) > 3 * np.mean(beside >= 10)
        # Not "bright means lane": some road cells beside the lines are bright too (specks, seams).
        assert np.mean(beside >= 10) > 0.0


def test_drop_draws_are_correlated_along_and_across_beams():
    """The uniforms that decide drops are uniform, correlated with the next column and the next beam, and
    independent far apart, so dropouts come in patches (the drop probability itself follows the signal)."""
    from klane.sim.lidar import _correlated_uniform

    u = _correlated_uniform(np.random.default_rng(0), 64, 2048).reshape(64, 2048)
    assert abs(u.mean() - 0.5) < 0.02 and abs(u.var() - 1 / 12) < 0.01

    def corr(a, b):
        return np.corrcoef(a.ravel(), b.ravel())[0, 1]

    assert corr(u[:, 1:], u[:, :-1]) > 0.4  # along a beam
    assert corr(u[1:], u[:-1]) > 0.1  # across beams
    assert abs(corr(u[:, 300:], u[:, :-300])) < 0.05


def test_dropped_road_points_cluster(frames):
    """In a scan, a dropped road point's next column is dropped far more often than the average road point."""
    sensor = SENSORS["os2-64"]
    for fr in frames:
        roof = sensor.roof_blocked(sensor.ray_directions())
        road = ((fr.scan.material == M.ASPHALT) & ~roof).reshape(sensor.beams, sensor.columns)
        dropped = ~fr.scan.returned.reshape(sensor.beams, sensor.columns)
        both = road[:, 1:] & road[:, :-1]
        a, b = dropped[:, 1:][both], dropped[:, :-1][both]
        assert 0.01 < a.mean() < 0.3
        assert (a & b).sum() / b.sum() > 3 * a.mean()


def test_glass_mostly_drops(frames):
    for fr in frames:
        glass = fr.scan.material == M.GLASS
        if glass.sum() > 50:
            assert fr.scan.returned[glass].mean() < 0.35


def test_no_return_share_plausible(frames):
    for fr in frames:
        share = 1 - fr.scan.returned.mean()
        # Upper beams see sky; the far road at grazing incidence drops out. Real OS2-64 frames: ~30-60 %.
        assert 0.1 < share < 0.7, share
        roi = roi_mask(fr.points) & fr.scan.returned
        assert roi.sum() > 15000


@pytest.mark.slow  # ~0.8 s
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


@pytest.mark.slow  # ~1.0 s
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


def test_motion_skew_follows_firing_time():
    """Moving at 25 m/s, a static object's range changes by up to v * dt across the sweep and not at mid-sweep;
    flat-ground points stay where they are in the sensor frame (the same range along the same ray)."""
    from klane.sim.generate import frame_rng
    from klane.sim.lidar import simulate_scan
    from klane.sim.scene import frame_scene

    sensor = SENSORS["os2-64"]
    from klane.sim import build_world, plan_dataset, world_rng

    plan = plan_dataset(60, 3, "klane")[2]

    world = build_world(world_rng(3, plan.spec.index), plan.spec)
    scans = []
    for v in (0.0, 25.0):
        rng = frame_rng(3, plan.spec.index, 1)
        scene = frame_scene(world, 1, rng)
        scans.append(simulate_scan(scene, sensor, rng, daylight=False, ego_speed_mps=v))
    a, b = scans
    both = a.returned & b.returned
    ra = np.sqrt(a.points["x"] ** 2 + a.points["y"] ** 2 + a.points["z"] ** 2)
    rb = np.sqrt(b.points["x"] ** 2 + b.points["y"] ** 2 + b.points["z"] ** 2)
    from klane.sim import raycast as R

    ground = both & (a.hits.kind == R.GROUND)
    # (Mixed pixels next to a moved object and paint that moved under a ray change a few.)
    assert np.percentile(np.abs(ra[ground] - rb[ground]), 99) < 0.01
    obj = both & (a.hits.kind != R.GROUND)
    t = np.abs(sensor.column_times_s())
    diff = np.abs(ra - rb)
    assert diff[obj].max() > 0.2  # something moved by a good part of 25 m/s * 50 ms
    mid = obj & (t < 5e-4)  # columns fired within half a millisecond of mid-sweep: (almost) no skew
    assert mid.sum() > 20 and np.percentile(diff[mid], 95) < 0.03
    late = obj & (t > 0.03)
    assert np.percentile(diff[late], 90) > 5 * np.percentile(diff[mid], 90)
