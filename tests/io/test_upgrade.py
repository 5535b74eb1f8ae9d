"""``klane upgrade ROOT``: an older klane tree's labelling images rewritten in the released forms, in place.

Run as a user runs it: from a fresh folder with a relative ROOT, through klane.cli.main. Everything the user
labelled survives (the label image's colours remapped, pixel for pixel; labels untouched), every other file stays
byte-identical, klane check notes the older forms before and not after, and the published loaders (restated in
tests/io/published_loaders.py) still load every frame.
"""

from __future__ import annotations

import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest

import klane.io as kio
from klane import constants as C
from klane.cli import main
from klane.geometry.bev import bev_image_raster
from klane.geometry.labels import count_label_image
from klane.io.check import check_tree
from tests.io.conftest import make_mini_tree
from tests.io.published_loaders import load_every_frame

LEGACY_RASTER = np.full((1152, 576, 3), 7, np.uint8)  # an older klane RGB bev_image (its content is recomputed)


def legacy_label_image(seed: int) -> np.ndarray:
    """A hand-drawn label image in older klane's RGB colours: lane 2 a wobbly line, lane 4 a blob, lane 0 a dot."""
    rng = np.random.default_rng(seed)
    img = np.zeros((1152, 576, 3), np.uint8)
    rows = np.arange(80, 968)
    img[rows, 241 + np.cumsum(rng.integers(-1, 2, len(rows))) // 8] = C.LEGACY_LABEL_IMAGE_COLOURS_RGB[2]
    img[500:507, 400:405] = C.LEGACY_LABEL_IMAGE_COLOURS_RGB[4]
    img[10, 10] = C.LEGACY_LABEL_IMAGE_COLOURS_RGB[0]
    return img


@pytest.fixture(scope="module")
def _legacy_template(tmp_path_factory) -> Path:
    root = make_mini_tree(tmp_path_factory.mktemp("legacy") / "KLane", np.random.default_rng(0))
    for n, rec in enumerate(kio.DatasetIndex(root).frames):
        rec.paths["bev_image"].write_bytes(pickle.dumps(LEGACY_RASTER, protocol=4))
        rec.paths["bev_image_label"].write_bytes(pickle.dumps(legacy_label_image(n), protocol=4))
        if "label" in rec.paths:  # the label the tool counted from that drawing (klane check compares the two)
            label = count_label_image(kio.upgrade_label_image(legacy_label_image(n)))
            kio.write_label(rec.paths["label"], label, overwrite=True)
    return root


@pytest.fixture
def legacy(_legacy_template, tmp_path, monkeypatch) -> Path:
    """A fresh copy of the older tree in a fresh current folder: ROOT is the relative name "KLane"."""
    folder = tmp_path / "fresh"
    folder.mkdir()
    shutil.copytree(_legacy_template, folder / "KLane")
    monkeypatch.chdir(folder)
    return Path("KLane")


@pytest.mark.slow  # ~0.8 s
def test_check_notes_the_older_forms_and_names_the_command(legacy):
    report = check_tree(legacy)
    assert report.ok, report.render()
    notes = [n for n in report.notes if "klane upgrade KLane" in n]
    assert len(notes) == 2
    assert notes[0].startswith("6 bev_image file(s) in the RGB picture form older klane wrote")
    assert notes[1].startswith("6 bev_image_label file(s) in older klane's RGB lane colours")
    quick = check_tree(legacy, depth="quick").notes  # quick mode tells the bev_image forms by size only
    assert any(n.startswith("6 bev_image file(s)") for n in quick) and not any(
        "bev_image_label file" in n for n in quick
    )


@pytest.mark.slow  # about 5 s: six clouds recomputed, the tree checked and loaded twice
def test_upgrade_rewrites_in_place_keeps_everything_else_and_the_drawing(snapshot, legacy, capsys):
    before = snapshot(legacy, relative=True)
    index = kio.DatasetIndex(legacy)
    assert main(["upgrade", "KLane", "--dry-run"]) == 0
    assert "would rewrite 12 file(s)" in capsys.readouterr().out and snapshot(legacy, relative=True) == before
    assert main(["upgrade", "KLane"]) == 0
    out = capsys.readouterr().out
    assert "KLane: rewrote 12 file(s) in the released form; 0 already released, 0 kept, 0 problem(s)" in out
    after = snapshot(legacy, relative=True)
    rewritten = {k for k in before if k.split("/")[-2:-1] in (["bev_image"], ["bev_image_label"])}
    assert len(rewritten) == 12
    assert {k for k in before if before[k] != after.get(k)} == rewritten  # every other file byte-identical
    assert set(after) - set(before) == {"klane-manifest.json"}
    for n, rec in enumerate(index.frames):
        image, form = kio.read_bev_image(rec.paths["bev_image"])
        assert form == "released"
        np.testing.assert_array_equal(image, bev_image_raster(kio.read_pcd(rec.paths["pc"])))
        label_image = kio.read_bev_image_label(rec.paths["bev_image_label"])
        assert kio.label_image_form(label_image) == "released"
        old = legacy_label_image(n)
        for k in range(6):  # the same pixels, lane k's old colour now the tool's
            np.testing.assert_array_equal(
                np.all(label_image == C.TOOL_LANE_COLOURS_BGR[k], axis=2),
                np.all(old == C.LEGACY_LABEL_IMAGE_COLOURS_RGB[k], axis=2),
            )
        assert (label_image.any(axis=2) == old.any(axis=2)).all()
    manifest = kio.read_manifest(legacy)
    assert manifest.complete and manifest.writer.startswith("klane upgrade")
    # Recomputed rasters are klane's; the hand-drawn label images are not (synth --overwrite must keep them).
    assert sorted(manifest.files) == sorted(k for k in rewritten if "/bev_image/" in k)
    report = check_tree(legacy)
    assert report.ok and not [n for n in report.notes if "klane upgrade" in n]
    assert len(load_every_frame(legacy, "train")) == 3 and len(load_every_frame(legacy, "test")) == 2
    # Again: nothing left to do, nothing written.
    assert main(["upgrade", "KLane"]) == 0
    assert "rewrote 0 file(s) in the released form; 12 already released" in capsys.readouterr().out
    assert snapshot(legacy, relative=True) == after


@pytest.mark.slow  # ~1.1 s
def test_a_klane_written_label_image_stays_listed(legacy):
    rec = kio.DatasetIndex(legacy).frames[0]
    manifest = kio.start_manifest(legacy, "klane synth test")
    manifest.record(rec.paths["bev_image_label"])
    manifest.finish()
    assert main(["upgrade", "KLane"]) == 0
    after = kio.read_manifest(legacy)
    assert after.unchanged(rec.paths["bev_image_label"]) and after.unchanged(rec.paths["bev_image"])


@pytest.mark.slow  # ~1.0 s
def test_files_it_cannot_upgrade_are_named_and_left_alone(legacy, capsys):
    frames = kio.DatasetIndex(legacy).frames
    odd = frames[0].paths["bev_image_label"]
    img = legacy_label_image(0)
    img[3, 3] = (1, 2, 3)  # a colour of neither palette: nothing is guessed
    odd.write_bytes(pickle.dumps(img, protocol=4))
    cut = frames[1].paths["bev_image"]
    cut.write_bytes(cut.read_bytes()[:1000])
    no_pc = frames[5].paths  # the unlabelled frame: without its cloud the raster cannot be recomputed
    no_pc["pc"].unlink()
    kept = {p: p.read_bytes() for p in (odd, cut, no_pc["bev_image"])}
    assert main(["upgrade", "KLane"]) == 1
    out = capsys.readouterr().out
    assert "rewrote 9 file(s)" in out and "1 kept, 2 problem(s)" in out
    assert f"problem: {odd}: holds colours of neither the labelling tool's nor older klane's lane palette" in out
    assert f"problem: {cut}: not a valid pickle of numpy arrays" in out
    assert f"kept: {no_pc['bev_image']}: no point cloud to recompute the intensity raster from" in out
    assert all(p.read_bytes() == data for p, data in kept.items())


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: None, "KLane: no such folder (expected a K-Lane root holding train/)"),
        (lambda: Path("KLane").write_text("x"), "KLane: no such folder (expected a K-Lane root holding train/)"),
        (lambda: Path("KLane").mkdir(), "KLane: not a K-Lane tree (no train/ folder)"),
    ],
)
def test_bad_roots_fail_in_one_line(tmp_path, monkeypatch, capsys, make, message):
    monkeypatch.chdir(tmp_path)
    make()
    assert main(["upgrade", "KLane"]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [f"klane upgrade: {message}"]


@pytest.mark.slow  # ~1.1 s
def test_an_unwritable_tree_fails_before_any_write(snapshot, legacy, capsys):
    from tests.hostile.test_synth import _make_unwritable, _restore

    folder = legacy / "train" / "seq_2" / "bev_image_label"
    before = snapshot(legacy, relative=True)
    _make_unwritable(folder)
    try:
        assert main(["upgrade", "KLane"]) == 2
    finally:
        _restore(folder)
    err = capsys.readouterr().err.strip()
    assert err.startswith("klane upgrade: ") and "\n" not in err
    assert err.endswith("bev_image_label: not writable (Operation not permitted); ROOT KLane needs a writable folder")
    assert snapshot(legacy, relative=True) == before
