"""bench/bench_labelling.py's sighted labeller and its measure: lanes from paint points alone, numbered by the K-Lane
rule, and the saved labels' conf F1 split near (x <= 20 m) and far."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from klane.geometry import labels as L

BENCH = Path(__file__).resolve().parents[2] / "bench" / "bench_labelling.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_labelling", BENCH)
    module = importlib.util.module_from_spec(spec)
    sys.modules["bench_labelling"] = module  # its dataclasses look their module up
    try:
        spec.loader.exec_module(module)
        yield module
    finally:
        sys.modules.pop("bench_labelling", None)


def _paint(ys, rng, x_from=8.0, ring_far=20.0):
    """Dots of painted lines at lateral offsets ``ys``: dense near, on rings every 3 m beyond ``ring_far``; plus
    scattered bright dots."""
    pts = []
    for y in ys:
        x = np.concatenate([np.arange(x_from, ring_far, 0.1), np.arange(ring_far, 46.0, 3.0)])
        pts.append(np.stack([x, y + 0.01 * x + rng.normal(0, 0.02, len(x))], axis=1))
    pts.append(np.stack([rng.uniform(1, 46, 40), rng.uniform(-11, 11, 40)], axis=1))
    return np.concatenate(pts)


def test_the_sighted_labeller_sees_the_painted_lines_and_numbers_them(bench):
    seen = bench.seen_lanes(_paint([5.2, 1.7, -1.8, -5.3], np.random.default_rng(0)))
    assert sorted(seen) == [1, 2, 3, 4]  # 2 / 3: the ego lane's left / right line, then outwards
    for k, y in ((1, 5.2), (2, 1.7), (3, -1.8), (4, -5.3)):
        v = seen[k]
        assert v[:, 0].min() < 1.0 and v[:, 0].max() > 45.0  # on to the near edge; followed over the far rings
        xs = np.array([10, 30, 44])  # within a label cell (0.16 m) out on the rings
        assert np.abs(np.interp(xs, v[:, 0], v[:, 1]) - (y + 0.01 * xs)).max() < bench.CELL_Y_M
    assert bench.seen_lanes(np.random.default_rng(1).uniform([1, -11], [46, 11], (60, 2))) == {}  # noise: no lane


def test_range_counts_split_near_and_far(bench):
    truth = L.rasterize_polylines({2: np.array([[0.5, 1.7], [45.5, 1.7]])})
    near_only = L.rasterize_polylines({2: np.array([[0.5, 1.7], [20.3, 1.7]])})
    counts = bench.range_counts(truth, near_only)
    assert bench.f1_of([counts["near"]]) > 0.99
    tp, _, fn = counts["far"]
    assert tp <= 2 and fn > 60 and bench.f1_of([counts["far"]]) < 0.1  # the far range: missed
    assert bench.f1_of([bench.range_counts(truth, truth)["far"]]) == 1.0


def _bright_paint(lines, rng):
    """(N, 3) dots x, y, brightness: ``lines`` of (x from, x to, y at x from, slope, brightness), dense (accumulated
    view) every 0.15 m."""
    pts = []
    for x0, x1, y0, slope, value in lines:
        x = np.arange(x0, x1, 0.15)
        y = y0 + slope * (x - x0) + rng.normal(0, 0.02, len(x))
        pts.append(np.stack([x, y, rng.normal(value, 4, len(x))], axis=1))
    return np.concatenate(pts)


def test_a_dim_line_beside_the_road_is_no_lane(bench):
    """A kerb or barrier shows as dim red dots (I 10-15), the lanes' paint as bright ones: a person tells them apart."""
    rng = np.random.default_rng(3)
    paint = _bright_paint([(1, 46, 1.7, 0, 62), (1, 46, -1.8, 0, 58), (1, 46, -7.0, 0, 28)], rng)
    assert sorted(bench.seen_lanes(paint)) == [2, 3]
    paint[:, 2] = 60  # the same line as bright as paint: a lane
    assert sorted(bench.seen_lanes(paint)) == [2, 3, 4]


def test_a_line_that_branches_off_is_a_lane_of_its_own(bench):
    """A lane that opens at 22 m: its line leaves lane 4's outward. Lane 4 keeps its straight course and the new
    line is lane 5, from where its paint begins."""
    rng = np.random.default_rng(4)
    lines = [(1, 46, 1.7, 0, 62), (1, 46, -1.8, 0, 60), (1, 46, -4.4, 0, 60), (22, 46, -4.6, -0.06, 60)]
    seen = bench.seen_lanes(_bright_paint(lines, rng))
    assert sorted(seen) == [2, 3, 4, 5]
    four, five = seen[4], seen[5]
    assert abs(np.interp(44.0, four[:, 0], four[:, 1]) + 4.4) < 0.15  # not led onto the branch
    assert 20.0 < five[:, 0].min() < 27.0 and five[:, 0].max() > 45.0  # from where it is 0.45 m clear of lane 4
    assert abs(np.interp(40.0, five[:, 0], five[:, 1]) - (-4.6 - 0.06 * 18)) < 0.15


def test_a_short_line_near_a_lane_far_away_is_no_lane(bench):
    """Bright dots 0.7 m beside the ego lane's line from 30 to 40 m (a car ahead) do not make a lane."""
    rng = np.random.default_rng(5)
    lines = [(1, 46, 1.7, 0, 62), (1, 46, -1.8, 0, 60), (30, 40, 1.0, 0, 60)]
    assert sorted(bench.seen_lanes(_bright_paint(lines, rng))) == [2, 3]


