"""export-bag --lanes: MarkerArray lanes, /tf_static and CameraInfo, read back with rosbags in every format."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

import klane.io as kio
from klane import constants as C
from klane.bag import export_bag
from klane.bag.lanes import ROAD_BAND_M, camera_info_topic, camera_pose, lane_heights, quaternion
from klane.cli import main
from klane.errors import InputError
from klane.geometry.camera import Calibration, project_to_image
from klane.io.lanes import label_runs
from klane.io.prediction import write_prediction

FORMATS = ["ros1", "ros2-sqlite3", "ros2-mcap"]


def _bag_path(tmp_path, fmt):
    return tmp_path / ("drive.bag" if fmt == "ros1" else "drive")


def _read(bag) -> dict[str, list]:
    """{topic: [(log_ns, message)]} of every message."""
    out: dict[str, list] = {}
    with AnyReader([bag]) as reader:
        for conn, log_ns, raw in reader.messages():
            out.setdefault(conn.topic, []).append((log_ns, reader.deserialize(raw, conn.msgtype)))
    return out


def _stamp(ts: str) -> int:
    return int(ts[:6]) * 1_000_000_000 + int(ts[6:])


def _frames(tree):
    return sorted((f for f in kio.DatasetIndex(tree).frames if f.has("pc")), key=lambda f: f.ts)


def _quat_matrix(q) -> np.ndarray:
    x, y, z, w = q.x, q.y, q.z, q.w
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


@pytest.mark.slow  # ~2 s a format
@pytest.mark.parametrize("fmt", FORMATS)
def test_label_lanes_read_back_as_the_polylines(sim_tree, tmp_path, fmt):
    bag = _bag_path(tmp_path, fmt)
    result = export_bag(sim_tree, bag, fmt=fmt, lanes="labels")
    msgs = _read(bag)
    frames = _frames(sim_tree)
    arrays = msgs["/klane/lanes"]
    assert [t for t, _ in arrays] == [_stamp(f.ts) for f in frames]
    total = 0
    for frame, (_, array) in zip(frames, arrays):
        lanes = label_runs(kio.read_label(frame.paths["label"]))
        assert lanes, "the simulated frames are labelled"
        first, *strips = array.markers
        assert first.action == first.DELETEALL and first.ns == "labels"
        assert len(strips) == len(lanes)
        for marker, lane in zip(strips, lanes):
            assert marker.type == marker.LINE_STRIP and marker.action == marker.ADD and marker.ns == "labels"
            assert marker.header.frame_id == "os_sensor"
            assert (marker.header.stamp.sec, marker.header.stamp.nanosec) == divmod(_stamp(frame.ts), 10**9)
            xyz = np.array([[p.x, p.y, p.z] for p in marker.points])
            np.testing.assert_array_equal(xyz[:, :2], lane.points)  # float64 in the message: exact
            # the road under the lane: the sim's lidar sits 1.53-1.58 m above its road (not klane's nominal 1.5 m)
            assert np.all(np.abs(xyz[:, 2] - C.ROAD_Z_M) <= ROAD_BAND_M)
            assert np.median(np.abs(xyz[:, 2] + 1.555)) < 0.08 and not np.any(xyz[:, 2] == C.ROAD_Z_M)
            rgb = np.array([marker.color.r, marker.color.g, marker.color.b]) * 255
            np.testing.assert_allclose(rgb, C.LANE_COLOURS[lane.id], atol=1e-3)
            assert marker.color.a == 1.0 and marker.scale.x > 0
        total += len(lanes)
    assert result.lanes == total
    # the camera: CameraInfo beside the images with the calibration's K; the camera in /tf_static
    calib = kio.read_calib(sim_tree / "train/seq_1/calib_seq.txt")
    infos = msgs[camera_info_topic("/camera/image_color/compressed")]
    assert len(infos) == len(msgs["/camera/image_color/compressed"]) == 2
    info = infos[0][1]
    k = info.K if fmt == "ros1" else info.k
    np.testing.assert_array_equal(k, [calib.fx, 0, calib.px, 0, calib.fy, calib.py, 0, 0, 1])
    assert (info.width, info.height) == (1920, 1200) and info.header.frame_id == "camera"
    ((_, tf),) = msgs["/tf_static"]
    (transform,) = tf.transforms
    assert (transform.header.frame_id, transform.child_frame_id) == ("os_sensor", "camera")
    tr = transform.transform.translation
    _assert_projects_as_klane(calib, _quat_matrix(transform.transform.rotation), np.array([tr.x, tr.y, tr.z]), k)


def test_the_transform_and_camera_info_project_as_klane_does():
    """A viewer projecting a lidar point through /tf_static and K lands on klane's pixel."""
    calib = Calibration(1000.0, 1010.0, 960.0, 600.0, 1.5, -2.0, 3.0, 0.3, -0.2, -0.4)
    r, t = camera_pose(calib)
    q = quaternion(r)
    r_back = _quat_matrix(type("Q", (), dict(zip("xyzw", q))))
    np.testing.assert_allclose(r_back, r, atol=1e-12)
    _assert_projects_as_klane(calib, r_back, t, [calib.fx, 0, calib.px, 0, calib.fy, calib.py, 0, 0, 1])


