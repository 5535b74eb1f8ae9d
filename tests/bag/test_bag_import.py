"""import-bag on hand-built bags: topics, stamps, sizes, windows, appending, refusals and rollback."""

from __future__ import annotations

import hashlib
import os

import numpy as np
import pytest

import klane.io as kio
from klane.bag import ImportConfig, import_bag
from klane.cli import main
from klane.io.check import check_tree
from klane.io.sensor import read_sensor
from tests.bag.bags import NS, drive, make_jpeg, make_points, ts_of, write_bag
from tests.io import published_loaders

CONFIG = ImportConfig(conditions=("highway", "night"))


def frames_of(root, seq="seq_1"):
    return sorted(p.name[3:-4] for p in (root / "train" / seq / "pc").iterdir())


@pytest.mark.slow  # ~0.8 s
@pytest.mark.parametrize("fmt", ["ros1", "ros2-mcap"])
def test_drive_imports_as_a_checkable_sequence(tmp_path, fmt):
    bag = write_bag(tmp_path / ("d.bag" if fmt == "ros1" else "d"), fmt, drive(4, n=96))
    result = import_bag(bag, tmp_path / "out", CONFIG)
    assert result.frames == 4 and result.skipped == {}
    assert frames_of(tmp_path / "out") == [ts_of(100 * NS + i * NS // 10) for i in range(4)]
    seq = tmp_path / "out/train/seq_1"
    assert sorted(os.listdir(seq)) == sorted(
        [*kio.SEQ_DATA_FOLDERS, "calib_seq.txt", "description.txt", "sensor.txt", ".klane-ego-poses.txt"]
    )  # the poses estimated from the clouds (no /tf in this bag)
    assert (read_sensor(seq).points_per_frame, read_sensor(seq).camera_size) == (96, (64, 40))
    report = check_tree(tmp_path / "out", depth="deep")
    assert report.ok, report.render()
    assert [p.name for p in (tmp_path / "out").iterdir() if p.name.startswith(".")] == []  # no staging folder left
    # the published loaders open description_frames_test.txt even for an empty test split: klane writes it (listed)
    assert (tmp_path / "out/description_frames_test.txt").read_bytes() == b""
    assert "description_frames_test.txt" in kio.read_manifest(tmp_path / "out").files
    assert published_loaders.data_infos(tmp_path / "out", "test") == []
    assert len(published_loaders.data_infos(tmp_path / "out", "train")) == 0  # nothing labelled yet
    # the pcd holds the cloud's own point count and the header the recorder writes
    head = (seq / "pc" / f"pc_{ts_of(100 * NS)}.pcd").read_bytes().split(b"\n")[:11]
    assert head[2:10] == [
        b"FIELDS x y z intensity reflectivity",
        b"SIZE 4 4 4 4 2",
        b"TYPE F F F F U",
        b"COUNT 1 1 1 1 1",
        b"WIDTH 96",
        b"HEIGHT 1",
        b"VIEWPOINT 0 0 0 1 0 0 0",
        b"POINTS 96",
    ]


@pytest.mark.slow  # ~2.6 s
@pytest.mark.parametrize("pcd_format", ["ascii", "binary", "binary_compressed"])
def test_derived_files_equal_a_rederivation_from_the_written_pcd(tmp_path, pcd_format):
    bag = write_bag(tmp_path / "d.bag", "ros1", drive(1, n=2000, seed=7))
    import_bag(bag, tmp_path / "out", ImportConfig(conditions=("urban",), pcd_format=pcd_format))
    (record,) = kio.DatasetIndex(tmp_path / "out").frames
    from klane import bev

    assert kio.read_pcd_header(record.paths["pc"]).data == pcd_format
    points = kio.read_pcd(record.paths["pc"])
    pillars, indices = kio.read_pillars(record.paths["bev_tensor"])
    want_p, want_i = bev.pillarize(points)
    assert (pillars == want_p).all() and (indices == want_i).all()
    image, form = kio.read_bev_image(record.paths["bev_image"])
    assert form == "released" and np.array_equal(image, bev.bev_image_raster(points))


def test_missing_topics_name_what_the_bag_has(tmp_path):
    bag = write_bag(tmp_path / "d.bag", "ros1", drive(1), camera_topic="/cam/compressed")
    with pytest.raises(
        ValueError, match=r"no topic '/camera/image_color/compressed' \(camera.*/cam/compressed.*--no-camera"
    ):
        import_bag(bag, tmp_path / "out", CONFIG)
    with pytest.raises(ValueError, match=r"no topic '/lidar' \(lidar, --lidar-topic\).*/os_cloud_node/points"):
        import_bag(bag, tmp_path / "out", ImportConfig(conditions=("urban",), lidar_topic="/lidar"))
    with pytest.raises(ValueError, match="topic /cam/compressed has type sensor_msgs/msg/CompressedImage, expected"):
        import_bag(bag, tmp_path / "out", ImportConfig(conditions=("urban",), lidar_topic="/cam/compressed"))
    assert not (tmp_path / "out").exists()
    result = import_bag(bag, tmp_path / "out", ImportConfig(conditions=("urban",), camera_topic=None))
    assert result.frames == 1 and result.sensor.camera_size is None
    assert os.listdir(tmp_path / "out/train/seq_1/frontal_img") == []
    assert check_tree(tmp_path / "out").ok


def test_topics_of_unknown_message_types_are_ignored(tmp_path):
    events = drive(2) + [("raw", "/custom", 100 * NS + 5, b"\x00\x01garbage that no type store can decode")]
    bag = write_bag(tmp_path / "d", "ros2-mcap", events, extra_topics=[("/custom", "sensor_msgs/msg/Imu")])
    assert import_bag(bag, tmp_path / "out", CONFIG).frames == 2


def test_a_message_that_does_not_decode_is_an_error_and_nothing_is_left(tmp_path):
    events = drive(2) + [("raw", "/os_cloud_node/points", 100 * NS + NS, b"\x01\x02\x03")]
    bag = write_bag(tmp_path / "d.bag", "ros1", events)
    with pytest.raises(ValueError, match=r"d.bag: /os_cloud_node/points message at .* does not decode"):
        import_bag(bag, tmp_path / "out", CONFIG)
    assert not (tmp_path / "out").exists()


def test_out_of_order_and_duplicate_stamps(tmp_path):
    jpeg = make_jpeg()
    events = [("image", 1, 99 * NS, jpeg)]
    stamps = [100, 102, 101, 103, 103, 104]  # 101 arrives late, 103 twice
    for k, s in enumerate(stamps):
        events.append(("cloud", 10 + k, s * NS, make_points(32, k), 32, 1))
    bag = write_bag(tmp_path / "d.bag", "ros1", events)
    result = import_bag(bag, tmp_path / "out", CONFIG)
    assert result.frames == 5 and result.skipped == {"duplicate_stamp": 1}
    assert frames_of(tmp_path / "out") == [ts_of(s * NS) for s in (100, 101, 102, 103, 104)]
    assert any("stamped before the cloud read before them" in n for n in result.notes)
    assert any("repeats" in n for n in result.notes)
    # the first of the two clouds stamped 103 is kept
    pts = kio.read_pcd(tmp_path / f"out/train/seq_1/pc/pc_{ts_of(103 * NS)}.pcd")
    assert pts["x"][1] == pytest.approx(make_points(32, 3)["x"][1])


def test_clouds_before_the_first_image_are_skipped_and_said(tmp_path):
    events = [("cloud", 1, 100 * NS, make_points(16), 16, 1), ("image", 2, 101 * NS, make_jpeg())]
    events += [("cloud", 3, 102 * NS, make_points(16), 16, 1)]
    result = import_bag(write_bag(tmp_path / "d.bag", "ros1", events), tmp_path / "out", CONFIG)
    assert result.frames == 1 and result.skipped == {"before_first_image": 1}
    assert any("before the first camera image" in n for n in result.notes)


def test_a_cloud_whose_size_changes_is_imported_and_reported_by_check(tmp_path):
    events = drive(4, n=64)
    events[5] = ("cloud", events[5][1], events[5][2], make_points(48), 48, 1)  # the third cloud is smaller
    result = import_bag(write_bag(tmp_path / "d.bag", "ros1", events), tmp_path / "out", CONFIG)
    assert result.frames == 4 and result.sensor.points_per_frame == 64
    assert any("differ from the sequence's 64 points" in n for n in result.notes)
    report = check_tree(tmp_path / "out")
    odd = ts_of(100 * NS + 2 * NS // 10)
    assert list(report.broken) == [("seq_1", odd)]
    assert "48 points, expected 64" in report.broken[("seq_1", odd)][0]


def test_every_start_and_end_select_clouds(tmp_path):
    bag = write_bag(tmp_path / "d.bag", "ros1", drive(10))  # clouds at 100.0 .. 100.9 s; the bag starts at 99.98
    result = import_bag(bag, tmp_path / "a", ImportConfig(conditions=("urban",), every=3))
    assert frames_of(tmp_path / "a") == [ts_of(100 * NS + i * NS // 10) for i in (0, 3, 6, 9)]
    config = ImportConfig(conditions=("urban",), start_s=0.25, end_s=0.55)
    import_bag(bag, tmp_path / "b", config)
    assert frames_of(tmp_path / "b") == [ts_of(100 * NS + i * NS // 10) for i in (3, 4, 5)]
    assert result.frames == 4


def test_stamps_too_large_for_6_digits_need_a_time_offset(tmp_path):
    events = drive(2, start_s=1_700_000_000)
    bag = write_bag(tmp_path / "d.bag", "ros1", events)
    with pytest.raises(ValueError, match="6 digits of seconds.*--time-offset start"):
        import_bag(bag, tmp_path / "out", CONFIG)
    assert not (tmp_path / "out").exists()
    import_bag(bag, tmp_path / "out", ImportConfig(conditions=("urban",), time_offset="start"))
    assert frames_of(tmp_path / "out") == ["000000000000000", "000000100000000"]
    import_bag(bag, tmp_path / "out2", ImportConfig(conditions=("urban",), time_offset=1_699_999_990))
    assert frames_of(tmp_path / "out2") == ["000010000000000", "000010100000000"]


def test_a_non_empty_out_is_refused_before_reading_the_bag(snapshot, tmp_path):
    (tmp_path / "out").mkdir()
    (tmp_path / "out/notes.txt").write_text("mine")
    (tmp_path / "garbage.bag").write_bytes(b"not a bag at all")
    with pytest.raises(FileExistsError, match="not empty; pass --append"):
        import_bag(tmp_path / "garbage.bag", tmp_path / "out", CONFIG)
    with pytest.raises(ValueError, match="not a K-Lane tree"):
        import_bag(tmp_path / "garbage.bag", tmp_path / "out", ImportConfig(conditions=("urban",), append=True))
    assert snapshot(tmp_path / "out") == {str(tmp_path / "out" / "notes.txt"): hashlib.sha256(b"mine").hexdigest()}


@pytest.mark.slow  # ~0.7 s
def test_append_adds_a_sequence_and_never_overwrites(snapshot, tmp_path):
    first = write_bag(tmp_path / "a.bag", "ros1", drive(2))
    second = write_bag(tmp_path / "b.bag", "ros1", drive(3, start_s=200))
    import_bag(first, tmp_path / "out", CONFIG)
    before = snapshot(tmp_path / "out")
    with pytest.raises(FileExistsError, match="pass --append"):
        import_bag(second, tmp_path / "out", CONFIG)
    with pytest.raises(FileExistsError, match="seq_1: already exists"):
        import_bag(second, tmp_path / "out", ImportConfig(conditions=("urban",), append=True, seq=1))
    assert snapshot(tmp_path / "out") == before
    result = import_bag(second, tmp_path / "out", ImportConfig(conditions=("urban",), append=True))
    assert result.seq_dir == tmp_path / "out/train/seq_2" and result.frames == 3
    after = snapshot(tmp_path / "out")
    assert all(after[k] == v for k, v in before.items() if k != str(tmp_path / "out" / kio.MANIFEST_NAME))
    manifest = kio.read_manifest(tmp_path / "out")
    assert manifest.complete and manifest.not_written_by_klane() == []
    sequences = {rel.split("/")[1] for rel in manifest.files if rel.startswith("train/")}
    assert sequences == {"seq_1", "seq_2"} and set(manifest.files) - {"description_frames_test.txt"} == {
        rel for rel in manifest.files if rel.startswith("train/")
    }
    # the same bag again: every frame's time string is taken, so nothing is imported and nothing changes
    with pytest.raises(ValueError, match=r"no frame imported .*3 duplicate stamp"):
        import_bag(second, tmp_path / "out", ImportConfig(conditions=("urban",), append=True))
    assert snapshot(tmp_path / "out") == after


def test_a_failure_mid_stream_rolls_back_an_append(snapshot, tmp_path):
    import_bag(write_bag(tmp_path / "a.bag", "ros1", drive(2)), tmp_path / "out", CONFIG)
    before = snapshot(tmp_path / "out")
    events = drive(3, start_s=300)
    events[4] = ("image", events[4][1], events[4][2], b"\xff\xd8\xff broken jpeg")  # the third frame's image
    with pytest.raises(ValueError, match="b.bag: /camera/image_color/compressed: CompressedImage"):
        import_bag(
            write_bag(tmp_path / "b.bag", "ros1", events),
            tmp_path / "out",
            ImportConfig(conditions=("urban",), append=True),
        )
    assert snapshot(tmp_path / "out") == before


def test_command_line(tmp_path, capsys):
    bag = write_bag(tmp_path / "d.bag", "ros1", drive(2))
    (tmp_path / "calib.txt").write_text("1000,1000,32,20,0,1,0,0.1,0,-0.2,\n")
    argv = ["import-bag", str(bag), str(tmp_path / "out"), "--conditions", "urban,daylight", "--calib"]
    assert main([*argv, str(tmp_path / "calib.txt")]) == 0
    assert "imported 2 frames" in capsys.readouterr().out
    assert kio.read_calib(tmp_path / "out/train/seq_1/calib_seq.txt").as_list()[:4] == [1000, 1000, 32, 20]
    assert main([*argv, "1,2,3", "--append"]) == 2
    assert "--calib: expected 10 calibration values" in capsys.readouterr().err
    assert main([*argv, str(tmp_path / "calib_seq.txt"), "--append"]) == 2  # a missing file is not "1 value"
    err = capsys.readouterr().err
    assert "calib_seq.txt: no such file" in err and "found 1" not in err
    assert main(["import-bag", str(bag), str(tmp_path / "o2"), "--conditions", "urban,sunny"]) == 2
    assert "unknown condition word(s) 'sunny'" in capsys.readouterr().err
    assert main(["import-bag", str(bag), str(tmp_path / "o2"), "--conditions", "urban", "--field", "x"]) == 2
    assert "--field 'x': expected NAME=SOURCE" in capsys.readouterr().err
    assert not (tmp_path / "o2").exists()
    assert main(["export-bag", str(tmp_path / "out"), str(tmp_path / "again.bag")]) == 0
    assert "wrote 2 clouds and 2 images" in capsys.readouterr().out


def test_a_ros1_topic_with_a_non_standard_definition_is_refused(tmp_path):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    msgdef, _ = store.generate_msgdef("sensor_msgs/msg/PointCloud2")
    with Writer(tmp_path / "d.bag") as writer:
        conn = writer.add_connection(
            "/os_cloud_node/points", "sensor_msgs/msg/PointCloud2", msgdef=msgdef, md5sum="0" * 32
        )
        writer.write(conn, 1, b"")
    with pytest.raises(ValueError, match="non-standard sensor_msgs/msg/PointCloud2 definition"):
        import_bag(tmp_path / "d.bag", tmp_path / "out", ImportConfig(conditions=("urban",), camera_topic=None))
    assert not (tmp_path / "out").exists()