def test_pixels_to_points_one_dot_per_block_with_its_brightest_pixel(bench):
    w, h = 576, 1152
    idx = np.array([0 * w + 0, 1 * w + 2, 5 * w + 7])  # two pixels of block (0, 0), one of block (1, 2)
    pts = bench.pixels_to_points(idx, np.array([30, 70, 50]), w, h)
    assert pts.shape == (2, 3)
    assert sorted(pts[:, 2].tolist()) == [50.0, 70.0]
    top = pts[np.argmax(pts[:, 2])]
    assert np.allclose(top[:2], [46.08 - 1.5 * 0.04, 11.52 - 1.5 * 0.04])  # the block's centre pixel (1, 1)


def test_views_bad_value_is_a_usage_error(bench, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["bench_labelling.py", "--views", "single,camera"])
    with pytest.raises(SystemExit) as exc:
        bench.main()
    assert exc.value.code == 2 and "--views: expected some of single, accum" in capsys.readouterr().err
    assert (
        bench.way_name("propagated", "accum") == "propagated+acc" and bench.way_name("scratch", "single") == "scratch"
    )


def test_a_propagated_lane_on_its_paint_is_kept_and_one_off_is_moved(bench):
    """Judged against the paint under it: a lane within a cell of its paint costs nothing, one 2 cells off is moved
    by 2 cells, one whose far end is bent away has that vertex dragged back, one off all along is redrawn."""
    rng = np.random.default_rng(6)
    paint = _bright_paint([(1, 46, 1.7, 0, 62), (1, 46, -1.8, 0, 60)], rng)
    seen = bench.seen_lanes(paint)
    on = {2: [[0.5, 1.72], [45.5, 1.72]], 3: [[0.5, -1.78], [45.5, -1.78]]}
    assert bench.sighted_plan(on, 2, seen, paint) == [("key", "s")]
    off = {2: [[0.5, 1.7 - 0.32], [45.5, 1.7 - 0.32]], 3: on[3]}
    assert bench.sighted_plan(off, 2, seen, paint) == [("key", ","), ("key", ","), ("key", "s")]
    bent = {2: [[0.5, 1.7], [20.0, 1.7], [45.5, 2.3]], 3: on[3]}  # its far end off the paint: dragged back
    (kind, (src, dst)), save = bench.sighted_plan(bent, 2, seen, paint)
    assert kind == "drag" and src == (45.5, 2.3) and abs(dst[0] - 45.5) < 1e-9 and abs(dst[1] - 1.7) < bench.CELL_Y_M
    assert save == ("key", "s")
    zigzag = {2: [[0.5, 1.7], [12.0, 2.3], [24.0, 1.1], [36.0, 2.3], [45.5, 1.1]], 3: on[3]}  # off all along
    plan = bench.sighted_plan(zigzag, 2, seen, paint)
    assert plan[0] == ("key", "Delete") and sum(kind == "click" for kind, _ in plan) >= 2


def test_a_propagated_end_over_paint_is_not_cut_back(bench):
    """The trace of a line stops at 38 m but the propagated lane runs on over its paint to 45.5 m: no drag. Without
    paint there (the line ends at 38 m), the end is dragged back."""
    rng = np.random.default_rng(7)
    lane = [[0.5, -1.8], [45.5, -1.8]]
    seen = {3: np.array([[0.2, -1.8], [38.0, -1.8]])}
    painted = _bright_paint([(1, 46, -1.8, 0, 60)], rng)
    assert bench.sighted_plan({3: lane}, 3, seen, painted) == [("key", "s")]
    ends = _bright_paint([(1, 38, -1.8, 0, 60)], rng)
    plan = bench.sighted_plan({3: lane}, 3, seen, ends)
    assert [kind for kind, _ in plan] == ["drag", "key"] and plan[0][1][1][0] == 38.0