def _assert_projects_as_klane(calib, r, t, k):
    pts = np.array([[10.0, 2.0, -1.5], [25.0, -4.0, -1.4], [6.0, 0.5, 0.2]])
    optical = (pts - t) @ r  # p_optical = R^T (p_lidar - t)
    k = np.asarray(k, dtype=np.float64).reshape(3, 3)
    uvw = optical @ k.T
    uv = uvw[:, :2] / uvw[:, 2:]
    expected, valid = project_to_image(calib, pts)
    assert valid.all()
    np.testing.assert_allclose(uv, expected, atol=1e-6)


@pytest.mark.slow  # ~1.5 s
def test_prediction_folder_lanes_and_a_frame_without_lanes(sim_tree, tmp_path):
    frames = _frames(sim_tree)
    pred = tmp_path / "pred-mine"
    pred.mkdir()
    label = kio.read_label(frames[0].paths["label"])
    ids = label[:, 6:] if label.shape[1] == 150 else label
    conf = np.where(ids != C.BACKGROUND, 0.9, 0.1).astype(np.float32)
    write_prediction(pred / f"{frames[0].ts}.npz", conf, ids.astype(np.uint8))
    empty = np.zeros((C.GRID_ROWS, C.GRID_COLS), np.float32)
    write_prediction(pred / f"{frames[1].ts}.npz", empty, np.full(empty.shape, C.BACKGROUND, np.uint8))
    bag = tmp_path / "drive"
    export_bag(sim_tree, bag, lanes=pred, lanes_topic="/lanes", camera_topic=None)
    msgs = _read(bag)
    (_, a), (_, b) = msgs["/lanes"]
    assert all(m.ns == "pred-mine" for m in a.markers)
    lanes = label_runs(ids)
    assert len(a.markers) == 1 + len(lanes)
    for marker, lane in zip(a.markers[1:], lanes):
        np.testing.assert_array_equal(np.array([[p.x, p.y] for p in marker.points]), lane.points)
    # a frame without lanes clears the last frame's: DELETEALL alone
    assert len(b.markers) == 1 and b.markers[0].action == b.markers[0].DELETEALL
    assert "/camera/camera_info" not in msgs  # no camera, no CameraInfo


