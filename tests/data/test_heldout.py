"""Validation on train frames held out of training (data.val_split="heldout", the default), never the test split."""

from __future__ import annotations

import dataclasses

from klane.config import DataConfig, load_preset
from klane.data import build_dataset
from klane.io import FrameRecord
from klane.io.split import heldout_frames
from tests.io.conftest import make_mini_tree


def _records(seqs: dict[str, int]) -> list[FrameRecord]:
    return [
        FrameRecord(seq, f"{n:06d}{k:09d}", "train")
        for n, (seq, count) in enumerate(seqs.items(), 1)
        for k in range(count)
    ]


def test_whole_sequences_are_held_out():
    klane = _records({f"seq_{n}": 10 for n in range(1, 16)})  # K-Lane's 15 sequences
    held = heldout_frames(klane)
    assert {r.seq for r in klane if r.ts in held} == {"seq_14", "seq_15"}  # whole drives, the last by number
    two = _records({"seq_2": 3, "seq_10": 4})
    assert {r.seq for r in two if r.ts in heldout_frames(two)} == {"seq_10"}  # by number, not by name
    assert heldout_frames(two, fraction=1.0) != {r.ts for r in two}  # never every frame


def test_one_sequence_holds_out_its_last_stretch():
    one = _records({"seq_1": 20})
    assert heldout_frames(one) == {r.ts for r in one[-2:]}
    assert heldout_frames(one[:1]) == set()


def test_training_drops_the_held_out_frames_and_validation_gets_only_them(tmp_path, rng):
    root = make_mini_tree(tmp_path / "KLane", rng, ascii_ts="", pickles=False)
    data = DataConfig(data_root=str(root), cache_dir="none")
    assert data.val_split == "heldout"
    train = build_dataset(data, "train", "proj")
    val = build_dataset(data, data.val_split, "proj")
    assert {r.seq for r in train.records} == {"seq_1"} and {r.seq for r in val.records} == {"seq_2"}
    assert all(r.split == "train" for r in val.records)  # no test frame is ever validated on
    published = dataclasses.replace(data, val_split="test")  # the published behaviour, one option away
    assert len(build_dataset(published, "train", "proj")) == 3
    assert {r.split for r in build_dataset(published, "test", "proj").records} == {"test"}


def test_paper_presets_validate_held_out_and_the_demo_on_its_last_epoch_only():
    assert load_preset("proj28-gfc-t3").data.val_split == "heldout"
    demo = load_preset("demo")
    assert demo.data.val_split == "test" and demo.train.val_every == demo.train.epochs
