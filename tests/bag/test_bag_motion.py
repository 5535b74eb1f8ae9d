"""Ego motion of an imported drive (klane.bag.motion): /tf or --pose-topic, else estimated from the clouds."""

from __future__ import annotations

import itertools
import math
import shutil
from types import SimpleNamespace as NS

import numpy as np
import pytest

from klane.bag import ImportConfig, export_bag, import_bag
from klane.bag.motion import EgoMotion
from klane.cli import main
from klane.io.poses import poses_path, read_poses, relative_pose
from tests.bag.bags import drive, write_bag

CONDITIONS = ("urban", "daylight")


@pytest.fixture(scope="module")
def drive_tree(tmp_path_factory):
    """Six K-Lane-Sim frames of one urban sequence with the simulator's true poses, no camera."""
    from klane.sim import generate

    return generate(tmp_path_factory.mktemp("drive") / "KLane", frames=6, seed=0, preset="small", camera=False)


def _steps(poses, order):
    """(along, across m, yaw deg) of every step between consecutive frames."""
    out = []
    for a, b in itertools.pairwise(order):
        m = relative_pose(poses[a], poses[b])
        out.append((m[0, 2], m[1, 2], math.degrees(math.atan2(m[1, 0], m[0, 0]))))
    return np.array(out)


def _import(bag, out, **kw):
    return import_bag(bag, out, ImportConfig(conditions=CONDITIONS, camera_topic=None, **kw))


@pytest.mark.slow  # ~3 s
def test_tf_of_an_exported_drive_comes_back(drive_tree, tmp_path, monkeypatch, capsys):
    truth = read_poses(poses_path(drive_tree, "seq_1"))
    export_bag(drive_tree, tmp_path / "drive", fmt="ros2-mcap")
    monkeypatch.chdir(tmp_path)  # as a user types it, relative paths from the folder
    argv = ["import-bag", "drive", "back", "--conditions", "urban,daylight", "--no-camera", "--pose-topic", "/tf"]
    assert main(argv) == 0
    assert "ego motion from /tf (odom -> os_sensor)" in capsys.readouterr().out
    back = read_poses(poses_path(tmp_path / "back", "seq_1"))
    assert back.source == "tf" and set(back) == set(truth)
    order = sorted(truth)
    np.testing.assert_allclose(_steps(back, order), _steps(truth, order), atol=1e-5)


@pytest.mark.slow  # ~4 s
def test_estimated_motion_matches_the_simulators_truth(drive_tree, tmp_path):
    """The bag has no /tf: the scan matching's steps are within 5 cm and 0.1 degree of the truth."""
    tree = tmp_path / "KLane"
    shutil.copytree(drive_tree, tree)
    truth = read_poses(poses_path(tree, "seq_1"))
    poses_path(tree, "seq_1").unlink()
    bag = export_bag(tree, tmp_path / "drive.bag").path
    result = _import(bag, tmp_path / "back")
    assert result.ego_motion.startswith("ego motion estimated from the clouds")
    est = read_poses(poses_path(tmp_path / "back", "seq_1"))
    assert est.source == "estimated"
    order = sorted(truth)
    got, want = _steps(est, order), _steps(truth, order)
    assert np.all(want[:, 0] > 0.5)  # the car moves: a "no motion" estimate fails below
    assert np.abs(got[:, :2] - want[:, :2]).max() < 0.05
    assert np.abs(got[:, 2] - want[:, 2]).max() < 0.1


