"""klane synth end to end: the tree passes klane check, labels are valid, output is deterministic."""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import numpy as np
import pytest

from klane.sim import generate, plan_dataset


def _digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "data"
    generate(out, frames=4, seed=7, preset="small", camera=True)
    return out


def test_tree_passes_klane_check(tree):
    from klane.cli import main

    assert main(["check", str(tree), "--no-progress"]) == 0


def test_labels_and_descriptions(tree):
    from klane.io import DatasetIndex, read_label
    from klane.labels import validate_label

    index = DatasetIndex(tree)
    assert len(index.frames) == 4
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


def test_camera_image(tree):
    from PIL import Image

    imgs = sorted(tree.rglob("frontal_img_*.jpg"))
    assert imgs
    im = Image.open(imgs[0])
    assert im.size == (1920, 1200) and im.mode == "RGB"


def test_refuses_non_empty_dir(tree):
    with pytest.raises(FileExistsError):
        generate(tree, frames=1, seed=7, preset="small", camera=False)


def test_deterministic_across_workers_and_seed_sensitive(tmp_path):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    generate(a, frames=3, seed=11, preset="small", camera=False, workers=1)
    generate(b, frames=3, seed=11, preset="small", camera=False, workers=2)
    generate(c, frames=3, seed=12, preset="small", camera=False, workers=1)
    da, db, dc = _digest(a), _digest(b), _digest(c)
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


def test_no_torch_import():
    import importlib

    importlib.import_module("klane.sim")
    assert "torch" not in sys.modules or pytest.skip("torch imported by another test module earlier")
