"""HeuristicDetector on hand-made clouds: clean road found, empty cloud, bright distractor, occlusion, curves."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from heuristic_clouds import LINES_Y_M, conf_f1, paint, ring_ground

from klane import labels
from klane.heuristic import Detection, HeuristicDetector, HeuristicParams


def _lane_cols(cls: np.ndarray, lane: int) -> np.ndarray:
    return np.nonzero(cls == lane)[1]


def test_clean_straight_road_is_found(road, road_label):
    det = HeuristicDetector().detect(road)
    assert isinstance(det, Detection)
    assert det.conf.shape == (144, 144) and det.conf.dtype == np.float32
    assert det.cls.shape == (144, 144) and det.cls.dtype == np.uint8
    assert conf_f1(road_label, det.cls) > 0.85
    # Ids by lateral position: y = 5.25 -> 1, 1.75 -> 2, -1.75 -> 3, -5.25 -> 4; no 0 or 5.
    assert sorted(det.polylines) == [1, 2, 3, 4]
    for lane, y0 in zip((1, 2, 3, 4), LINES_Y_M):
        expected_col = labels.xy_to_cell(20.0, y0)[1]
        cols = _lane_cols(det.cls, lane)
        assert len(cols) > 60, lane
        assert np.all(np.abs(cols - expected_col) <= 1), lane
        poly = det.polylines[lane]
        assert poly.ndim == 2 and poly.shape[1] == 2 and np.all(np.diff(poly[:, 0]) > 0)
        assert np.allclose(poly[:, 1], y0, atol=0.08)
    # conf marks exactly the cells that carry an id.
    assert np.array_equal(det.conf > 0.5, det.cls != 255)


def test_lines_are_drawn_only_within_the_cluster_extent(road):
    det = HeuristicDetector().detect(road)
    rows = np.nonzero(det.cls != 255)[0]
    # The lowest beam meets the road about 6-7.5 m ahead: nothing nearer (rows near 143) is predicted.
    nearest_x = labels.cell_center_xy(int(rows.max()), 72)[0]
    assert nearest_x > 5.5


@pytest.mark.parametrize("cloud", [np.zeros((0, 5)), np.zeros((131072, 5))], ids=["no points", "all no-return"])
def test_no_points_gives_no_lanes(cloud):
    det = HeuristicDetector().detect(cloud)
    assert det.polylines == {}
    assert not det.conf.any()
    assert np.all(det.cls == 255)


def test_asphalt_only_gives_no_lanes(rng):
    det = HeuristicDetector().detect(ring_ground(rng))
    assert det.num_candidates == 0 and det.polylines == {}


def test_bright_distractor_patch_is_a_false_positive(rng, road_label):
    ground = ring_ground(rng)
    # A retro-reflective strip (a curb, a guard rail foot) 10 m long, 0.4 m wide, beside the road, no lane there.
    patch = (ground[:, 0] > 16) & (ground[:, 0] < 26) & (np.abs(ground[:, 1] - 8.5) < 0.2)
    clean = paint(ground)
    cluttered = clean.copy()
    cluttered[patch, 3] = 80.0
    det_clean = HeuristicDetector().detect(clean)
    det = HeuristicDetector().detect(cluttered)
    fp_cells = (det.cls != 255) & (road_label == 255)
    fp_cols = np.nonzero(fp_cells)[1]
    assert len(fp_cols) >= 10
    assert np.all(np.abs(fp_cols - labels.xy_to_cell(21.0, 8.5)[1]) <= 2)
    assert conf_f1(road_label, det.cls) < conf_f1(road_label, det_clean.cls)
    # Outermost on the left: the patch takes id 0 as the third line left of the car.
    assert 0 in det.polylines and np.allclose(det.polylines[0][:, 1], 8.5, atol=0.25)


def test_occluded_line_is_missed(rng, road_label):
    ground = ring_ground(rng)
    cloud = paint(ground)
    # A truck to the right casts a shadow over the whole y = -5.25 line: its points are gone.
    shadow = (cloud[:, 1] < -4.0) & (cloud[:, 1] > -7.0)
    det = HeuristicDetector().detect(cloud[~shadow])
    assert 4 not in det.polylines and 3 in det.polylines
    missed = road_label == 4
    near = np.zeros_like(missed)
    r, c = np.nonzero(det.cls != 255)
    near[r, c] = True
    assert not np.any(missed & near)
    assert conf_f1(road_label, det.cls) < conf_f1(road_label, HeuristicDetector().detect(cloud).cls)


def test_partly_occluded_line_is_cut_at_the_shadow(rng):
    cloud = paint(ring_ground(rng))
    shadow = (cloud[:, 0] > 25.0) & (cloud[:, 1] > 0.5) & (cloud[:, 1] < 3.0)
    det = HeuristicDetector().detect(cloud[~shadow])
    assert det.polylines[2][:, 0].max() < 25.5
    assert det.polylines[3][:, 0].max() > 35.0


def _curved_cloud(rng, radius_m: float) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    ground = ring_ground(rng)
    x, y = ground[:, 0], ground[:, 1]
    truth = {}
    on = np.zeros(len(ground), bool)
    xs = np.linspace(0.0, 46.0, 200)
    for lane, offset in ((2, 1.75), (3, -1.75)):
        centre = offset + x**2 / (2 * radius_m)  # circle bending left, small-angle form
        on |= np.abs(y - centre) < 0.075
        truth[lane] = np.stack([xs, offset + xs**2 / (2 * radius_m)], axis=1)
    ground[on, 3] = 60.0
    return ground, truth


def test_order_two_follows_a_sharp_curve_better(rng):
    cloud, truth = _curved_cloud(rng, radius_m=150.0)
    label = labels.grid_of(labels.rasterize_polylines(truth))
    # A looser DBSCAN (eps 0.5 in x * 0.03) keeps more of the bend; it still loses the line where it swings sideways
    # between sparse far rings, so recall stays partial.
    f1_line = conf_f1(label, HeuristicDetector(fit_order=1, eps_m=0.5, x_scale=0.03).detect(cloud).cls)
    det = HeuristicDetector(fit_order=2, eps_m=0.5, x_scale=0.03).detect(cloud)
    f1_curve = conf_f1(label, det.cls)
    assert f1_curve > 0.6
    assert f1_curve > f1_line + 0.03
    x = det.polylines[3][:, 0]
    assert np.allclose(det.polylines[3][:, 1], -1.75 + x**2 / 300.0, atol=0.15)


def test_input_forms_agree(road):
    names = ("x", "y", "z", "intensity", "reflectivity")
    dtype = [(n, "f4") for n in names[:4]] + [("reflectivity", "u2")]
    structured = np.zeros(len(road), dtype=dtype)
    for i, n in enumerate(names):
        structured[n] = road[:, i]
    as_dict = {n: road[:, i] for i, n in enumerate(names)}
    ref = HeuristicDetector().detect(road[:, :4])
    for form in (structured, as_dict, road):
        assert np.array_equal(HeuristicDetector().detect(form).cls, ref.cls)


def test_reflectivity_channel(road, road_label):
    det = HeuristicDetector(channel="reflectivity", threshold=10000).detect(road)
    assert conf_f1(road_label, det.cls) > 0.85
    with pytest.raises(ValueError, match="reflectivity"):
        HeuristicDetector(channel="reflectivity").detect(road[:, :4])


@pytest.mark.parametrize(
    "params, match",
    [
        ({"channel": "ambient"}, "channel"),
        ({"fit_order": 3}, "fit_order"),
        ({"z_min_m": 0, "z_max_m": -1}, "z band"),
        ({"eps_m": 0}, "eps_m"),
        ({"min_samples": 0}, "min_samples"),
    ],
)
def test_bad_parameters_are_rejected(params, match):
    with pytest.raises(ValueError, match=match):
        HeuristicDetector(**params)
    with pytest.raises(TypeError):
        HeuristicDetector(thresold=3)


def test_bad_point_array_is_rejected():
    with pytest.raises(ValueError, match="expected"):
        HeuristicDetector().detect(np.zeros((10, 3)))


def test_defaults_are_the_dataclass_defaults():
    assert HeuristicDetector().params == HeuristicParams()


@pytest.mark.slow  # ~1.2 s
def test_no_torch_import():
    code = (
        "import sys, numpy as np, klane.heuristic, klane.commands.heuristic, klane.io.stats\n"
        "klane.heuristic.HeuristicDetector().detect(np.zeros((10, 5)))\n"
        "assert 'torch' not in sys.modules, 'torch imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_grid_search_ranks_a_working_threshold_first(road, road_label):
    from klane.heuristic import grid_search

    label = np.full((144, 150), 255, np.uint8)
    label[:, :144] = road_label
    results = grid_search([(road, label), (road, road_label)], {"threshold": [1000.0, 30.0], "min_length_m": [2, 50]})
    assert len(results) == 4
    best, f1 = results[0]
    assert best == {"threshold": 30.0, "min_length_m": 2} and f1 > 0.85
    assert {tuple(p.items()): s for p, s in results}[(("threshold", 1000.0), ("min_length_m", 2))] == 0.0
    with pytest.raises(ValueError, match="sample"):
        grid_search([], {"threshold": [30.0]})