@pytest.mark.slow  # ~40 s: a browser labels two frames of K-Lane-Sim
@pytest.mark.browser
def test_the_bench_runs_as_the_docs_write_it_on_the_accumulated_bev(tmp_path):
    """docs/labelling.md's command (on the bend of seed 20; two frames, one way, to keep it short): the sighted
    labeller on the accumulated BEV prints its row and the range figures."""
    import os
    import subprocess

    from tests.app.live import browser_available

    if (why := browser_available()) is not None:
        pytest.skip(why)
    root = BENCH.parents[1]
    out = tmp_path / "figures.json"
    cmd = [sys.executable, "bench/bench_labelling.py", "--frames", "2", "--seed", "20", "--ways", "propagated"]
    cmd += ["--labeller", "sighted", "--views", "accum", "--json", str(out)]
    env = {**os.environ, "PYTHONPATH": str(root / "src")}
    run = subprocess.run(cmd, check=False, cwd=root, env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "propagated+acc" in run.stdout and "conf F1 >= 0.9 against the truth at every range" in run.stdout
    import json

    figures = json.loads(out.read_text())
    assert list(figures["results"]) == ["propagated+acc"] and len(figures["range_counts"]["propagated+acc"]) == 2
    assert (figures["seed"], figures["frames"]) == (20, 2)  # bench/labelling_table.py names the drive by it


def test_a_propagated_lane_on_another_lines_paint_is_redrawn(bench):
    """Lane 2 on screen lies on paint, but on the line the labeller sees as lane 3 (the lanes swapped ids while
    the car changed lanes): it is not kept as lane 2."""
    rng = np.random.default_rng(8)
    paint = _bright_paint([(1, 46, 1.7, 0, 62), (1, 46, -1.8, 0, 60)], rng)
    seen = bench.seen_lanes(paint)
    swapped = {2: [[0.5, -1.8], [45.5, -1.8]], 3: [[0.5, -1.8], [45.5, -1.8]]}
    plan = bench.sighted_plan(swapped, 3, seen, paint)
    assert plan[:2] == [("key", "2"), ("key", "Delete")] and sum(kind == "click" for kind, _ in plan) >= 2


def _offset_line(d, bend, x):
    """Points of the line at distance ``d`` (normal to it, + left) from the course y = bend * x^2, near these x."""
    slope = 2 * bend * x
    norm = np.sqrt(1 + slope**2)
    return x - d * slope / norm, bend * x**2 + d / norm


def _line_y(d, bend, xs):
    lx, ly = _offset_line(d, bend, np.arange(-5.0, 60.0, 0.05))
    return np.interp(xs, lx, ly)


def _curved_paint(offsets, bend, rng, dense_to=46.0, value=62, dashed=()):
    """(N, 3) dots of lines that run side by side (each at its distance ``d`` normal to the course, as a road's
    lines do) along a road bending as y = bend * x^2, dense (accumulated view) every 0.15 m up to ``dense_to``,
    then every 3 m (rings); the lines at the offsets in ``dashed``: 3 m of paint, 5 m of none."""
    pts = []
    for d in offsets:
        x = np.concatenate([np.arange(1.0, dense_to, 0.15), np.arange(dense_to, 46.0, 3.0)])
        if d in dashed:
            x = x[(x % 8.0) < 3.0]
        y = _line_y(d, bend, x) + rng.normal(0, 0.02, len(x))
        keep = np.abs(y) < 11.5
        pts.append(np.stack([x[keep], y[keep], rng.normal(value, 4, keep.sum())], axis=1))
    return np.concatenate(pts)


def test_the_follower_keeps_to_a_bending_line(bench):
    """A bend of radius ~110 m (y'' / 2 = 0.0045: 9 m sideways at 45 m): every line is followed along its curve to
    the far edge (a straight follower leaves it past 25 m and stops or takes the next line), within a label cell,
    the dashed one and the rings past 30 m too."""
    rng = np.random.default_rng(9)
    offsets = [1.7, -1.8, -5.3]
    seen = bench.seen_lanes(_curved_paint(offsets, 0.0045, rng, dense_to=30.0, dashed=[-1.8]))
    assert sorted(seen) == [2, 3, 4]
    for k, d in zip((2, 3, 4), offsets):
        v = seen[k]
        assert v[:, 0].max() > 45.0
        xs = np.array([5.0, 20.0, 30.0, 40.0, 45.0])
        assert np.abs(np.interp(xs, v[:, 0], v[:, 1]) - _line_y(d, 0.0045, xs)).max() < 0.16, (k, v)
        assert 4 <= len(v) <= 20  # vertices where the curve needs them, not one a metre


def test_a_bending_line_is_cut_where_it_leaves_the_view_side(bench):
    """Lines bending left hard (y'' / 2 = 0.006): lines 1 and 2 leave the view's side near 35 m and 43 m; each
    ends there, at the side, not carried on straight nor stopped short."""
    rng = np.random.default_rng(10)
    seen = bench.seen_lanes(_curved_paint([4.0, 0.5, -3.0], 0.006, rng))
    assert sorted(seen) == [1, 2, 3]
    for k, d in ((1, 4.0), (2, 0.5)):
        lx, ly = _offset_line(d, 0.006, np.arange(0.0, 60.0, 0.05))
        x_out = np.interp(11.47, ly, lx)  # where it leaves the view: ~36 m and ~43 m
        assert abs(seen[k][:, 0].max() - x_out) < 1.0 and abs(seen[k][-1, 1]) > 11.3
    right = seen[3]
    assert (
        right[:, 0].max() > 45.0 and abs(np.interp(45.0, right[:, 0], right[:, 1]) - _line_y(-3.0, 0.006, 45.0)) < 0.16
    )


def test_the_road_shape_is_read_from_the_near_paint(bench):
    rng = np.random.default_rng(11)
    a, b = bench.road_shape(_curved_paint([5.2, 1.7, -1.8], -0.004, rng))
    xs = np.array([10.0, 20.0])
    assert np.abs(a * xs + b * xs**2 - (-0.004 * xs**2)).max() < 0.12  # the bend, not a straight road
    assert bench.road_shape(np.zeros((0, 3))) == (0.0, 0.0)


def test_a_thick_line_merging_beside_the_car_does_not_turn_the_road(bench):
    """A straight road (lines at 5.2 and 1.8 dashed, -1.7 solid) with a thick merging line beside the car: 3000
    dots 0.8 m wide running in from (1, 7.7) to (15, 5.4). Read by all the paint at once, its dense pile sets the
    road's heading (0.18 across it) and the ego lane's lines bend with it; read line by line, the three lane lines
    outvote it: the road runs straight and lines 2 and 3 are seen where they are, beside the car too."""
    rng = np.random.default_rng(12)
    pts = []
    for y0, x_from, dashed in ((5.2, 11.0, True), (1.8, 1.0, True), (-1.7, 8.0, False)):
        x = np.arange(x_from, 46.0, 0.15)
        x = x[(x % 8.0) < 3.0] if dashed else x
        pts.append(np.stack([x, y0 + rng.normal(0, 0.02, len(x)), rng.normal(62, 4, len(x))], axis=1))
    x = rng.uniform(1.0, 15.0, 3000)
    y = 7.7 - 2.3 * (x - 1.0) / 14.0 + rng.uniform(-0.4, 0.4, len(x))
    pts = np.concatenate([*pts, np.stack([x, y, rng.normal(70, 4, len(x))], axis=1)])
    a, b = bench.road_shape(pts)
    xs = np.array([10.0, 20.0])
    assert np.abs(a * xs + b * xs**2).max() < 0.2
    seen = bench.seen_lanes(pts)
    for k, y0 in ((2, 1.8), (3, -1.7)):
        assert np.abs(np.interp([2.0, 10.0, 30.0], seen[k][:, 0], seen[k][:, 1]) - y0).max() < 0.16, (k, seen[k])


def test_a_line_whose_far_paint_fades_is_drawn_on_beside_its_neighbour(bench):
    """On a bend, the middle line's paint stops at 30 m while its neighbours' goes on: it is carried on at its
    distance from the nearest neighbour, along the bend (within a label cell at 44 m), not ended at 30 m."""
    rng = np.random.default_rng(12)
    fading = _curved_paint([-1.8], 0.002, rng)
    paint = np.concatenate([_curved_paint([1.7, -5.3], 0.002, rng), fading[fading[:, 0] < 30.0]])
    seen = bench.seen_lanes(paint)
    mid = seen[3]
    assert mid[:, 0].max() > 43.0
    assert abs(np.interp(44.0, mid[:, 0], mid[:, 1]) - _line_y(-1.8, 0.002, 44.0)) < 0.16


def test_a_propagated_lane_under_another_number_is_renumbered(bench):
    """The lanes on screen lie on the paint but under each other's numbers (the car changed lanes): one Shift +
    number swaps them, rather than two redraws."""
    rng = np.random.default_rng(13)
    paint = _bright_paint([(1, 46, 1.7, 0, 62), (1, 46, -1.8, 0, 60)], rng)
    seen = bench.seen_lanes(paint)
    swapped = {3: [[0.5, 1.72], [45.5, 1.72]], 2: [[0.5, -1.78], [45.5, -1.78]]}
    assert bench.sighted_plan(swapped, 0, seen, paint) == [("key", "3"), ("key", "Shift+Digit2"), ("key", "s")]


def test_a_propagated_lane_on_paint_the_labeller_missed_is_left_alone(bench):
    """A lane on screen that lies on paint all along is kept though the labeller did not pick its line out this
    frame; one on no paint is deleted."""
    rng = np.random.default_rng(14)
    lines = [(1, 46, 1.7, 0, 62), (1, 46, -1.8, 0, 60)]
    seen = bench.seen_lanes(_bright_paint(lines, rng))
    paint = _bright_paint([*lines, (1, 46, -5.3, 0, 60)], rng)
    lanes = {2: [[0.5, 1.7], [45.5, 1.7]], 3: [[0.5, -1.8], [45.5, -1.8]], 4: [[0.5, -5.3], [45.5, -5.3]]}
    assert bench.sighted_plan(lanes, 2, seen, paint) == [("key", "s")]
    lanes[5] = [[0.5, -8.0], [45.5, -8.0]]  # nothing painted there
    assert bench.sighted_plan(lanes, 2, seen, paint) == [("key", "5"), ("key", "Delete"), ("key", "s")]


@pytest.mark.slow  # a few seconds alone: the zoo's look-up imports torch
def test_ckpt_takes_a_zoo_name_and_a_bad_one_is_a_usage_error(bench, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["bench_labelling.py", "--ckpt", "no-such-model"])
    with pytest.raises(SystemExit) as exc:
        bench.main()
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "--ckpt no-such-model: checkpoint not found" in err and "sim-drives" in err


def test_a_propagated_lane_on_its_paint_is_kept_beside_a_smear_under_the_line_seen(bench):
    """The accumulated view smears far paint: where the line seen runs 0.3 m beside the paint, on a smear of it, a
    lane on screen that lies on the paint itself (and within two cells of the line seen) is kept, not dragged."""
    rng = np.random.default_rng(11)
    paint = _bright_paint([(1, 46, 1.7, 0, 62), (30, 38, 2.07, 0, 62), (30, 38, 2.07, 0, 62)], rng)
    verts = np.array([[0.5, 1.7], [28.0, 1.7], [30.0, 2.0], [38.0, 2.0], [40.0, 1.7], [45.5, 1.7]])
    screen = np.array([[0.5, 1.7], [45.5, 1.7]])
    assert bench._mend(screen, verts, paint) == []


def test_a_propagated_lane_short_of_the_view_side_has_its_end_dragged(bench):
    """On a bend a lane leaves at the view's side; the propagated one, cut there a frame before, stops 1.8 m short in
    x but 2 m short along the road: its end is dragged to where the line seen leaves the view."""
    rng = np.random.default_rng(12)
    x = np.arange(1.0, 35.0, 0.15)
    y = 1.7 - 0.006 * x**2
    paint = np.stack([x, y + rng.normal(0, 0.02, len(x)), rng.normal(62, 4, len(x))], axis=1)
    vx = np.arange(0.5, 35.0, 2.0)
    verts = np.stack([np.append(vx, 34.9), 1.7 - 0.006 * np.append(vx, 34.9) ** 2], axis=1)
    sx = np.append(np.arange(0.5, 33.0, 4.0), 33.1)
    screen = np.stack([sx, 1.7 - 0.006 * sx**2], axis=1)
    plan = bench._mend(screen, verts, paint)
    assert plan is not None and [kind for kind, _ in plan] == ["drag"]
    (_, (src, dst)) = plan[0]
    assert src == tuple(screen[-1]) and np.hypot(dst[0] - 34.9, dst[1] - verts[-1, 1]) < 0.05


def test_a_line_that_begins_far_inside_a_lane_is_no_lane(bench):
    """Bright paint that begins at 30 m between two lanes 3.4 m apart (an arrow, a car's edge) runs within a lane:
    no lane of its own, however long it is."""
    rng = np.random.default_rng(13)
    paint = _bright_paint([(1, 46, -3.6, 0, 62), (1, 46, -7.0, 0, 60), (1, 46, 0.0, 0, 60), (30, 46, -5.2, 0, 62)], rng)
    seen = bench.seen_lanes(paint)
    assert len(seen) == 3 and all(abs(v[:, 1].mean() + 5.2) > 1.0 for v in seen.values())


def test_a_propagated_lane_two_cells_off_the_line_seen_where_other_paint_lies_is_mended(bench):
    """Where the line's paint fades (past 30 m) a propagated lane that runs 0.4 m off the line seen, over other
    bright dots there (which it lies on), is off: it is mended (drags, cheaper than a redraw) or redrawn, not kept."""
    rng = np.random.default_rng(14)
    paint = _bright_paint([(1, 30, 1.7, 0, 62), (30, 46, 2.1, 0, 62)], rng)
    verts = np.array([[0.5, 1.7], [45.5, 1.7]])
    screen = np.array([[0.5, 1.7], [30.5, 1.7], [31.5, 2.1], [45.5, 2.1]])
    assert bench._mend(screen, verts, paint) != []


def _bars(xs, y_lo, y_hi, value, rng):
    """A crossing's bars: stripes 0.4 m wide across the road from ``y_lo`` to ``y_hi`` at each x of ``xs``."""
    pts = []
    for x0 in xs:
        gx, gy = np.meshgrid(np.arange(x0, x0 + 0.4, 0.12), np.arange(y_lo, y_hi, 0.12))
        pts.append(np.stack([gx.ravel(), gy.ravel(), rng.normal(value, 4, gx.size)], axis=1))
    return np.concatenate(pts)


def test_a_crossings_bars_are_no_lane_paint(bench):
    """A crossing at 24-30 m: bars across the road from lane 2's line to lane 3's, bright as paint. They do not
    pull the lines off their course (a lane past the crossing within a label cell), and only the bars' dots are
    taken for paint across the road."""
    rng = np.random.default_rng(21)
    lines = _bright_paint([(1, 46, 1.7, 0.02, 62), (1, 46, -1.8, 0.02, 60), (1, 46, -5.3, 0.02, 60)], rng)
    lines = lines[(lines[:, 0] < 22) | (lines[:, 0] > 32) | (rng.uniform(size=len(lines)) < 0.15)]  # worn there
    bars = _bars(np.arange(24.0, 30.0, 1.0), -1.6, 1.5, 70, rng)
    across = bench._across(np.concatenate([lines, bars]))
    assert across[len(lines) :].all() and across[: len(lines)].mean() < 0.05
    seen = bench.seen_lanes(np.concatenate([lines, bars]))
    assert sorted(seen) == [2, 3, 4]
    for k, y in ((2, 1.7), (3, -1.8)):
        xs = np.array([20.0, 27.0, 35.0, 44.0])
        assert np.abs(np.interp(xs, seen[k][:, 0], seen[k][:, 1]) - (y + 0.02 * (xs - 1))).max() < bench.CELL_Y_M


def test_a_line_that_tapers_out_beside_the_car_is_drawn_along_its_paint(bench):
    """A lane that opens at the road's right: its outer line leaves lane 3's at the car and runs out at an angle
    (-0.14) to -5 m at 20 m, then along the road. A dim kerb runs straight on beside the car at the line's later
    offset: lane 4 follows the bright line to the view's near edge, not the kerb."""
    rng = np.random.default_rng(22)
    lines = [
        (1, 46, 1.7, 0, 62),
        (1, 46, -1.8, 0, 60),
        (8, 20, -3.3, -0.14, 60),
        (20, 46, -5.0, 0, 60),
        (1, 18, -5.0, 0, 30),
    ]
    seen = bench.seen_lanes(_bright_paint(lines, rng))
    four = seen[4]
    assert four[:, 0].min() < 1.0 and four[:, 0].max() > 45.0
    xs = np.array([2.0, 10.0, 16.0, 30.0, 44.0])
    want = np.where(xs < 20, -3.3 - 0.14 * (xs - 8), -5.0)
    assert np.abs(np.interp(xs, four[:, 0], four[:, 1]) - want).max() < 0.2, four


def test_a_lane_that_ends_ahead_has_its_line_run_into_its_neighbours(bench):
    """A lane that ends at the road's left: its outer line (lane 0) runs straight to 24 m, then at an angle (-0.2)
    into lane 1's line at 39 m, and there is no paint straight on. Lane 0 follows it there and ends on lane 1, not
    carried on straight to the view's edge."""
    rng = np.random.default_rng(23)
    lines = [
        (1, 46, 5.0, 0, 62),
        (1, 46, 1.7, 0, 62),
        (1, 46, -1.8, 0, 60),
        (1, 24, 8.0, 0, 62),
        (24, 39, 8.0, -0.2, 62),
    ]
    seen = bench.seen_lanes(_bright_paint(lines, rng))
    zero = seen[0]
    xs = np.array([10.0, 20.0, 30.0, 36.0])
    want = np.where(xs < 24, 8.0, 8.0 - 0.2 * (xs - 24))
    assert np.abs(np.interp(xs, zero[:, 0], zero[:, 1]) - want).max() < 0.2, zero
    assert zero[:, 0].max() < 42.0  # it ends where it meets lane 1's line


def test_a_lane_that_merges_beside_the_car_is_a_lane_of_its_own_to_where_it_meets(bench):
    """A lane at the road's right merges into the ego lane's: its line comes in at an angle (0.1) from -3.3 m at
    8 m and meets lane 3's line at 20 m. It is lane 4 from the view's near edge to there; lane 3 keeps its course."""
    rng = np.random.default_rng(24)
    lines = [(1, 46, 1.7, 0, 62), (1, 46, -1.8, 0, 62), (8, 19.5, -3.0, 0.1, 62)]
    seen = bench.seen_lanes(_bright_paint(lines, rng))
    assert sorted(seen) == [2, 3, 4]
    four, three = seen[4], seen[3]
    xs = np.array([2.0, 10.0, 16.0])
    assert np.abs(np.interp(xs, four[:, 0], four[:, 1]) - (-3.0 + 0.1 * (xs - 8))).max() < 0.2, four
    assert four[:, 0].min() < 1.0 and 18.0 < four[:, 0].max() < 22.0
    assert np.abs(np.interp([10.0, 30.0], three[:, 0], three[:, 1]) + 1.8).max() < bench.CELL_Y_M


def test_a_lane_that_merges_is_its_own_with_a_line_beyond_it_across_a_lane(bench):
    """The merging lane of test_a_lane_that_merges_beside_the_car_is_a_lane_of_its_own_to_where_it_meets with a
    line 4 m beyond it (the road's edge, another lane's line): the taper is still lane 4, that line lane 5."""
    rng = np.random.default_rng(24)
    lines = [(1, 46, 1.7, 0, 62), (1, 46, -1.8, 0, 62), (8, 19.5, -3.0, 0.1, 62), (1, 46, -7.0, 0, 62)]
    seen = bench.seen_lanes(_bright_paint(lines, rng))
    assert sorted(seen) == [2, 3, 4, 5]
    xs = np.array([2.0, 10.0, 16.0])
    assert np.abs(np.interp(xs, seen[4][:, 0], seen[4][:, 1]) - (-3.0 + 0.1 * (xs - 8))).max() < 0.2, seen[4]
    assert np.abs(np.interp([10.0, 30.0], seen[5][:, 0], seen[5][:, 1]) + 7.0).max() < bench.CELL_Y_M


def test_a_trace_that_zigzags_across_the_view_is_no_lane(bench):
    """A lane line runs within 56 degrees of the car's heading: a trace through scattered dots that jumps 4 m across
    in a metre is no lane; the last few centimetres of a line that ends on another are (seen on a drive:
    tests/app/test_bench_sighted.py)."""
    assert bench._smooth(np.array([[0.2, -1.7], [20.0, -1.9], [45.9, -3.0]]))
    assert bench._smooth(np.array([[0.2, 7.8], [14.2, 8.1], [38.06, 5.52], [38.06, 5.43]]))
    assert not bench._smooth(np.array([[0.2, -10.5], [18.2, -4.7], [27.2, -2.8], [28.2, -7.1], [36.2, 1.7]]))


def test_specks_in_a_row_are_no_lane(bench):
    """Fourteen bright specks in a row 3.5 m beyond the road's last line, one or so a metre over 23 m (a kerb's
    stray returns, a car's): no metre holds paint, so no lane (seed 99 drew one: lane 5)."""
    rng = np.random.default_rng(28)
    lines = _bright_paint([(1, 46, 1.7, 0, 62), (1, 46, -1.8, 0, 62), (1, 46, -5.3, 0, 62)], rng)
    xs = np.array([3.2, 5.5, 8.4, 11.6, 13.3, 16.8, 19.1, 21.7, 24.4, 26.2, 2.9, 12.1, 20.3, 25.8])
    specks = np.stack([xs, -8.8 + rng.normal(0, 0.04, len(xs)), np.full(len(xs), 50.0)], axis=1)
    assert sorted(bench.seen_lanes(np.concatenate([lines, specks]))) == [2, 3, 4]


def test_a_vertex_dragged_again_is_one_drag(bench):
    """Seed 20's third propagated frame (the dots near lane 2, the lane on screen, the lane seen; from the browser
    bench's dump): its far end on a sharp bend is mended by dragging one vertex four times a little further each
    time, which a person does in one drag to where it ends: three drags, not six, and the same lane after."""
    case = np.load(Path(__file__).parent / "data" / "sighted_drags_seed20.npz")
    screen, seen, pts = case["screen"], case["seen"], case["pts"]
    drags = bench._mend(screen, seen, pts)
    assert drags is not None and len(drags) == 3, drags
    srcs = [tuple(np.round(src, 4)) for _, (src, _) in drags]
    assert len(set(srcs)) == len(srcs)  # each vertex once
    moved = screen.copy()
    for _, (src, dst) in drags:
        moved[np.argmin(np.hypot(*(moved - np.asarray(src)).T))] = dst
    assert bench._judge(moved, seen, pts)[0] == 0.0  # mended all the way


def _bend_case():
    """Paint of a lane line that bends 0.7 m across 22 m (a merging lane's line beside the car), the line seen on
    it, and a propagated lane of two vertices that cuts the bend: its ends on the paint, its middle 0.7 m off."""
    rng = np.random.default_rng(21)
    curve = lambda x: -3.9 + 0.25 * x - 0.006 * x**2
    x = np.arange(0.5, 22.5, 0.15)
    paint = np.stack([x, curve(x) + rng.normal(0, 0.02, len(x)), rng.normal(62, 4, len(x))], axis=1)
    vx = np.arange(0.5, 22.6, 2.0)
    return paint, np.stack([vx, curve(vx)], axis=1), np.array([[0.5, curve(0.5)], [22.5, curve(22.5)]]), curve


def _apply(screen, plan):
    """The lane after the plan, as the editor applies it (bench_sighted.act_offline)."""
    spec = importlib.util.spec_from_file_location("bench_sighted", BENCH.parent / "bench_sighted.py")
    sighted = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sighted)
    return sighted.act_offline({2: screen}, 2, plan)[2]


