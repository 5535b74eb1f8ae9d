"""klane synth end to end: the tree passes klane check, labels are valid, output is deterministic."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from klane.sim import generate, plan_dataset


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "data"
    generate(out, frames=3, seed=7, preset="small", camera=True)
    return out


@pytest.mark.slow  # ~3.2 s
def test_tree_passes_klane_check(tree):
    from klane.cli import main

    assert main(["check", str(tree), "--no-progress"]) == 0


@pytest.mark.slow  # a 3-frame tree with camera images (~3 s)
def test_labels_and_descriptions(tree):
    from klane.io import DatasetIndex, read_label
    from klane.labels import validate_label

    index = DatasetIndex(tree)
    assert len(index.frames) == 3
    assert {f.split for f in index.frames} == {"train", "test"}
    for rec in index.frames:
        label = read_label(rec.paths["label"])
        assert validate_label(label) == []
        ids = set(np.unique(label[:, :144])) - {255}
        assert {2, 3} <= ids  # the ego lane's lines are always labelled
        assert rec.has("frontal_img") and rec.has("pc") and rec.has("bev_tensor")
        if rec.split == "test":
            assert rec.conditions[0] in ("daylight", "night")
            assert sum(w.startswith("occ") for w in rec.conditions) == 1
            assert rec.num_lanes == len(ids)


@pytest.mark.slow  # a 3-frame tree with camera images (~3 s)
def test_camera_image(tree):
    from PIL import Image

    imgs = sorted(tree.rglob("frontal_img_*.jpg"))
    assert imgs
    im = Image.open(imgs[0])
    assert im.size == (1920, 1200) and im.mode == "RGB"


def test_refuses_non_empty_dir(sim_tree):
    with pytest.raises(FileExistsError):
        generate(sim_tree, frames=1, seed=7, preset="small", camera=False)


@pytest.mark.slow  # ~4.6 s
def test_deterministic_across_workers_and_seed_sensitive(snapshot, tmp_path):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    generate(a, frames=2, seed=11, preset="small", camera=True, workers=1)
    generate(b, frames=2, seed=11, preset="small", camera=True, workers=2)
    generate(c, frames=2, seed=12, preset="small", camera=False, workers=1)
    da, db, dc = (
        {k: v for k, v in snapshot(t, relative=True).items() if not k.endswith("klane-manifest.json")}
        for t in (a, b, c)
    )  # the manifest records write times
    assert any(k.endswith(".jpg") for k in da)
    assert da == db
    assert da.keys() != dc.keys() or da != dc


def test_plan_presets():
    plans = plan_dataset(200, 0, "klane")
    assert len(plans) == 15
    assert sum(p.spec.frames for p in plans) == 200
    assert {p.spec.urban for p in plans} == {True, False} and {p.spec.night for p in plans} == {True, False}
    ts = [t for p in plans for t in p.ts]
    assert len(set(ts)) == len(ts) and all(len(t) == 15 and t.isdigit() for t in ts)
    secs = [int(t[:6]) + int(t[6:]) * 1e-9 for t in plans[0].ts]
    assert np.allclose(np.diff(secs), 0.1, atol=0.01)
    test_share = np.mean([x for p in plans for x in p.test])
    assert 0.4 < test_share < 0.6
    # Interleaved: test frames are not one block at the end of a sequence.
    assert any(p.test[0] != p.test[-1] or p.test[1] for p in plans)


@pytest.mark.slow  # ~0.6 s: a fresh interpreter
def test_no_torch_import():
    import subprocess

    code = "import sys, klane.sim, klane.sim.preview, klane.commands.synth; sys.exit('torch' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


@pytest.mark.slow  # ~1.1 s
def test_overwrite_replaces_the_tree(tmp_path):
    from klane.io import DatasetIndex

    out = tmp_path / "d"
    generate(out, frames=2, seed=3, preset="small", camera=False)
    (out / "notes.txt").write_text("keep me")
    generate(out, frames=1, seed=4, preset="small", camera=False, overwrite=True)
    assert len(DatasetIndex(out).frames) == 1  # no stale frame of the first run survives
    assert (out / "notes.txt").read_text() == "keep me"
    assert not list(out.rglob("*.tmp"))


@pytest.mark.parametrize("name", ["os1-128", "vlp-32"])
def test_other_sensors(name):
    from klane.bev import pillarize
    from klane.sim import SENSORS, build_world, simulate_frame, world_rng

    sensor = SENSORS[name]
    plan = plan_dataset(6, 1, "small")[0]
    world = build_world(world_rng(1, plan.spec.index), plan.spec)
    fr = simulate_frame(world, plan, 0, 1, sensor, camera=False, keep_scan=True)
    assert len(fr.points["x"]) == sensor.num_points
    ground = fr.scan.returned & (fr.scan.material == 0) & (fr.points["x"] > 0) & (fr.points["x"] < 40)
    assert abs(np.median(fr.points["z"][ground]) + 1.55) < 0.15
    pillars, _ = pillarize(fr.points)
    assert pillars.shape == (20736, 32, 7) and np.abs(pillars).sum() > 0


def test_cli_synth(tmp_path, capsys):
    from klane.cli import main

    out = tmp_path / "cli"
    assert (
        main(
            [
                "synth",
                str(out),
                "--frames",
                "1",
                "--seed",
                "2",
                "--preset",
                "small",
                "--no-camera",
                "--pcd-format",
                "binary",
            ]
        )
        == 0
    )
    assert main(["synth", str(out), "--frames", "1", "--seed", "2", "--preset", "small", "--no-camera"]) == 2
    assert "not empty" in capsys.readouterr().err
    pcd = next(out.rglob("*.pcd")).read_bytes()
    assert b"DATA binary" in pcd.split(b"\n", 11)[10]


@pytest.mark.slow  # a 3-frame tree with camera images (~3 s)
def test_derived_files_match_the_point_cloud(tree, tmp_path):
    """bev_tensor and bev_image equal what klane.bev derives from the written .pcd (ascii and binary)."""
    from klane.bev import bev_image_raster, pillarize
    from klane.io import DatasetIndex, read_bev_image, read_pcd, read_pillars

    bin_tree = generate(tmp_path / "bin", frames=1, seed=7, preset="small", camera=False, pcd_format="binary")
    for root in (tree, bin_tree):
        rec = DatasetIndex(root).frames[0]
        pts = read_pcd(rec.paths["pc"])
        assert len(pts) == 131072
        pillars, indices = read_pillars(rec.paths["bev_tensor"])
        p, i = pillarize(pts)
        assert np.array_equal(p.reshape(pillars.shape), pillars) and np.array_equal(i.reshape(indices.shape), indices)
        image, form = read_bev_image(rec.paths["bev_image"])
        assert form == "released" and image.dtype == np.float32 and np.array_equal(bev_image_raster(pts), image)


def test_manifest_lists_every_file_and_is_complete(sim_tree):
    from klane.io import read_manifest

    manifest = read_manifest(sim_tree)
    assert manifest is not None and manifest.complete and manifest.writer.startswith("klane synth")
    files = {
        p.relative_to(sim_tree).as_posix()
        for p in sim_tree.rglob("*")
        if p.is_file() and p.name != "klane-manifest.json"
    }
    assert files == set(manifest.files)
    assert manifest.not_written_by_klane() == []


@pytest.mark.slow  # ~0.8 s
def test_vlp32_tree_has_sensor_files_and_passes_check(tmp_path):
    from klane.cli import main
    from klane.io.sensor import read_sensor
    from klane.sim import SENSORS

    out = generate(tmp_path / "v", frames=2, seed=1, preset="small", camera=False, sensor="vlp-32")
    seqs = sorted((out / "train").glob("seq_*"))
    assert seqs
    for seq in seqs:
        spec = read_sensor(seq)
        assert spec.points_per_frame == SENSORS["vlp-32"].num_points and spec.camera_size is None
    assert main(["check", str(out), "--deep", "--no-progress"]) == 0


def test_labels_are_the_tools_counting_of_their_label_images(sim_tree):
    """The published tool's counting over each bev_image_label gives its bev_tensor_label, and the published
    loaders (restated) load every frame."""
    from klane.io import DatasetIndex, label_image_form, read_bev_image_label, read_label
    from klane.labels import count_label_image
    from tests.io.published_loaders import load_every_frame

    labelled = [r for r in DatasetIndex(sim_tree).frames if r.has("label")]
    assert labelled
    for rec in labelled:
        image = read_bev_image_label(rec.paths["bev_image_label"])
        assert label_image_form(image) == "released" and image.any()
        np.testing.assert_array_equal(count_label_image(image), read_label(rec.paths["label"]))
    items = load_every_frame(sim_tree, "train") + load_every_frame(sim_tree, "test")
    assert len(items) == len(labelled)
