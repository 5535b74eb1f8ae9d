"""frame_paths, FrameRecord and DatasetIndex on the real layout."""

from __future__ import annotations

import shutil

import pytest

from klane.io import SEQ_DATA_FOLDERS, DatasetIndex, frame_paths, make_sequence_dirs, sequence_paths
from klane.io.text import TestDescription, write_test_descriptions


def test_frame_paths_layout(tmp_path):
    p = frame_paths(tmp_path, "seq_3", "000001000000001", "train")
    assert p["pc"] == tmp_path / "train/seq_3/pc/pc_000001000000001.pcd"
    assert p["bev_tensor"] == tmp_path / "train/seq_3/bev_tensor/bev_tensor_000001000000001.pickle"
    assert p["label"] == tmp_path / "train/seq_3/bev_tensor_label/bev_tensor_label_000001000000001.pickle"
    assert p["bev_image_label"] == tmp_path / "train/seq_3/bev_image_label/bev_image_label_000001000000001.pickle"
    assert p["frontal_img"] == tmp_path / "train/seq_3/frontal_img/frontal_img_000001000000001.jpg"
    t = frame_paths(tmp_path, "seq_3", "000001000000001", "test")
    assert t["label"] == tmp_path / "test/bev_tensor_label_000001000000001.pickle"
    assert t["pc"] == p["pc"]
    with pytest.raises(ValueError, match="split 'val'"):
        frame_paths(tmp_path, "seq_3", "000001000000001", "val")


def test_sequence_paths_layout_agrees_with_frame_paths_and_the_index(tmp_path):
    s = sequence_paths(tmp_path, "seq_3")
    assert s.dir == tmp_path / "train/seq_3"
    assert (s.description, s.calib, s.sensor) == (
        s.dir / "description.txt",
        s.dir / "calib_seq.txt",
        s.dir / "sensor.txt",
    )
    frame = frame_paths(tmp_path, "seq_3", "000001000000001", "train")
    assert all(frame[kind].parent == folder for kind, folder in s.folders.items())
    assert DatasetIndex(tmp_path, strict=False).sequence_dir("seq_3") == s.dir
    assert make_sequence_dirs(tmp_path, "seq_3") == s.dir
    assert sorted(p.name for p in s.dir.iterdir()) == sorted(SEQ_DATA_FOLDERS)


def test_index_mini_tree_light(mini_tree_light):
    index = DatasetIndex(mini_tree_light)
    assert index.sequences == ["seq_1", "seq_2"]
    assert [f.ts for f in index.frames] == sorted(f.ts for f in index.frames)
    assert [f.split for f in index.frames] == ["train", "train", "test", "train", "test", "unlabelled"]
    test = index.split("test")
    assert [f.ts for f in test] == ["000001200000003", "000002100000002"]
    rec = index.frame("000001200000003")
    assert rec.seq == "seq_1" and rec.conditions == ("urban", "daylight", "curve", "occ1") and rec.num_lanes == 4
    assert rec.paths["label"].parent.name == "test" and rec.has("pc") and rec.has("frontal_img")
    unl = index.frame("000002200000003")
    assert not unl.has("label") and unl.conditions == () and unl.num_lanes is None
    assert index.frame("000001000000001").conditions == ()
    assert index.calibration("seq_1").fx == 1000.0
    assert index.description("seq_2") == ["urban", "daylight"]
    assert index.calibration("seq_9") is None and index.description("seq_9") == []
    assert index.problems == []
    with pytest.raises(KeyError, match="000009999999999"):
        index.frame("000009999999999")


def test_index_test_label_without_raw_data_and_bad_names(mini_tree_light):
    ts = "000003000000000"
    shutil.copy(
        mini_tree_light / "test/bev_tensor_label_000001200000003.pickle",
        mini_tree_light / f"test/bev_tensor_label_{ts}.pickle",
    )
    (mini_tree_light / "train/seq_1/pc/pc_123.pcd").write_text("x")
    (mini_tree_light / "train/seq_10").mkdir()
    index = DatasetIndex(mini_tree_light)
    rec = index.frame(ts)
    assert rec.split == "test" and rec.seq == "" and list(rec.paths) == ["label"]
    assert index.frames[-1].ts == ts  # frames without a sequence sort last
    assert index.sequences == ["seq_1", "seq_2", "seq_10"]
    assert any("pc_123.pcd: unexpected name" in p.message for p in index.problems)


def test_index_ts_in_two_sequences(mini_tree_light):
    src = mini_tree_light / "train/seq_1/pc/pc_000001000000001.pcd"
    shutil.copy(src, mini_tree_light / "train/seq_2/pc/pc_000001000000001.pcd")
    index = DatasetIndex(mini_tree_light)
    assert any("also has files in seq_1" in p.message for p in index.problems)


def test_index_strict_descriptions(mini_tree_light):
    (mini_tree_light / "description_frames_test.txt").write_text("000001200000003,4, urban, occ0, occ1\n")
    with pytest.raises(ValueError, match="line 1: expected exactly one of occ0..occ6"):
        DatasetIndex(mini_tree_light)
    index = DatasetIndex(mini_tree_light, strict=False)
    assert index.frame("000001200000003").conditions == ()
    assert any("line 1" in p.message for p in index.problems)


def test_index_missing_root(tmp_path):
    with pytest.raises(FileNotFoundError, match="dataset root not found"):
        DatasetIndex(tmp_path / "nope")


def test_index_speed_many_frames_smoke(tmp_path):
    # 1200 empty files in two kinds: the index must only list folders (no file is opened).
    descs = []
    for k in range(600):
        ts = f"{k:06d}000000000"
        for kind, sub, name in (
            ("pc", "pc", f"pc_{ts}.pcd"),
            ("label", "bev_tensor_label", f"bev_tensor_label_{ts}.pickle"),
        ):
            d = tmp_path / "train/seq_1" / sub
            d.mkdir(parents=True, exist_ok=True)
            (d / name).touch()
        if k % 3 == 0:
            (tmp_path / "test").mkdir(exist_ok=True)
            (tmp_path / "train/seq_1/bev_tensor_label" / f"bev_tensor_label_{ts}.pickle").rename(
                tmp_path / "test" / f"bev_tensor_label_{ts}.pickle"
            )
            descs.append(TestDescription(ts, 2, ("highway", "occ0")))
    write_test_descriptions(tmp_path / "description_frames_test.txt", descs)
    index = DatasetIndex(tmp_path)
    assert len(index) == 600 and len(index.split("test")) == 200
    assert all(f.conditions == ("highway", "occ0") for f in index.split("test"))