def test_a_propagated_lane_that_cuts_a_bend_gets_a_vertex_put_in_not_a_redraw(bench):
    """The lane has no vertex where it is off: a click on its segment puts one in there and a drag moves it onto the
    paint (three actions or fewer in all), cheaper than deleting it and clicking its seven vertices again; afterwards
    it lies within a label cell of the paint all along."""
    paint, verts, screen, curve = _bend_case()
    plan = bench._mend(screen, verts, paint)
    assert plan is not None and 2 <= len(plan) <= 3 < 1 + len(verts), plan
    kinds = [kind for kind, _ in plan]
    i = kinds.index("click")
    on = np.asarray(plan[i][1])
    assert kinds[i + 1] == "drag" and np.allclose(plan[i + 1][1][0], on)  # the vertex put in is what is dragged
    assert abs(on[1] - np.interp(on[0], screen[:, 0], screen[:, 1])) < 1e-9  # clicked on the segment
    xs = np.arange(1.0, 22.0, 0.5)
    before = np.abs(np.interp(xs, screen[:, 0], screen[:, 1]) - curve(xs)).max()
    after = _apply(screen, plan)
    assert np.abs(np.interp(xs, after[:, 0], after[:, 1]) - curve(xs)).max() < min(bench.SEEN_TOL_M, before / 2)


