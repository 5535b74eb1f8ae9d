"""Sparse inputs: the cache's pieces through the loader, made dense on the device, equal the dense host path."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "train"))
import train_fakes

from klane.data import InputCache, LaneDataset, collate
from klane.data.batches import model_inputs
from klane.data.cache import decode, encode
from klane.data.sparse import batch_bytes, collate_sparse, densify, item_entries, pack, unpack


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    return train_fakes.make_tree(tmp_path_factory.mktemp("kl") / "tree", n_train=3, n_test=2)


def test_pack_and_unpack_are_exact_for_any_dtype():
    rng = np.random.default_rng(0)
    for dtype in (np.float32, np.int32, np.float64):
        dense = (rng.random((3, 5, 7)) * (rng.random((3, 5, 7)) < 0.2) * 100).astype(dtype)
        pieces = pack(dense)
        assert pieces["index"].dtype == np.int32 and pieces["values"].dtype == dtype
        assert len(pieces["index"]) == np.count_nonzero(dense)
        back = unpack(**pieces)
        assert back.dtype == dense.dtype and np.array_equal(back, dense)


def test_densify_of_a_collated_batch_is_the_stacked_dense_batch():
    rng = np.random.default_rng(1)
    frames = [(rng.random((2, 6, 6)) * (rng.random((2, 6, 6)) < 0.3)).astype(np.float32) for _ in range(3)]
    frames[1][:] = 0  # a frame without a single non-zero
    items = [item_entries("proj", pack(f)) for f in frames]
    batch = collate_sparse(items, "proj")
    assert batch["proj.shape"] == (3, 2, 6, 6) and batch["proj.index"].dtype == torch.int32
    assert int(batch["proj.index"].max()) < 3 * 72  # one flat index over the batch: the frame offsets are added
    assert torch.equal(densify(batch, "proj", "cpu"), torch.from_numpy(np.stack(frames)))
    items[2] = item_entries("proj", pack(np.ones((2, 6, 5), np.float32)))
    with pytest.raises(ValueError, match="different shapes"):
        collate_sparse(items, "proj")


@pytest.mark.parametrize("kind", ["proj", "pillars"])
def test_sparse_items_make_the_dense_batch_on_the_device(tree, tmp_path, kind):
    """Cold (no cache entry yet) and warm (from the cache) sparse items give the dense path's model inputs, bit for
    bit, and the bytes of the batch drop more than 10x."""
    cache = tmp_path / "cache"
    dense = LaneDataset(tree, "train", kind, cache_dir=None)
    sparse = LaneDataset(tree, "train", kind, cache_dir=cache, sparse=True)
    cold = [sparse[i] for i in range(len(sparse))]
    assert len(list(cache.glob(f"*.{kind}.v*.bin"))) == len(sparse)
    warm = [sparse[i] for i in range(len(sparse))]
    assert not any(k in ("proj", "pillars") for k in warm[0])  # no dense image crossed the loader
    ref_batch = collate([dense[i] for i in range(len(dense))])
    ref = model_inputs(ref_batch, "cpu")
    for items in (cold, warm):
        batch = collate(items)
        got = model_inputs(batch, "cpu")
        assert got.keys() == ref.keys()
        for key in ref:
            assert got[key].dtype == ref[key].dtype and torch.equal(got[key], ref[key]), key
        assert torch.equal(batch["label"], ref_batch["label"]) and batch["index"].tolist() == [0, 1, 2]
        assert batch_bytes(ref_batch) > 10 * batch_bytes(batch)


def test_compacted_pillars_stay_dense(tree):
    ds = LaneDataset(tree, "test", "pillars", compact_pillars=True, sparse=True)
    assert not ds.sparse and "pillars" in ds[0]


def test_cache_entries_are_checked_before_they_are_trusted(tree, tmp_path):
    ds = LaneDataset(tree, "train", "proj", cache_dir=tmp_path / "c", sparse=True)
    first = ds[0]
    record = ds.records[0]
    cache = InputCache(tmp_path / "c")
    path = cache.path(record.ts, "proj")
    data = path.read_bytes()
    stamp, pieces = decode(data)
    assert encode(stamp, pieces) == data  # the layout round-trips
    assert np.array_equal(pieces["proj"]["values"], first["proj.values"])
    path.write_bytes(data[: len(data) // 2])  # torn
    assert cache.get(record.ts, "proj", record.paths["pc"]) is None
    bad = dict(pieces["proj"], index=pieces["proj"]["index"] + np.int32(2**30))  # indices beyond the shape
    path.write_bytes(encode(stamp, {"proj": bad}))
    assert cache.get(record.ts, "proj", record.paths["pc"], sparse=True) is None
    again = ds[0]  # recomputed and written again
    assert all(np.array_equal(again[k], first[k]) for k in first if k != "index")
