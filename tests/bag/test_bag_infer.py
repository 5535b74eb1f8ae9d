"""klane infer --bag: a drive's clouds predicted and streamed into a new bag with their lane markers."""

from __future__ import annotations

import os

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

import klane.io as kio
from klane.bag import export_bag
from klane.cli import main
from klane.io.lanes import prediction_runs


@pytest.mark.slow  # ~4 s: the heuristic on two clouds, twice
def test_infer_bag_writes_the_clouds_and_the_heuristics_lanes(sim_tree, tmp_path, monkeypatch, capsys):
    from klane.predict.predictor import HeuristicPredictor

    monkeypatch.chdir(tmp_path)
    export_bag(sim_tree, tmp_path / "drive.bag", camera_topic=None)
    assert main(["infer", "--model", "heuristic", "--bag", "drive.bag", "--out", "lanes"]) == 0
    assert "2 clouds" in capsys.readouterr().out
    got: dict[str, list] = {}
    with AnyReader([tmp_path / "lanes"]) as reader:
        for conn, log_ns, raw in reader.messages():
            got.setdefault(conn.topic, []).append((log_ns, reader.deserialize(raw, conn.msgtype)))
    assert len(got["/os_cloud_node/points"]) == 2 and len(got["/klane/lanes"]) == 2
    frames = sorted((f for f in kio.DatasetIndex(sim_tree).frames if f.has("pc")), key=lambda f: f.ts)
    predictor = HeuristicPredictor()
    for frame, (_, array) in zip(frames, got["/klane/lanes"]):
        lanes = prediction_runs(predictor.predict(frame))  # the same cloud, read from the tree's .pcd
        first, *strips = array.markers
        assert first.action == first.DELETEALL and {m.ns for m in array.markers} == {predictor.name}
        assert len(strips) == len(lanes)
        for marker, lane in zip(strips, lanes):
            np.testing.assert_allclose([[p.x, p.y] for p in marker.points], lane.points, atol=1e-9)


def test_infer_bag_refusals_are_one_line(sim_tree, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "drive.bag").write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 100)  # truncated: a header and nothing else
    (tmp_path / "taken").mkdir()
    for argv, what in (
        (["--bag", "missing.bag", "--out", "x.bag"], "missing.bag"),
        (["--bag", "drive.bag"], "--out"),
        (["--bag", "drive.bag", "--out", "taken"], "taken"),
        (["--bag", "drive.bag", "--out", "x.bag"], "drive.bag"),
    ):
        assert main(["infer", "--model", "heuristic", *argv]) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and what in err and "Traceback" not in err, err
    assert sorted(os.listdir(tmp_path)) == ["drive.bag", "taken"]


@pytest.mark.slow  # ~2 s: the predictor loads before the damaged message is reached
def test_a_truncated_message_mid_drive_leaves_nothing(sim_tree, tmp_path, monkeypatch, capsys):
    from klane.bag import BagWriter
    from klane.bag.writer import CLOUD

    monkeypatch.chdir(tmp_path)
    export_bag(sim_tree, tmp_path / "good.bag", camera_topic=None)
    with AnyReader([tmp_path / "good.bag"]) as reader:
        ((conn, log_ns, raw), *_) = list(reader.messages())
    with BagWriter(tmp_path / "drive.bag", "ros1") as bag:
        bag.topic(conn.topic, CLOUD)
        bag.write_raw(conn.topic, log_ns, raw)  # a good cloud, then one cut short
        bag.write_raw(conn.topic, log_ns + 100_000_000, raw[: len(raw) // 3])
    assert main(["infer", "--model", "heuristic", "--bag", "drive.bag", "--out", "out.bag"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "drive.bag" in err and "Traceback" not in err, err
    assert sorted(os.listdir(tmp_path)) == ["drive.bag", "good.bag"]
