"""klane-manifest.json: an unfinished writer and missing files are reported; changed and foreign files are told
apart from what the writer left."""

import json
import os
from pathlib import Path

import pytest

from klane.io import MANIFEST_NAME, make_sequence_dirs, manifest_problems, read_manifest, start_manifest


def test_unfinished_then_finished(tmp_path):
    manifest = start_manifest(tmp_path, "klane test")
    (tmp_path / "a.txt").write_text("a")
    manifest.record(tmp_path / "a.txt")
    problems = manifest_problems(tmp_path)
    assert len(problems) == 1 and "incomplete tree" in problems[0] and "klane test" in problems[0]
    manifest.finish()
    assert manifest_problems(tmp_path) == []
    again = read_manifest(tmp_path)
    assert again.complete and list(again.files) == ["a.txt"]


def test_missing_file_is_named(tmp_path):
    manifest = start_manifest(tmp_path, "klane test")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "b.bin").write_bytes(b"xx")
    manifest.record(tmp_path / "sub/b.bin")
    manifest.finish()
    (tmp_path / "sub" / "b.bin").unlink()
    (problem,) = manifest_problems(tmp_path)
    assert "sub/b.bin" in problem and "missing" in problem


def test_changed_and_foreign_files(tmp_path):
    manifest = start_manifest(tmp_path, "klane test")
    for name in ("kept", "edited"):
        (tmp_path / name).write_text(name)
        manifest.record(tmp_path / name)
    manifest.finish()
    (tmp_path / "edited").write_text("a hand edit")
    (tmp_path / "foreign").write_text("not klane's")
    manifest = read_manifest(tmp_path)
    assert manifest.unchanged(tmp_path / "kept")
    assert not manifest.unchanged(tmp_path / "edited")
    assert manifest.not_written_by_klane() == [tmp_path / "edited", tmp_path / "foreign"]


def test_append_keeps_entries(tmp_path):
    first = start_manifest(tmp_path, "klane one")
    (tmp_path / "a").write_text("a")
    first.record(tmp_path / "a")
    first.finish()
    second = start_manifest(tmp_path, "klane two")
    assert not read_manifest(tmp_path).complete and "a" in second.files


def test_no_manifest_no_problems(tmp_path):
    assert read_manifest(tmp_path) is None and manifest_problems(tmp_path) == []


@pytest.mark.parametrize(
    "text", ["{not json", json.dumps({"format": "other"}), json.dumps({"format": "klane-manifest-1"})]
)
def test_bad_manifest_is_named(tmp_path, text):
    (tmp_path / MANIFEST_NAME).write_text(text)
    with pytest.raises(ValueError, match=MANIFEST_NAME):
        read_manifest(tmp_path)


def test_record_outside_tree_refused(tmp_path):
    manifest = start_manifest(tmp_path / "tree", "klane test")
    (tmp_path / "outside").write_text("x")
    with pytest.raises(ValueError, match="outside the tree"):
        manifest.record(tmp_path / "outside")


def test_make_sequence_dirs(tmp_path):
    seq_dir = make_sequence_dirs(tmp_path, "seq_3")
    assert sorted(os.listdir(seq_dir)) == sorted(
        ["pc", "bev_tensor", "bev_tensor_label", "bev_image", "bev_image_label", "frontal_img"]
    )
    with pytest.raises(ValueError, match="seq_<number>"):
        make_sequence_dirs(tmp_path, "sequence3")


def test_relative_root_records_paths_as_the_filesystem_sees_them(tmp_path, monkeypatch):
    # `klane synth data/sim` gives a relative root; root / name is then relative to the current folder, and the
    # manifest must not join the root onto it a second time (data/sim/data/sim/...).
    monkeypatch.chdir(tmp_path)
    root = Path("data/sim")
    manifest = start_manifest(root, "klane test")
    (root / "train").mkdir()
    (root / "train" / "x.txt").write_text("x")
    manifest.record(root / "train" / "x.txt")
    manifest.finish()
    again = read_manifest(root)
    assert list(again.files) == ["train/x.txt"] and again.unchanged(root / "train" / "x.txt")
    assert manifest_problems(root) == [] and again.not_written_by_klane() == []