def test_a_mend_moves_the_lane_across_after_its_drags(bench):
    """A lane two cells off its paint with its far end bent away as well: the end is dragged where the lane's shape
    wants it, then the whole lane moved across (dragged after the move, the end would stay two cells off)."""
    rng = np.random.default_rng(22)
    paint = _bright_paint([(1, 46, 1.7, 0, 62)], rng)
    verts = np.stack([np.arange(0.5, 46.0, 5.0), np.full(10, 1.7)], axis=1)
    screen = np.array([[0.5, 1.38], [20.0, 1.38], [45.5, 2.1]])
    plan = bench._mend(screen, verts, paint)
    assert plan is not None and [kind for kind, _ in plan] == ["drag", "key", "key"], plan
    after = _apply(screen, plan)
    assert np.abs(after[:, 1] - 1.7).max() < bench.CELL_Y_M


def test_a_line_of_dim_dots_alone_does_not_run_along_the_road(bench):
    """Whether a line runs along the road is judged by its bright dots; a line with none is not judged to (no
    median of nothing passing for one)."""
    x = np.arange(1.0, 30.0, 0.5)
    dim = np.stack([x, np.full(len(x), -1.8), np.full(len(x), 34.0)], axis=1)
    assert not bench._runs_along(x, np.zeros(len(x)), dim)
    assert bench._runs_along(x, np.zeros(len(x)), dim + [0.0, 0.0, 30.0])


