"""klane.data: items from a K-Lane tree, the exact preprocessing cache, collate."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "train"))
import train_fakes

from klane import bev
from klane.data import InputCache, LaneDataset, collate
from klane.io import read_pcd


@pytest.fixture
def tree(tmp_path):
    return train_fakes.make_tree(tmp_path / "kl")


@pytest.mark.parametrize("kind", ["proj", "pillars"])
def test_items_match_direct_preprocessing_and_cache_is_exact(tree, tmp_path, kind, monkeypatch):
    cache_dir = tmp_path / "cache"
    ds = LaneDataset(tree, "train", kind, cache_dir=cache_dir)
    assert len(ds) == 2
    first = ds[0]
    points = read_pcd(ds.records[0].paths["pc"])
    if kind == "proj":
        expected = {"proj": bev.project(points)}
        assert first["proj"].shape == (3, 1152, 1152) and first["proj"].dtype == np.float32
    else:
        p, i = bev.pillarize(points)
        expected = {"pillars": p, "pillar_indices": i}
        assert first["pillars"].shape == (20736, 32, 7)
    for key, value in expected.items():
        assert np.array_equal(first[key], value) and first[key].dtype == value.dtype
    assert first["label"].shape == (144, 150) and first["label"].dtype == np.uint8
    assert len(list(cache_dir.glob(f"*.{kind}.v*.bin"))) == 1
    # Second read comes from the cache (the cloud is not parsed again) and is bit-identical.
    monkeypatch.setattr("klane.io.read_pcd", lambda *a, **k: (_ for _ in ()).throw(AssertionError("re-parsed")))
    again = ds[0]
    for key in expected:
        assert np.array_equal(again[key], first[key]) and again[key].dtype == first[key].dtype


def test_cache_invalidated_when_source_changes(tree, tmp_path):
    ds = LaneDataset(tree, "train", "proj", cache_dir=tmp_path / "c")
    ds[0]
    cache = InputCache(tmp_path / "c")
    src = ds.records[0].paths["pc"]
    assert cache.get(ds.records[0].ts, "proj", src) is not None
    st = os.stat(src)
    os.utime(src, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert cache.get(ds.records[0].ts, "proj", src) is None
    # a torn entry is recomputed, not trusted
    cache.path(ds.records[0].ts, "proj").write_bytes(b"garbage")
    assert cache.get(ds.records[0].ts, "proj", src) is None
    assert ds[0]["proj"].shape == (3, 1152, 1152)


def test_collate_and_errors(tree):
    ds = LaneDataset(tree, "test", "pillars", cache_dir=None)
    batch = collate([ds[0], ds[1]])
    assert batch["pillars"].shape == (2, 20736, 32, 7) and batch["pillars"].dtype == torch.float32
    assert batch["pillar_indices"].dtype == torch.int64 and batch["label"].dtype == torch.uint8
    assert batch["index"].tolist() == [0, 1]
    with pytest.raises(ValueError, match="input kind"):
        LaneDataset(tree, "test", "voxels")
    with pytest.raises(FileNotFoundError, match="no labelled frames"):
        LaneDataset(tree, "unlabelled", "proj")


def test_compact_pillars_give_identical_eval_outputs(tree):
    from klane.models import build

    full = LaneDataset(tree, "test", "pillars")
    compact = LaneDataset(tree, "test", "pillars", compact_pillars=True)
    a, b = full[0], compact[0]
    assert len(b["pillars"]) < len(a["pillars"]) == 20736
    assert np.array_equal(b["label"], a["label"])
    torch.manual_seed(0)
    model = build(
        "pillars-gfc-t1", encoder_channels=8, hidden_dim=64, mlp_dim=64, c_out=16, head_hidden=8, heads=2, dim_head=16
    ).eval()
    with torch.no_grad():
        out_full = model({k: v for k, v in collate([a, full[1]]).items() if k.startswith("pillar")})
        batch = collate([b, compact[1]])  # different lengths: padded with empty pillars
        assert batch["pillars"].shape[1] == max(len(b["pillars"]), len(compact[1]["pillars"]))
        out_compact = model({k: v for k, v in batch.items() if k.startswith("pillar")})
    for key in ("conf", "cls_logits"):
        assert torch.allclose(out_full[key], out_compact[key], atol=1e-5), key
