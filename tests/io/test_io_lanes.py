"""Lanes as polylines (klane.io.lanes): the label and prediction rules, runs ordered along the lane, the polyline
file form and its one-line errors; klane.io exports the prediction files the docs name."""

from __future__ import annotations

import json

import numpy as np
import pytest

from klane import labels as L
from klane.errors import InputError
from klane.io.lanes import (
    Lane,
    frame_name,
    label_lanes,
    prediction_lanes,
    prediction_runs,
    read_lanes,
    write_lanes,
)


def test_klane_io_exports_the_prediction_files_the_docs_name(tmp_path):
    from klane.io import read_prediction, write_prediction  # benchmark.md, interfaces.md

    conf = np.zeros((144, 144), np.float32)
    conf[:, 40] = 0.9
    cls = np.where(conf > 0.5, 2, 255).astype(np.uint8)
    path = write_prediction(tmp_path / "000000000000001.npz", conf, cls)
    assert np.array_equal(read_prediction(path)["cls"], cls)


def _two_line_grid() -> np.ndarray:
    """Lane 0 predicted on two lines (cols 30 and 110) in alternating blocks of rows: the zig-zag case."""
    grid = np.full((144, 144), 255, np.uint8)
    for r in range(144):
        grid[r, 30 if (r // 36) % 2 == 0 else 110] = 0
    return grid


@pytest.mark.slow  # scipy.ndimage's first import
def test_runs_follow_each_line_where_one_polyline_per_id_zigzags():
    grid = _two_line_grid()
    conf = np.where(grid != 255, 0.8, 0.1).astype(np.float32)
    per_id = prediction_lanes({"conf": conf, "cls": grid})
    assert len(per_id) == 1 and np.ptp(per_id[0].points[:, 1]) > 10  # sideways by more than 10 m
    runs = prediction_runs({"conf": conf, "cls": grid})
    assert len(runs) == 4 and {lane.id for lane in runs} == {0}
    for lane in runs:
        assert np.ptp(lane.points[:, 1]) == 0 and np.all(np.diff(lane.points[:, 0]) > 0)  # along the lane
        assert len(lane.points) == 36 and lane.score == pytest.approx(0.8)


def test_scores_are_the_mean_conf_of_the_lane_cells():
    grid = np.full((144, 144), 255, np.uint8)
    grid[:, 40] = 2
    conf = np.where(grid != 255, 0.6, 0.0).astype(np.float32)
    conf[:72, 40] = 1.0
    conf[0, 40] = 0.4  # not a lane cell (conf <= 0.5): neither a point nor in the score
    (lane,) = prediction_lanes({"conf": conf, "cls": grid})
    assert len(lane.points) == 143 and lane.score == pytest.approx((71 * 1.0 + 72 * 0.6) / 143)


def test_label_lanes_are_the_cell_centres_per_lane_id():
    label = L.rasterize_polylines({2: [[0, 1.8], [46, 1.6]], 3: [[0, -1.8], [46, -1.9]]})
    lanes = label_lanes(label)
    assert [lane.id for lane in lanes] == [2, 3] and all(lane.score is None for lane in lanes)
    assert np.allclose(lanes[0].points, L.label_to_polylines(label)[2])


def test_frame_names_strip_the_k_lane_cloud_prefix():
    assert frame_name("KLane/train/seq_1/pc/pc_001.pcd") == "001" and frame_name("scan.pcd") == "scan"
    assert frame_name("pc_.pcd") == "pc_"


def test_lane_files_round_trip_one_frame_and_many(tmp_path):
    lanes = [Lane(2, np.array([[1.0, 1.8], [40.0, 1.7]]), 0.75), Lane(3, np.array([[1.0, -1.8], [40.0, -1.9]]))]
    one = read_lanes(write_lanes(tmp_path / "a.json", lanes, model="x"))
    assert [(v.id, v.score) for v in one] == [(2, 0.75), (3, None)] and np.allclose(one[0].points, lanes[0].points)
    many = read_lanes(write_lanes(tmp_path / "b.json", {"001": lanes, "002": []}))
    assert set(many) == {"001", "002"} and many["002"] == []
    data = json.loads((tmp_path / "a.json").read_text())
    assert data["format"] == "klane-lanes" and data["version"] == 1 and data["model"] == "x"


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("{not json", "not a JSON lane file"),
        ('{"lanes": [{"id": 7, "points": [[0, 0]]}]}', "lanes[0].id = 7, expected a lane id 0..5"),
        ('{"lanes": [{"id": 2, "points": [[0, 0, 1]]}]}', "lanes[0].points must be a list"),
        ('{"lanes": [{"id": 2, "points": []}]}', "lanes[0].points must be a list"),
        ('{"lanes": [{"id": 2, "points": [[0, 0]], "score": 1.5}]}', "lanes[0].score = 1.5"),
        ('{"lanes": [{"id": true, "points": [[0, 0]]}]}', "lanes[0].id = True"),
        ('{"frames": [1, 2]}', '"frames" must map frame names'),
        ('{"frames": {"001": {"lanes": 3}}}', "frames['001']: expected {\"lanes\""),
        ("[]", 'expected {"lanes"'),
    ],
)
def test_bad_lane_files_are_named_in_one_line(tmp_path, content, message):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(InputError, match="bad.json") as err:
        read_lanes(path)
    assert message in str(err.value) and "\n" not in str(err.value)