def test_a_dim_line_that_leaves_a_lane_far_away_is_no_lane(bench):
    """The branch of test_a_line_that_branches_off_is_a_lane_of_its_own as dim as a kerb (a median of 34 of 255)
    but for a bright stretch at 30-38 m (where a line that begins far away is looked for) is no lane: only paint
    opens a lane."""
    rng = np.random.default_rng(4)
    lines = [(1, 46, 1.7, 0, 62), (1, 46, -1.8, 0, 60), (1, 46, -4.4, 0, 60)]
    lines += [(22, 30, -4.6, -0.06, 34), (30, 38, -5.08, -0.06, 60), (38, 46, -5.56, -0.06, 34)]
    assert sorted(bench.seen_lanes(_bright_paint(lines, rng))) == [2, 3, 4]


def test_a_dashed_line_whose_first_dash_lies_ahead_is_drawn_to_the_car_under_its_number(bench):
    """The ego lane's right line is dashed (3 m of paint, 5 m gaps) and its first dash seen begins at 16 m (a
    highway's gaps are 12 m): it is drawn on to the view's near edge and is lane 3, the line beyond it lane 4 (not
    taken for a line that begins far away and numbered outward of it)."""
    rng = np.random.default_rng(25)
    lines = [(1, 46, 1.7, 0, 62), (1, 46, -5.3, 0, 60)] + [(x, x + 3, -1.8, 0, 60) for x in (16, 24, 32, 40)]
    seen = bench.seen_lanes(_bright_paint(lines, rng))
    assert sorted(seen) == [2, 3, 4]
    assert seen[3][:, 0].min() < 1.0 and np.abs(np.interp([2.0, 30.0], *seen[3].T) + 1.8).max() < bench.CELL_Y_M
    assert abs(np.interp(20.0, *seen[4].T) + 5.3) < bench.CELL_Y_M


