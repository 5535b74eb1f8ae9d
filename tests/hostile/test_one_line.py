"""Raw errors of the operating system and of libraries, met by hostile paths and files, become one line naming
the file or option, exit 2 (klane.cli's one error path): a name too long, a loop of links, a JPEG wider than a
JPEG can be, a staging folder with a marker klane did not write, a timeout timedelta cannot hold."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

import klane.io as kio
from tests.hostile.test_cli import _refused

LONG = "x" * 300  # one name over the 255 bytes a filesystem allows


@pytest.mark.slow  # each imports its command's stack (heuristic: ~1 s on a busy machine)
@pytest.mark.parametrize(
    "argv",
    [
        ["check", LONG],
        ["synth", LONG, "--frames", "1"],
        ["heuristic", "--data-root", LONG, "--out", "pred"],
        ["train", "--config", "demo", "--data-root", LONG, "--out", "run"],
        ["evaluate", "--data-root", LONG, "--pred-dir", "pred", "--json", "m.json"],
        ["stats", LONG],
    ],
)
def test_a_name_too_long_is_one_line(tmp_path, monkeypatch, capsys, argv):
    monkeypatch.chdir(tmp_path)
    line = _refused(capsys, argv, LONG)
    assert "File name too long" in line


def test_evaluate_json_too_long_is_one_line(sim_tree, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "pred").mkdir()
    _refused(capsys, ["evaluate", "--data-root", str(sim_tree), "--pred-dir", "pred", "--json", LONG], LONG)
    assert not any(tmp_path.iterdir()) or sorted(p.name for p in tmp_path.iterdir()) == ["pred"]


@pytest.mark.slow  # ~0.6 s
def test_a_cloud_that_is_a_loop_of_links(sim_tree_copy, tmp_path, capsys):
    cloud = kio.DatasetIndex(sim_tree_copy).frames[0].paths["pc"]
    cloud.unlink()
    cloud.symlink_to(cloud.name)  # points at itself
    line = _refused(capsys, ["heuristic", "--data-root", str(sim_tree_copy), "--out", str(tmp_path / "pred")], cloud)
    assert "Too many levels of symbolic links" in line


def test_a_staging_folder_with_a_foreign_marker_is_refused_by_name(snapshot, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    staging = tmp_path / ".KL.klane-synth-new"
    staging.mkdir()
    (staging / ".klane-staging.json").write_text(json.dumps({"writer": "someone else", "phase": "mine"}))
    before = snapshot(tmp_path)
    line = _refused(capsys, ["synth", "KL", "--frames", "1", "--overwrite"], staging)
    assert "not its build folder" in line
    assert snapshot(tmp_path) == before


def test_dist_timeout_beyond_what_a_timedelta_holds(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    _refused(capsys, ["train", "--config", "demo", "--data-root", "KL", "--dist-timeout", "1e14"], "--dist-timeout")
    _refused(
        capsys,
        ["train", "--config", "demo", "--data-root", "KL", "--set", "train.dist_timeout_s=1e14"],
        "train.dist_timeout_s",
    )


@pytest.mark.slow  # ~0.7 s
def test_a_raw_image_wider_than_a_jpeg_can_be(tmp_path, capsys):
    pytest.importorskip("rosbags")
    from klane.bag import CAMERA_TOPIC, LIDAR_TOPIC, BagWriter
    from tests.bag.bags import NS, make_points

    bag_path = tmp_path / "wide.bag"
    with BagWriter(bag_path, "ros1") as bag:
        bag.topic(LIDAR_TOPIC, "sensor_msgs/msg/PointCloud2")
        bag.topic(CAMERA_TOPIC, "sensor_msgs/msg/Image")
        stamp = 100 * NS
        bag.write(CAMERA_TOPIC, stamp - 1000, bag.raw_image(stamp - 1000, np.zeros((1, 70000, 3), np.uint8)))
        bag.write(LIDAR_TOPIC, stamp, bag.ouster_cloud(stamp, make_points(64), 64, 1))
    line = _refused(capsys, ["import-bag", str(bag_path), str(tmp_path / "out"), "--conditions", "urban"], CAMERA_TOPIC)
    assert "70000 x 1 pixels" in line and "65500" in line
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_a_name_too_long_in_a_tree_file_is_one_line(tmp_path, capsys):
    """Even deep inside: os.open's ENAMETOOLONG carries the name."""
    deep = Path(tmp_path, *(["y" * 200] * 25))  # a path over 4096 bytes
    message = None
    try:
        os.stat(deep)
    except OSError as exc:
        from klane.cli import input_error_message

        message = input_error_message(exc)
    assert message is not None and message.startswith(str(deep)) and "File name too long" in message


@pytest.fixture
def small_disk(tmp_path):
    from tests.hostile.test_cli import _mount, _umount

    folder = tmp_path / "small"
    _mount(folder, "size=300k")  # room for the probe, not for a bag of the sim tree's clouds
    yield folder
    _umount(folder)


@pytest.mark.slow  # ~1.5 s
@pytest.mark.parametrize("fmt", ["ros1", "ros2-sqlite3", "ros2-mcap"])
def test_export_bag_on_a_full_disk_names_the_bag(sim_tree, small_disk, capsys, fmt):
    pytest.importorskip("rosbags")
    out = small_disk / f"out-{fmt}"
    line = _refused(capsys, ["export-bag", str(sim_tree), str(out), "--format", fmt], out)
    assert line.endswith(f"{out}: No space left on device"), line
    assert list(small_disk.iterdir()) == []  # the partial bag went with its staging folder
    fds = [os.path.join("/proc/self/fd", f) for f in os.listdir("/proc/self/fd")]
    held = [t for t in (os.readlink(f) for f in fds if os.path.exists(f)) if t.startswith(str(small_disk))]
    assert held == []  # no descriptor of the removed bag is left open (it held the disk's space and the mount)
