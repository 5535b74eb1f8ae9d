"""bench/bench_sighted.py: the sighted labeller's lanes on the app's accumulated view without a browser, and the
replay of the frames the browser bench dumps."""

from __future__ import annotations

import importlib.util
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from klane.geometry import labels as L

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_sighted", ROOT / "bench" / "bench_sighted.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _run(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    cmd = [sys.executable, "bench/bench_sighted.py", *args]
    return subprocess.run(cmd, check=False, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--seeds", "7,x"], "--seeds 7,x: expected comma-separated integers"),
        (["--span", "0"], "--span 0: expected 1 to 10 frames each side"),
        (["--frames", "0"], "--frames 0: expected at least 1"),
    ],
)
def test_bad_options_are_usage_errors(bench, monkeypatch, capsys, args, message):
    monkeypatch.setattr(sys, "argv", ["bench_sighted.py", *args])
    with pytest.raises(SystemExit) as exc:
        bench.main()
    assert exc.value.code == 2 and message in capsys.readouterr().err


def test_an_existing_json_or_an_empty_replay_folder_is_refused_before_the_work(bench, monkeypatch, capsys, tmp_path):
    out = tmp_path / "figures.json"
    out.write_text("{}")
    monkeypatch.setattr(sys, "argv", ["bench_sighted.py", "--json", str(out)])
    with pytest.raises(SystemExit) as exc:
        bench.main()
    assert exc.value.code == 2 and "the file exists (--overwrite replaces it)" in capsys.readouterr().err
    assert out.read_text() == "{}"
    monkeypatch.setattr(sys, "argv", ["bench_sighted.py", "--replay", str(tmp_path)])
    with pytest.raises(SystemExit) as exc:
        bench.main()
    assert exc.value.code == 2 and "expected a folder of the bench's .npz frames" in capsys.readouterr().err


def test_view_points_take_the_dots_the_page_takes(bench):
    """The page's rule (PAINT_JS): red or green above 24 and not grey; the brightness is the larger of the two."""
    rgb = np.zeros((1152, 576, 3), np.uint8)
    rgb[10, 10] = (90, 0, 0)  # a red dot
    rgb[100, 200] = (0, 60, 10)  # a green one
    rgb[300, 300] = (40, 40, 40)  # grey: the page's grid or text, no dot
    rgb[400, 400] = (20, 0, 0)  # too dark
    pts = bench.view_points(rgb)
    assert sorted(pts[:, 2].tolist()) == [60.0, 90.0]
    assert bench.view_points(np.zeros((1152, 576, 3), np.uint8)).shape == (0, 3)


def test_act_offline_applies_the_editors_keys(bench):
    lanes = {2: [[0.0, 1.7], [40.0, 1.7]], 3: [[0.0, -1.8], [40.0, -1.8]]}
    after = bench.act_offline(
        lanes,
        2,
        [("key", ","), ("key", "3"), ("key", "Shift+Digit4"), ("key", "2"), ("key", "Delete"), ("click", (1.0, 1.6))],
    )
    assert sorted(after) == [2, 4]
    assert np.allclose(after[4][:, 1], -1.8)  # lane 3 moved to number 4 (a swap with none)
    assert np.allclose(after[2], [[1.0, 1.6]])  # lane 2 moved a cell, deleted, then begun again
    dragged = bench.act_offline(lanes, 3, [("drag", ((40.0, -1.8), (40.0, -2.5)))])
    assert np.allclose(dragged[3], [[0.0, -1.8], [40.0, -2.5]]) and np.allclose(dragged[2][:, 1], 1.7)


def test_act_offline_puts_a_click_on_a_segment_into_it(bench):
    """As the editor does: a click on the selected lane's segment puts a vertex in there (then dragged like any
    other); a click beyond the lane's end adds one at the end."""
    lanes = {2: [[0.0, 1.7], [20.0, 1.7], [40.0, 2.1]]}
    actions = [("click", (30.0, 1.9)), ("drag", ((30.0, 1.9), (30.0, 1.6))), ("click", (44.0, 2.2))]
    after = bench.act_offline(lanes, 2, actions)
    assert np.allclose(after[2], [[0.0, 1.7], [20.0, 1.7], [30.0, 1.6], [40.0, 2.1], [44.0, 2.2]])


def _dump(folder: Path, name: str, lanes: dict, truth_lanes: dict, pts: np.ndarray) -> None:
    label = L.rasterize_polylines({k: np.asarray(v) for k, v in truth_lanes.items()})
    from klane.app.editing import editable_polylines

    verts, _ = editable_polylines(label)
    buf = io.BytesIO()
    np.savez(
        buf,
        pts=pts,
        selected=2,
        lanes=json.dumps(lanes),
        grid=L.grid_of(label),
        verts=json.dumps({k: v.tolist() for k, v in verts.items()}),
    )
    (folder / f"{name}.npz").write_bytes(buf.getvalue())