def test_a_line_whose_paint_stops_is_not_led_off_the_road_by_stray_dots(bench):
    """Lane 2's paint stops at 24 m; past it a few stray dots rise away at 7 degrees (a car's, a sign's) while the
    other lines run on straight. Lane 2 goes on along the road, not up the stray dots."""
    rng = np.random.default_rng(27)
    lines = [(1, 46, 5.2, 0, 62), (1, 24, 1.7, 0, 62), (1, 46, -1.8, 0, 60), (1, 46, -5.3, 0, 60)]
    paint = _bright_paint(lines, rng)
    xs = np.arange(24.5, 34.0, 0.5)
    stray = np.stack([xs, 1.7 + 0.12 * (xs - 24) + rng.normal(0, 0.03, len(xs)), np.full(len(xs), 55.0)], axis=1)
    seen = bench.seen_lanes(np.concatenate([paint, stray]))
    assert np.abs(np.interp([30.0, 40.0], *seen[2].T) - 1.7).max() < bench.CELL_Y_M, seen[2]


@pytest.mark.slow  # ~3 s: the app in a browser
@pytest.mark.browser
def test_the_bench_drags_a_vertex_on_the_images_near_edge(bench, browser, tree):
    """A lane's vertex at x = 0 lies on the editor's border when the image fills the canvas's height (1600 x 1000):
    the bench grabs it from inside the canvas, as a person does, and it moves (a press on the border itself is not
    the canvas's: every such drag of the propagated frames had been lost)."""
    from tests.app.test_browser_views import open_app

    with open_app(browser, tree) as pg:
        pg.click("#tabs button[data-view=label]")
        pg.evaluate(
            "() => { const e = window.klane.editor; e.lane = 2; e.mode = 'continue';"
            " e.lanes[2] = [e.fromMetres([0.0, 1.7]), e.fromMetres([20.0, 1.7])]; e.draw(); }"
        )
        box = pg.locator("#label-canvas").bounding_box()
        edge = pg.evaluate("() => window.klane.editor.toScreen(window.klane.editor.fromMetres([0.0, 1.7]))")
        assert edge[1] >= box["height"] - 1  # the vertex sits on the canvas's lower border
        bench.drag_metres(pg, (0.0, 1.7), (0.0, 1.2))
        lanes, _, _ = bench.read_state(pg)
        near = min(lanes[2], key=lambda p: p[0])
        assert abs(near[1] - 1.2) < 0.1 and near[0] < 0.1, lanes[2]  # a screen pixel is 5 cm; dropped one in