def test_lane_heights_fit_the_road_points_under_the_lane():
    rng = np.random.default_rng(0)
    road = np.column_stack([rng.uniform(0, 40, 5000), rng.uniform(-10, 10, 5000), np.full(5000, -1.7)])
    road[:, 2] += 0.01 * road[:, 0]  # a slope: -1.7 m near, -1.3 m at 40 m
    car = np.column_stack([rng.uniform(9, 11, 500), rng.uniform(-1, 1, 500), rng.uniform(-1.0, 0.3, 500)])
    xy = np.array([[5.0, 0.0], [10.0, 0.0], [30.0, 3.0]])
    z = lane_heights(np.vstack([road, car]), xy)
    np.testing.assert_allclose(z, -1.7 + 0.01 * xy[:, 0], atol=0.02)  # the car's points above the band ignored
    # a gap in the road points along the lane (a blind zone) is interpolated between its ends
    gap = road[(road[:, 0] < 8) | (road[:, 0] > 22)]
    lane = np.column_stack([np.arange(1.0, 30.0), np.zeros(29)])
    np.testing.assert_allclose(lane_heights(gap, lane), -1.7 + 0.01 * lane[:, 0], atol=0.03)
    # no road points under the lane at all: klane's road height
    np.testing.assert_array_equal(lane_heights(road, np.array([[80.0, 0.0]])), [C.ROAD_Z_M])
    np.testing.assert_array_equal(lane_heights(np.empty((0, 3)), xy), [C.ROAD_Z_M] * 3)


def test_camera_info_topic_sits_beside_the_image():
    assert camera_info_topic("/camera/image_color/compressed") == "/camera/camera_info"
    assert camera_info_topic("/cam0/image_raw") == "/cam0/camera_info"
    assert camera_info_topic("/image") == "/camera_info"


def test_bad_lanes_value_is_one_line_exit_2(sim_tree, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("x")
    for value in ("label", "afile", "no-such-folder"):
        assert main(["export-bag", str(sim_tree), "out.bag", "--lanes", value]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"--lanes {value}" in err and "Traceback" not in err
    assert sorted(os.listdir(tmp_path)) == ["afile"]


def test_missing_prediction_files_are_named_before_writing(sim_tree, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    frames = _frames(sim_tree)
    (tmp_path / "pred").mkdir()
    empty = np.zeros((C.GRID_ROWS, C.GRID_COLS), np.float32)
    write_prediction(tmp_path / "pred" / f"{frames[0].ts}.npz", empty, np.full(empty.shape, C.BACKGROUND, np.uint8))
    assert main(["export-bag", str(sim_tree), "out.bag", "--lanes", "pred"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "1 of 2 frames" in err and frames[1].ts in err
    assert sorted(os.listdir(tmp_path)) == ["pred"]
    with pytest.raises(InputError):
        export_bag(sim_tree, tmp_path / "x", lanes=tmp_path / "pred")


@pytest.mark.slow  # ~2 s
def test_a_wrong_shaped_prediction_leaves_nothing(sim_tree, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    tree = tmp_path / "tree"
    shutil.copytree(sim_tree, tree)
    frames = _frames(tree)
    (tmp_path / "pred").mkdir()
    empty = np.zeros((C.GRID_ROWS, C.GRID_COLS), np.float32)
    write_prediction(tmp_path / "pred" / f"{frames[0].ts}.npz", empty, np.full(empty.shape, C.BACKGROUND, np.uint8))
    np.savez(
        tmp_path / "pred" / f"{frames[1].ts}.npz", conf=np.zeros((10, 10), np.float32), cls=np.zeros((10, 10), np.uint8)
    )
    assert main(["export-bag", "tree", "out", "--lanes", "pred"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{frames[1].ts}.npz" in err and "Traceback" not in err
    assert sorted(os.listdir(tmp_path)) == ["pred", "tree"]


def test_a_prediction_linked_from_outside_the_folder_is_refused(sim_tree, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    frames = _frames(sim_tree)
    (tmp_path / "pred").mkdir()
    empty = np.zeros((C.GRID_ROWS, C.GRID_COLS), np.float32)
    write_prediction(tmp_path / "pred" / f"{frames[0].ts}.npz", empty, np.full(empty.shape, C.BACKGROUND, np.uint8))
    write_prediction(tmp_path / "elsewhere.npz", empty, np.full(empty.shape, C.BACKGROUND, np.uint8))
    (tmp_path / "pred" / f"{frames[1].ts}.npz").symlink_to(tmp_path / "elsewhere.npz")
    assert main(["export-bag", str(sim_tree), "out.bag", "--lanes", "pred"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{frames[1].ts}.npz" in err and "link out of" in err
    assert sorted(os.listdir(tmp_path)) == ["elsewhere.npz", "pred"]