def test_bad_pose_topic_is_one_line(tmp_path, capsys):
    bag = write_bag(tmp_path / "drive.bag", "ros1", drive(2))
    with pytest.raises(ValueError, match=r"no topic '/odom' \(--pose-topic\); it has no /tf or Odometry topic"):
        _import(bag, tmp_path / "o1", pose_topic="/odom")
    with pytest.raises(ValueError, match="--pose-topic /os_cloud_node/points has type sensor_msgs/msg/PointCloud2"):
        _import(bag, tmp_path / "o2", pose_topic="/os_cloud_node/points")
    argv = ["import-bag", str(bag), str(tmp_path / "o3"), "--conditions", "urban", "--pose-topic", "/odom"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "--pose-topic" in err and "\n" not in err
    assert not (tmp_path / "o3").exists() or not any((tmp_path / "o3").rglob("*.pcd"))


@pytest.mark.slow  # ~0.7 s
def test_no_ego_motion_writes_no_sidecar(tmp_path):
    bag = write_bag(tmp_path / "drive.bag", "ros1", drive(3))
    result = _import(bag, tmp_path / "out", ego_motion=False)
    assert result.ego_motion == "" and read_poses(poses_path(tmp_path / "out", "seq_1")) is None
    result = _import(bag, tmp_path / "out2")  # random points: estimated all the same, the failures counted
    assert result.ego_motion.startswith("ego motion estimated") and read_poses(poses_path(tmp_path / "out2", "seq_1"))


def _quat(yaw):
    return NS(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def _stamp(ns):
    return NS(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def test_odometry_of_the_base_is_moved_to_the_lidar():
    """Odometry gives base_link in odom; /tf_static puts the lidar 1.2 m ahead of base_link, turned 90 degrees."""
    topics = {"/odom": "nav_msgs/msg/Odometry", "/tf_static": "tf2_msgs/msg/TFMessage"}
    motion = EgoMotion("/odom", True, topics)
    assert motion.estimator is None and motion.topics == ["/odom", "/tf_static"]
    mount = NS(
        header=NS(frame_id="base_link", stamp=_stamp(0)),
        child_frame_id="lidar",
        transform=NS(translation=NS(x=1.2, y=0.0, z=1.8), rotation=_quat(math.pi / 2)),
    )
    motion.on_message("/tf_static", NS(transforms=[mount]))
    for k in range(3):  # base_link at (k, 0) heading 0, 10 Hz, then the clouds at 50 ms
        pose = NS(position=NS(x=float(k), y=0.0, z=0.0), orientation=_quat(0.0))
        odom = NS(
            header=NS(frame_id="odom", stamp=_stamp(k * 100_000_000)), child_frame_id="base_link", pose=NS(pose=pose)
        )
        motion.on_message("/odom", odom)
    motion.on_frame("000000050000000", 50_000_000, "lidar", None)
    motion.on_frame("000009000000000", 9_000_000_000, "lidar", None)  # far outside the odometry: no pose
    poses, word, note = motion.poses()
    assert word == "odometry" and list(poses) == ["000000050000000"]
    np.testing.assert_allclose(poses["000000050000000"], (0.5 + 1.2, 0.0, math.pi / 2), atol=1e-9)
    assert "base_link -> lidar" in note and "1 frame(s) outside its time span" in note


def test_tf_keeps_only_the_tracks_that_place_the_lidar():
    """A long /tf of many frames is not kept whole: after the first cloud names the lidar frame, only its track
    (and a vehicle frame's) is."""
    motion = EgoMotion("/tf", True, {"/tf": "tf2_msgs/msg/TFMessage"})

    def tf(ns, parent, child, x):
        return NS(
            header=NS(frame_id=parent, stamp=_stamp(ns)),
            child_frame_id=child,
            transform=NS(translation=NS(x=x, y=0.0, z=0.0), rotation=_quat(0.0)),
        )

    motion.on_message("/tf", NS(transforms=[tf(0, "odom", "os_sensor", 0.0), tf(0, "world", "wheel_fl", 9.0)]))
    motion.on_frame("000000000000000", 0, "os_sensor", None)
    assert set(motion.tracks) == {("odom", "os_sensor")}  # the wheel's track dropped
    motion.on_message("/tf", NS(transforms=[tf(10**8, "odom", "os_sensor", 1.0), tf(10**8, "world", "wheel_fl", 9.0)]))
    motion.on_frame("000000100000000", 10**8, "os_sensor", None)
    assert set(motion.tracks) == {("odom", "os_sensor")} and len(motion.tracks[("odom", "os_sensor")].stamps) == 2
    poses, word, _ = motion.poses()
    assert word == "tf" and poses["000000100000000"] == pytest.approx((1.0, 0.0, 0.0))
