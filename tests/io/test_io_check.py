"""klane check: a clean mini tree passes; each corruption is reported by sequence, ts and reason."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest

from klane.cli import main
from klane.io import write_pcd
from klane.io.check import check_tree
from tests.io.conftest import mini_label, mini_points


@pytest.mark.slow  # ~1.3 s
def test_clean_tree_passes(mini_tree, capsys):
    for depth in ("quick", "default", "deep"):
        report = check_tree(mini_tree, depth=depth, progress=depth == "quick")
        assert report.ok, report.render()
        assert report.frames == 6 and report.splits == {"train": 3, "test": 2, "unlabelled": 1}
    assert main(["check", str(mini_tree), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "6 frames in 2 sequences (train 3, test 2, unlabelled 1)" in out and "OK: no problems found" in out


def _corrupt(root):
    """Apply one corruption per frame / file; return {(seq, ts) or 'tree': expected message fragment}."""
    # Truncated ASCII point cloud: half of its lines.
    pc = root / "train/seq_1/pc/pc_000001000000001.pcd"
    lines = pc.read_bytes().split(b"\n")
    pc.write_bytes(b"\n".join(lines[: 11 + 65536]) + b"\n")
    # Wrong label shape.
    lab = root / "train/seq_1/bev_tensor_label/bev_tensor_label_000001100000002.pickle"
    lab.write_bytes(pickle.dumps(np.zeros((144, 144), np.uint8)))
    # Bad label value.
    bad = mini_label()
    bad[3, 4] = 77
    (root / "train/seq_2/bev_tensor_label/bev_tensor_label_000002000000001.pickle").write_bytes(pickle.dumps(bad))
    # Existence column inconsistent with the grid (test label).
    ex = mini_label()
    ex[50, 146] = 2
    (root / "test/bev_tensor_label_000001200000003.pickle").write_bytes(pickle.dumps(ex))
    # Bad description word, missing calibration.
    (root / "train/seq_2/description.txt").write_text("urban,sunny\n")
    (root / "train/seq_1/calib_seq.txt").unlink()
    # Two occN on one description line.
    desc = root / "description_frames_test.txt"
    desc.write_text(
        desc.read_text().replace(
            "000002100000002, 4, urban, daylight, curve, occ1", "000002100000002, 4, urban, occ0, occ1"
        )
    )
    # A test label without raw data (and without a description line).
    (root / "test/bev_tensor_label_000003000000000.pickle").write_bytes(pickle.dumps(mini_label()))
    # A badly named file, a broken camera image and a wrongly shaped pillar tensor.
    (root / "train/seq_2/pc/pc_12345.pcd").write_text("junk")
    (root / "train/seq_2/frontal_img/frontal_img_000002200000003.jpg").write_bytes(b"not a jpeg")
    (root / "train/seq_2/bev_tensor/bev_tensor_000002000000001.pickle").write_bytes(
        pickle.dumps((np.zeros((1, 10, 32, 7), np.float32), np.zeros((1, 10, 3), np.int32)))
    )
    # A point cloud without the reflectivity field.
    n = 131072
    write_pcd(
        root / "train/seq_2/pc/pc_000002200000003.pcd",
        {k: np.zeros(n, np.float32) for k in ("x", "y", "z", "intensity")},
        data="binary",
    )
    return {
        ("seq_2", "000002200000003", "pc"): "missing field(s) reflectivity",
        ("seq_1", "000001000000001"): "pc: train/seq_1/pc/pc_000001000000001.pcd: expected 131072 points, found 65536",
        (
            "seq_1",
            "000001100000002",
        ): (
            "label: train/seq_1/bev_tensor_label/bev_tensor_label_000001100000002.pickle: "
            "label has shape (144, 144), expected (144, 150)"
        ),
        ("seq_2", "000002000000001"): "values [77]",
        ("seq_1", "000001200000003"): "existence column 146",
        ("", "000003000000000"): "test label has no raw data",
        ("seq_2", "000002200000003"): "frontal_img: ",
        ("seq_2", "000002100000002"): "its line in description_frames_test.txt is invalid",
    }


@pytest.mark.slow  # ~2.4 s
@pytest.mark.parametrize("depth", ["quick", "default", "deep"])
def test_corruptions_are_reported(mini_tree, depth):
    expected = _corrupt(mini_tree)
    report = check_tree(mini_tree, depth=depth)
    assert not report.ok
    if depth == "quick":  # quick reads only the header and last line: a cut at a line boundary goes unseen
        del expected[("seq_1", "000001000000001")]
    for key, fragment in expected.items():
        key = key[:2]
        assert key in report.broken, f"{key} not reported: {report.render()}"
        assert any(fragment in reason for reason in report.broken[key]), (key, report.broken[key])
    assert any("no raw data" in r for r in report.broken[("", "000003000000000")])
    assert any("no line in description_frames_test.txt" in r for r in report.broken[("", "000003000000000")])
    tree = "\n".join(report.tree_problems)
    assert "seq_1: missing train/seq_1/calib_seq.txt" in tree
    assert "seq_2: train/seq_2/description.txt: unknown condition word(s) 'sunny'" in tree
    assert "description_frames_test.txt: line 2: expected exactly one of occ0..occ6, found 2" in tree
    assert "pc_12345.pcd: unexpected name" in tree
    if depth != "quick":  # quick mode does not load the pillar tensor
        assert any("pillars has shape (1, 10, 32, 7)" in r for r in report.broken[("seq_2", "000002000000001")])


@pytest.mark.slow  # ~0.9 s
def test_cli_exit_status_and_json(mini_tree, tmp_path, capsys):
    _corrupt(mini_tree)
    out_json = tmp_path / "report.json"
    assert main(["check", str(mini_tree), "--no-progress", "--json", str(out_json)]) == 1
    out = capsys.readouterr().out
    assert "Traceback" not in out
    assert "seq_1:\n  000001000000001  pc: " in out
    assert "(no sequence: test label without raw data):\n  000003000000000" in out
    assert out.strip().endswith("BROKEN: see above")
    data = json.loads(out_json.read_text())
    assert data["ok"] is False and data["frames"] == 7
    assert {"seq": "", "ts": "000003000000000"}.items() <= data["broken_frames"][0].items()


def test_cli_missing_root(tmp_path, capsys):
    assert main(["check", str(tmp_path / "nope")]) == 2
    assert "dataset root not found" in capsys.readouterr().err


@pytest.mark.slow  # ~3.7 s
@pytest.mark.parametrize("depth", ["quick", "default", "deep"])
def test_incomplete_manifest_reported_at_every_depth(mini_tree, depth):
    from klane.io import start_manifest

    manifest = start_manifest(mini_tree, "klane synth (test)")
    report = check_tree(mini_tree, depth=depth)
    assert not report.ok
    assert any("klane-manifest.json: incomplete tree: klane synth (test) started" in p for p in report.tree_problems)
    listed = mini_tree / "train/seq_1/calib_seq.txt"
    manifest.record(listed)
    manifest.finish()
    listed.unlink()
    problems = "\n".join(check_tree(mini_tree, depth=depth).tree_problems)
    assert "train/seq_1/calib_seq.txt: listed in klane-manifest.json but missing" in problems
    assert "incomplete" not in problems
    (mini_tree / "klane-manifest.json").write_text('{"format": "klane-manifest-1", "wri')
    problems = "\n".join(check_tree(mini_tree, depth=depth).tree_problems)
    assert "klane-manifest.json: not a klane manifest" in problems


def test_sequence_without_all_six_folders_is_named(mini_tree):
    import shutil

    shutil.rmtree(mini_tree / "train/seq_2/bev_image")
    shutil.rmtree(mini_tree / "train/seq_2/frontal_img")
    (mini_tree / "train/seq_3").mkdir()
    report = check_tree(mini_tree, depth="quick")
    problems = [p for p in report.tree_problems if "missing folder" in p]
    assert problems[0].startswith("seq_2: missing folder(s) bev_image, frontal_img in train/seq_2: the published")
    assert problems[1].startswith("seq_3: missing folder(s) pc, bev_tensor, bev_tensor_label, bev_image, bev_image")
    assert len(problems) == 2


def test_entries_the_published_loaders_fail_on(mini_tree):
    (mini_tree / "train/.DS_Store").write_bytes(b"x")
    (mini_tree / "test/._bev_tensor_label_000001200000003.pickle").write_bytes(b"x")
    (mini_tree / "train/seq_1/bev_tensor_label/.bev_tensor_label_000001000000001.pickle.ab12.tmp").write_bytes(b"")
    (mini_tree / "train/seq_1/pc/.pc_000001000000001.pcd.cd34.tmp").write_bytes(b"")  # not read by the loader
    (mini_tree / "train/seq_2/bev_tensor/bev_tensor_000002100000002.pickle").unlink()
    report = check_tree(mini_tree, depth="quick")
    tree = "\n".join(report.tree_problems)
    assert "train/.DS_Store: a hidden entry; the published loader reads every entry of train/ and fails on it" in tree
    assert "test/._bev_tensor_label_000001200000003.pickle: a hidden entry" in tree
    assert "bev_tensor_label_000001000000001.pickle.ab12.tmp: a temporary file left by an interrupted write" in tree
    assert ".pc_000001000000001.pcd.cd34.tmp" not in tree
    assert any(
        r.startswith("test frame has no bev_tensor: the published test loader")
        for r in report.broken[("seq_2", "000002100000002")]
    )


@pytest.mark.slow  # ~0.9 s
def test_nan_points_reported_by_deep(mini_tree, rng):
    points = mini_points(rng)
    points["x"][5] = np.nan
    points["z"][9] = np.inf
    write_pcd(mini_tree / "train/seq_2/pc/pc_000002000000001.pcd", points, data="binary")
    assert check_tree(mini_tree, depth="default").ok
    report = check_tree(mini_tree, depth="deep")
    assert report.broken == {
        ("seq_2", "000002000000001"): [
            (
                "pc: train/seq_2/pc/pc_000002000000001.pcd: 2 point(s) with NaN or infinite x, y or z (first: point 5); "
                "K-Lane stores a point without return as x = y = z = 0"
            )
        ]
    }


@pytest.mark.slow  # ~1.0 s
def test_bad_pillar_values_reported(mini_tree):
    pillars = np.zeros((1, 20736, 32, 7), np.float32)
    indices = np.zeros((1, 20736, 3), np.int64)
    pillars[0, 3, 0, 0] = np.nan
    indices[0, 4] = (0, 200, 1)
    path = mini_tree / "train/seq_1/bev_tensor/bev_tensor_000001100000002.pickle"
    path.write_bytes(pickle.dumps((pillars, indices)))
    assert check_tree(mini_tree, depth="quick").ok  # quick does not load pillar tensors
    for depth in ("default", "deep"):
        (reason,) = check_tree(mini_tree, depth=depth).broken[("seq_1", "000001100000002")]
        assert reason == (
            "bev_tensor: train/seq_1/bev_tensor/bev_tensor_000001100000002.pickle: invalid pillar tensor: 1 pillar(s) "
            "hold NaN or infinite features (first: pillar 3); 1 pillar index row(s) outside (0, 0..144, 0..144) "
            "(first: row 4 = (0, 200, 1))"
        )


@pytest.mark.slow  # ~1.7 s
@pytest.mark.parametrize("depth", ["quick", "default", "deep"])
def test_truncated_pickles_and_jpeg_at_every_depth(mini_tree, depth):
    cut = {
        "bev_tensor": mini_tree / "train/seq_1/bev_tensor/bev_tensor_000001000000001.pickle",
        "bev_image_label": mini_tree / "train/seq_2/bev_image_label/bev_image_label_000002000000001.pickle",
        "frontal_img": mini_tree / "train/seq_2/frontal_img/frontal_img_000002100000002.jpg",
    }
    for path in cut.values():
        raw = path.read_bytes()
        path.write_bytes(raw[: len(raw) * 2 // 3])
    report = check_tree(mini_tree, depth=depth)
    for kind, path in cut.items():
        seq, ts = path.parts[-3], path.stem.rsplit("_", 1)[1]
        assert any(r.startswith(f"{kind}: train/{seq}/") for r in report.broken[(seq, ts)]), report.render()
    if depth == "quick":
        assert "truncated pickle" in report.broken[("seq_1", "000001000000001")][0]


def test_older_description_form_is_a_note_not_a_problem(mini_tree):
    path = mini_tree / "description_frames_test.txt"
    path.write_text(path.read_text().replace(", 4, ", ",4, ") + "\n")
    report = check_tree(mini_tree, depth="quick")
    assert report.ok
    assert len(report.notes) == 2 and "the published training loader reads 2 of 2 line(s)" in report.notes[0]
    assert "notes (not counted as problems):\n  description_frames_test.txt: the published" in report.render()
    assert report.to_json()["notes"] == report.notes


def test_cli_max_points(mini_tree, capsys):
    assert main(["check", str(mini_tree), "--quick", "--no-progress", "--max-points", "1000"]) == 1
    out = capsys.readouterr().out
    assert "pc: train/seq_1/pc/pc_000001000000001.pcd: header claims 131072 points, more than the limit of 1000" in out
    for bad in ("0", "many"):
        with pytest.raises(SystemExit) as exc:
            main(["check", str(mini_tree), "--max-points", bad])
        assert exc.value.code == 2
        assert "argument --max-points" in capsys.readouterr().err


def test_cli_default_max_points_matches_the_reader():
    from klane.commands.check import DEFAULT_MAX_POINTS_TEXT
    from klane.io.pcd import DEFAULT_MAX_POINTS

    assert int(DEFAULT_MAX_POINTS_TEXT) == DEFAULT_MAX_POINTS


def test_grey_camera_image_reported(mini_tree):
    from PIL import Image

    path = mini_tree / "train/seq_1/frontal_img/frontal_img_000001000000001.jpg"
    Image.new("L", (1920, 1200)).save(path, format="JPEG")
    (reason,) = check_tree(mini_tree, depth="quick").broken[("seq_1", "000001000000001")]
    assert reason == "frontal_img: train/seq_1/frontal_img/frontal_img_000001000000001.jpg: image mode L, expected RGB"


@pytest.mark.slow  # ~0.6 s
def test_fifo_and_folder_named_like_frame_files(mini_tree):
    import os

    pc = mini_tree / "train/seq_1/pc/pc_000001000000001.pcd"
    pc.unlink()
    os.mkfifo(pc)  # reading it would block forever
    label = mini_tree / "train/seq_2/bev_tensor_label/bev_tensor_label_000002000000001.pickle"
    label.unlink()
    label.mkdir()
    report = check_tree(mini_tree, depth="quick")
    assert report.broken[("seq_1", "000001000000001")] == [
        "pc: train/seq_1/pc/pc_000001000000001.pcd: not a regular file"
    ]
    assert report.broken[("seq_2", "000002000000001")] == [
        "label: train/seq_2/bev_tensor_label/bev_tensor_label_000002000000001.pickle: not a regular file"
    ]
