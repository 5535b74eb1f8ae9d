"""Round trips sim tree -> bag -> tree for ROS1 and ROS2 (sqlite3, mcap): byte-identical clouds and images."""

from __future__ import annotations

import filecmp
import os

import numpy as np
import pytest
from PIL import Image

import klane.io as kio
from klane.bag import ImportConfig, export_bag, import_bag
from klane.io.check import check_tree
from klane.io.sensor import read_sensor

CONDITIONS = ("urban", "daylight")


def _files(folder):
    return sorted(os.listdir(folder))


@pytest.mark.slow  # ~4.8 s
@pytest.mark.parametrize("fmt", ["ros1", "ros2-sqlite3", "ros2-mcap"])
def test_round_trip_is_byte_identical(sim_tree, tmp_path, fmt):
    bag = tmp_path / ("drive.bag" if fmt == "ros1" else "drive")
    exported = export_bag(sim_tree, bag, fmt=fmt)
    assert (exported.clouds, exported.images, exported.fmt) == (2, 2, fmt)
    calib = kio.read_calib(sim_tree / "train/seq_1/calib_seq.txt")
    result = import_bag(bag, tmp_path / "back", ImportConfig(conditions=CONDITIONS, calib=calib))
    assert result.frames == 2 and result.skipped == {}
    src, dst = sim_tree / "train/seq_1", tmp_path / "back/train/seq_1"
    for folder in ("pc", "frontal_img", "bev_tensor", "bev_image"):
        names = _files(src / folder)
        assert names == _files(dst / folder) and len(names) == 2
        _, mismatch, errors = filecmp.cmpfiles(src / folder, dst / folder, names, shallow=False)
        assert (mismatch, errors) == ([], []), folder
    assert _files(dst / "bev_tensor_label") == [] and _files(dst / "bev_image_label") == []
    assert kio.read_calib(dst / "calib_seq.txt") == calib
    assert kio.read_description(dst / "description.txt") == list(CONDITIONS)
    assert read_sensor(dst).points_per_frame == 131072 and read_sensor(dst).camera_size == (1920, 1200)
    report = check_tree(tmp_path / "back", depth="deep")
    assert report.ok, report.render()
    manifest = kio.read_manifest(tmp_path / "back")
    assert manifest.complete and manifest.not_written_by_klane() == []
    # pc, bev_tensor, bev_image, frontal_img a frame; 3 sequence files and the ego-motion sidecar; the (empty)
    # description_frames_test.txt
    assert len(manifest.files) == 2 * 4 + 4 + 1


@pytest.mark.slow  # ~1.1 s
@pytest.mark.parametrize("storage", ["ros2-mcap", "ros2-sqlite3"])
def test_single_ros2_storage_file_is_read(sim_tree, tmp_path, storage):
    bag = tmp_path / "drive"
    export_bag(sim_tree, bag, fmt=storage)
    (single,) = [p for p in bag.iterdir() if p.suffix in (".mcap", ".db3")]
    result = import_bag(single, tmp_path / "back", ImportConfig(conditions=CONDITIONS))
    assert result.frames == 2
    assert (
        filecmp.cmpfiles(
            sim_tree / "train/seq_1/pc",
            tmp_path / "back/train/seq_1/pc",
            _files(sim_tree / "train/seq_1/pc"),
            shallow=False,
        )[1]
        == []
    )


@pytest.mark.slow  # ~3.1 s
def test_raw_images_round_trip_to_the_same_pictures(sim_tree, tmp_path):
    export_bag(sim_tree, tmp_path / "raw.bag", image_format="raw")
    import_bag(tmp_path / "raw.bag", tmp_path / "back", ImportConfig(conditions=CONDITIONS))
    for name in _files(sim_tree / "train/seq_1/frontal_img"):
        a = np.asarray(Image.open(sim_tree / "train/seq_1/frontal_img" / name).convert("RGB"), dtype=np.int16)
        b = np.asarray(Image.open(tmp_path / "back/train/seq_1/frontal_img" / name).convert("RGB"), dtype=np.int16)
        assert a.shape == b.shape == (1200, 1920, 3)
        assert np.abs(a - b).mean() < 2.0  # decoded, then encoded again at quality 95


def test_export_refuses_an_existing_bag_and_unknown_sequence(sim_tree, tmp_path):
    (tmp_path / "x.bag").write_bytes(b"keep")
    with pytest.raises(FileExistsError, match="x.bag"):
        export_bag(sim_tree, tmp_path / "x.bag")
    assert (tmp_path / "x.bag").read_bytes() == b"keep"
    with pytest.raises(ValueError, match="no sequence seq_9"):
        export_bag(sim_tree, tmp_path / "y.bag", seq=9)
    with pytest.raises(ValueError, match="--format"):
        export_bag(sim_tree, tmp_path / "y.bag", fmt="ros3")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.bag"]
