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
        assert np.allclose(np.interp([10, 30, 44], v[:, 0], v[:, 1]), y + 0.01 * np.array([10, 30, 44]), atol=0.1)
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
    by 2 cells, one off by a varying amount (its far end bent away) is redrawn."""
    rng = np.random.default_rng(6)
    paint = _bright_paint([(1, 46, 1.7, 0, 62), (1, 46, -1.8, 0, 60)], rng)
    seen = bench.seen_lanes(paint)
    on = {2: [[0.5, 1.72], [45.5, 1.72]], 3: [[0.5, -1.78], [45.5, -1.78]]}
    assert bench.sighted_plan(on, 2, seen, paint) == [("key", "s")]
    off = {2: [[0.5, 1.7 - 0.32], [45.5, 1.7 - 0.32]], 3: on[3]}
    assert bench.sighted_plan(off, 2, seen, paint) == [("key", ","), ("key", ","), ("key", "s")]
    bent = {2: [[0.5, 1.7], [20.0, 1.7], [45.5, 2.3]], 3: on[3]}
    plan = bench.sighted_plan(bent, 2, seen, paint)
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
    """docs/labelling.md's command (two frames, one way, to keep it short): the sighted labeller on the accumulated
    BEV prints its row and the range figures."""
    import os
    import subprocess

    from tests.app.live import browser_available

    if (why := browser_available()) is not None:
        pytest.skip(why)
    root = BENCH.parents[1]
    out = tmp_path / "figures.json"
    cmd = [sys.executable, "bench/bench_labelling.py", "--frames", "2", "--ways", "propagated"]
    cmd += ["--labeller", "sighted", "--views", "accum", "--json", str(out)]
    env = {**os.environ, "PYTHONPATH": str(root / "src")}
    run = subprocess.run(cmd, check=False, cwd=root, env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "propagated+acc" in run.stdout and "conf F1 >= 0.9 against the truth at every range" in run.stdout
    import json

    figures = json.loads(out.read_text())
    assert list(figures["results"]) == ["propagated+acc"] and len(figures["range_counts"]["propagated+acc"]) == 2


def test_a_propagated_lane_on_another_lines_paint_is_redrawn(bench):
    """Lane 2 on screen lies on paint, but on the line the labeller sees as lane 3 (the lanes swapped ids while
    the car changed lanes): it is not kept as lane 2."""
    rng = np.random.default_rng(8)
    paint = _bright_paint([(1, 46, 1.7, 0, 62), (1, 46, -1.8, 0, 60)], rng)
    seen = bench.seen_lanes(paint)
    swapped = {2: [[0.5, -1.8], [45.5, -1.8]], 3: [[0.5, -1.8], [45.5, -1.8]]}
    plan = bench.sighted_plan(swapped, 3, seen, paint)
    assert plan[:2] == [("key", "2"), ("key", "Delete")] and sum(kind == "click" for kind, _ in plan) >= 2


@pytest.mark.slow  # a few seconds alone: the zoo's look-up imports torch
def test_ckpt_takes_a_zoo_name_and_a_bad_one_is_a_usage_error(bench, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["bench_labelling.py", "--ckpt", "no-such-model"])
    with pytest.raises(SystemExit) as exc:
        bench.main()
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "--ckpt no-such-model: checkpoint not found" in err and "sim-drives" in err
