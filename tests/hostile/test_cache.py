"""A damaged input-cache entry (one flipped bit of a value, of an index, of the header) is detected by its checksum,
recomputed and never used: the loader neither crashes nor puts a value in another place or another frame."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "train"))
import train_fakes

from klane.data import InputCache, LaneDataset, collate
from klane.data.cache import decode


def _offset(data: bytearray, array: np.ndarray) -> int:
    """The byte offset of a view of ``data`` inside it."""
    return array.ctypes.data - np.frombuffer(data, np.uint8).ctypes.data


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    """A tiny tree and its items as computed without a cache."""
    root = train_fakes.make_tree(tmp_path_factory.mktemp("cache") / "kl")
    fresh = LaneDataset(root, "train", "proj", cache_dir=None, sparse=True)
    return root, [fresh[i] for i in range(len(fresh))]


@pytest.fixture
def cached(tree, tmp_path):
    """(dataset with its proj cache filled by one pass, the items as computed without a cache)."""
    root, expected = tree
    ds = LaneDataset(root, "train", "proj", cache_dir=tmp_path / "cache", sparse=True)
    for i in range(len(ds)):
        ds[i]
    return ds, expected


def _flip(path: Path, where: str) -> None:
    data = bytearray(path.read_bytes())
    _, pieces = decode(data)
    index, values = pieces["proj"]["index"], pieces["proj"]["values"]
    k = len(index) // 2
    if where == "value":
        byte = _offset(data, values) + k * values.itemsize
        bit = 3
    elif where == "index, in range":
        byte = _offset(data, index) + k * index.itemsize + 2  # +2**16: still inside the image, another place
        bit = 0
    elif where == "index, out of range":
        byte = _offset(data, index) + k * index.itemsize + 3  # +2**30: past the image, into another frame
        bit = 6
    else:  # the header's JSON
        byte = data.index(b'"nnz"') + 1
        bit = 0
    data[byte] ^= 1 << bit
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("where", ["value", "index, in range", "index, out of range", "header"])
def test_a_flipped_bit_is_recomputed_never_used(cached, where, caplog):
    ds, expected = cached
    rec = ds.records[0]
    path = ds.cache.path(rec.ts, "proj")
    _flip(path, where)
    assert ds.cache.get(rec.ts, "proj", rec.paths["pc"], sparse=True) is None  # detected, not served
    items = [ds[0], ds[1]]  # loads, recomputes, rewrites the entry
    batch, want = collate(items), collate(expected)
    for key in ("proj.index", "proj.values"):
        assert torch.equal(batch[key], want[key]), key
    assert "recomputing" in caplog.text
    again = ds.cache.get(rec.ts, "proj", rec.paths["pc"], sparse=True)  # the rewritten entry is good again
    assert again is not None and np.array_equal(again["proj.values"], expected[0]["proj.values"])


def test_an_untouched_entry_is_served(cached):
    ds, expected = cached
    rec = ds.records[1]
    got = InputCache(ds.cache.root).get(rec.ts, "proj", rec.paths["pc"], sparse=True)
    assert got is not None and np.array_equal(got["proj.index"], expected[1]["proj.index"])


@pytest.mark.parametrize("index", [[7, 3], [3, 3], [0, 3 * 1152 * 1152]], ids=["descending", "repeated", "past"])
def test_a_crafted_entry_with_a_good_checksum_is_still_checked(cached, index):
    """Indices that would put a value elsewhere (out of order, twice, past the image: into the next frame of a batch)
    are refused even when the entry's checksum is right (written so on purpose)."""
    from klane.data.cache import _stamp, encode

    ds, expected = cached
    rec = ds.records[0]
    pieces = {
        "proj": {
            "index": np.asarray(index, np.int32),
            "values": np.ones(2, np.float32),
            "shape": np.asarray([3, 1152, 1152]),
        }
    }
    ds.cache.path(rec.ts, "proj").write_bytes(encode(_stamp(rec.paths["pc"]), pieces))
    assert ds.cache.get(rec.ts, "proj", rec.paths["pc"], sparse=True) is None
    assert np.array_equal(ds[0]["proj.values"], expected[0]["proj.values"])