def test_replay_mends_a_lane_that_is_off_its_paint(bench, tmp_path):
    """A dumped propagated frame whose lane 3 lies 0.5 m off its paint: the replayed plan acts on it and leaves it
    done (F1 up from below 0.5 to at least 0.95), lane 2 (on its paint) untouched."""
    rng = np.random.default_rng(1)
    rows = []
    for y in (1.7, -1.8):
        x = np.arange(1.0, 46.0, 0.15)
        rows.append(np.stack([x, y + rng.normal(0, 0.02, len(x)), np.full(len(x), 62.0)], axis=1))
    truth = {2: [[0.5, 1.7], [45.5, 1.7]], 3: [[0.5, -1.8], [45.5, -1.8]]}
    screen = {2: [[0.5, 1.7], [45.5, 1.7]], 3: [[0.5, -2.3], [45.5, -2.3]]}
    _dump(tmp_path, "propagated-accum-1", screen, truth, np.concatenate(rows))
    (row,) = bench.replay(tmp_path)
    before, _, after = row["lanes"][3]
    assert row["actions"] >= 1 and before < 0.5 and after >= 0.95
    assert row["lanes"][2][0] == row["lanes"][2][2] == 1.0


@pytest.mark.slow  # ~10 s: synthesises a 2-frame sequence and renders its accumulated views
def test_the_bench_runs_as_the_docs_write_it(tmp_path):
    out = tmp_path / "figures.json"
    run = _run("--seeds", "7", "--frames", "2", "--json", str(out))
    assert run.returncode == 0, run.stderr[-2000:]
    assert "seed 7: conf F1 near" in run.stdout
    figures = json.loads(out.read_text())["7"]
    assert len(figures["frames"]) == 2 and figures["near"] > 0.9  # the straight road's near range is seen
    assert _run("--seeds", "7", "--frames", "2", "--json", str(out)).returncode == 2  # not overwritten unasked


@pytest.mark.slow
def test_a_lane_that_opens_beside_the_car_leaves_the_ego_lanes_line_seen(bench, tmp_path):
    """Seed 31's first frame on the accumulated view: a lane opens on the right beside the car, its line leaving the
    ego lane's right line at an angle, and the right line shows paint only at 14-19 m near the car. Both lines are
    seen (the right line was lost to the opening one, its offset along the road within 2.5 m of it: lane 3's F1 was
    0), each within the goal's reach."""
    row = bench.score_seed(tmp_path, 31, 6, 3)[0]
    assert row["lanes"][3] >= 0.9, row
    assert row["near"] >= 0.85 and row["far"] >= 0.9, row


@pytest.mark.slow
def test_a_trace_through_scattered_dots_is_no_lane(bench, tmp_path):
    """Seed 44's fifth frame: 23 scattered dots right of the road, seeded as a line beside a thick smear, were traced
    into a lane that zigzags 4 m across in a metre (and lane 4 with it); no lane seen runs steeper than a lane line."""
    from bench.bench_labelling import _smooth, make_sequence, seen_lanes
    from klane.app.state import AppState

    root, order, _ = make_sequence(tmp_path / "seed-44", 6, 44)
    state = AppState(root)
    seen = seen_lanes(bench.view_points(bench.frame_view(state, state.record(order[4]), 3)))
    assert seen and all(_smooth(v) for v in seen.values()), seen


@pytest.mark.slow
def test_a_line_is_drawn_on_past_its_paint_as_its_last_metres_run(bench, tmp_path):
    """Seed 11's fourth frame: the ego lane's left line shows paint to 23 m (a crossing and a car ahead) and a few
    stray dots a few tenths off it to 28 m. Beyond its paint it keeps the offset its last 6 m show, not its last
    metre's: the far range scores 0.91 (held at the strays' offset, 0.84)."""
    row = bench.score_seed(tmp_path, 11, 6, 3)[3]
    assert row["far"] >= 0.88 and row["near"] >= 0.95, row


@pytest.mark.slow
def test_a_line_with_dim_strays_at_its_end_runs_along_the_road(bench, tmp_path):
    """Seed 63's second frame: the ego lane's right line has dense paint to 23 m, then a few dim dots of a crossing's
    bar ends 0.4-0.9 m off it (weighed like the dense paint, every 4 m alike, they pulled its distance to the road's
    course 0.2 m, so it was not seen to run along the road and the trace bent off through them: lane 3's F1 0.43).
    Judged by its own bright paint it runs along the road, round the bend with its neighbours."""
    row = bench.score_seed(tmp_path, 63, 6, 3)[1]
    assert row["lanes"][3] >= 0.9 and row["far"] >= 0.85, row