def test_a_line_that_swings_off_the_roads_course_is_left_out_of_its_fit(bench):
    """Three lane lines bend alike (their paint to 30 m) and a fourth swings away from them with paint all along (an
    S-shaped edge line, a taper): it does not run along the road, so the course is fitted to the three again without
    it, and they keep their offsets and the bend to 46 m (with it, the cubic followed it: 16 m off at 46 m)."""
    rng = np.random.default_rng(3)

    def line(f, x_to):
        x = np.arange(1.0, x_to, 0.15)
        return np.stack([x, f(x) + rng.normal(0, 0.02, len(x)), rng.normal(62, 4, len(x))], axis=1)

    bend = 0.003
    paints = [line(lambda x, d=d: d + bend * x**2, 30.0) for d in (5.1, 1.7, -1.7)]
    paints.append(line(lambda x: -5.1 + bend * x**2 - 0.0002 * x**3, 46.0))
    (a1, a2, a3), offsets = bench.road_course(paints)
    assert offsets[3] is None and np.allclose(offsets[:3], [5.1, 1.7, -1.7], atol=0.05), offsets
    assert abs(a1 * 46 + a2 * 46**2 + a3 * 46**3 - bend * 46**2) < 0.3


def test_a_frame_left_unsaved_counts_as_one_without_lanes(bench, tree):
    """A frame the sighted labeller saw no lane on is left unsaved (the app has nothing to save): scored, it is a
    label without lanes (every true cell missed, none drawn), not a crash on the missing file."""
    import klane.io
    from tests.app.tree import TS

    index = klane.io.DatasetIndex(tree)
    label = klane.io.read_label(index.frame(TS["train_a"]).paths["label"])
    truth = {TS["train_a"]: label, TS["unlabelled"]: label}
    saved, unsaved = bench.saved_range_counts(tree, truth)
    assert all(fp == fn == 0 < tp for tp, fp, fn in saved.values())
    assert all(tp == fp == 0 < fn for tp, fp, fn in unsaved.values())
    assert bench.saved_f1(tree, truth) == [1.0, 0.0]


def test_the_roads_heading_is_the_cars_own_roads_not_a_merging_lane_and_its_kerbs_at_the_side(bench):
    """A thick merging line and the kerb beside it, 7.6 and 11 m to the left, bend away together over 24 m of dense
    paint; the car's own lane lines (dashed) and a solid line on the right run straight on. A person reads the
    road's heading from the road the car is on: the lines beside the car weigh more than lines far to the side, so
    the heading is straight (it followed the pair: 1.5 m off within 24 m; held-out seed 215)."""
    rng = np.random.default_rng(31)

    def line(f, x_to, step, width=0.1, dashed=False):
        x = np.arange(1.0, x_to, step)
        if dashed:
            x = x[(x % 8.0) < 3.0]
        return np.stack([x, f(x) + rng.normal(0, width, len(x)), rng.normal(62, 4, len(x))], axis=1)

    pts = np.concatenate(
        [
            line(lambda x: 7.6 - 0.02 * x - 0.00175 * x**2, 24.0, 0.05, width=0.12),
            line(lambda x: 11.0 - 0.015 * x - 0.002 * x**2, 23.0, 0.08),
            line(lambda x: -8.0 + 0 * x, 24.0, 0.06),
            line(lambda x: 1.6 + 0 * x, 24.0, 0.1, width=0.03, dashed=True),
            line(lambda x: -1.5 + 0 * x, 24.0, 0.1, width=0.03, dashed=True),
        ]
    )
    a, b = bench.road_shape(pts)
    assert abs(a * 24.0 + b * 24.0**2) < 0.3, (a, b)
