"""klane split: labelled frames or whole sequences into the test split and back, all or nothing."""

from __future__ import annotations

import os

import pytest

import klane.io as kio
import klane.io.split as ksplit
from klane import cli
from klane.errors import InputError
from klane.io.check import check_tree
from tests.io import published_loaders

SEQ1_TRAIN = ("000001000000001", "000001100000002")


@pytest.mark.slow
def test_a_sequence_into_test_and_back(mini_tree, snapshot):
    before = snapshot(mini_tree)
    old_lines = (mini_tree / "description_frames_test.txt").read_bytes()
    result = ksplit.split_frames(mini_tree, seqs=["1"], conditions=["curve", "occ1"])
    assert sorted(ts for _, ts in result.moved) == list(SEQ1_TRAIN) and len(result.already) == 1
    index = kio.DatasetIndex(mini_tree)
    assert sorted(r.ts for r in index.split("test") if r.seq == "seq_1") == sorted((*SEQ1_TRAIN, "000001200000003"))
    moved = index.frame(SEQ1_TRAIN[0])
    assert moved.conditions == ("urban", "daylight", "curve", "occ1") and moved.num_lanes == 1
    text = (mini_tree / "description_frames_test.txt").read_bytes()
    assert text.startswith(old_lines + b"\n") and not text.endswith(b"\n")  # old lines kept byte for byte
    assert check_tree(mini_tree).ok
    assert len(published_loaders.load_every_frame(mini_tree, "test")) == 4  # both published loaders read it
    assert len(published_loaders.load_every_frame(mini_tree, "train")) == 1
    back = ksplit.split_frames(mini_tree, frames=list(SEQ1_TRAIN), to="train")
    assert len(back.moved) == 2
    assert snapshot(mini_tree) == before  # reversible: byte for byte the tree it was


def test_bad_conditions_or_names_change_nothing(mini_tree_light, snapshot):
    before = snapshot(mini_tree_light)
    with pytest.raises(InputError, match="occ0..occ6"):
        ksplit.split_frames(mini_tree_light, seqs=["seq_1"], conditions=["curve"])
    with pytest.raises(InputError, match="no sequence seq_9"):
        ksplit.split_frames(mini_tree_light, seqs=["9"], conditions=["occ0"])
    with pytest.raises(InputError, match="no label yet"):
        ksplit.split_frames(mini_tree_light, frames=["000002200000003"], conditions=["occ0"])
    assert snapshot(mini_tree_light) == before


def test_a_failure_mid_way_puts_everything_back(mini_tree_light, snapshot, monkeypatch):
    before = snapshot(mini_tree_light)
    real, calls = os.rename, []

    def flaky(src, dst):
        calls.append(src)
        if len(calls) == 2:
            raise OSError(28, "No space left on device", str(dst))
        real(src, dst)

    monkeypatch.setattr(ksplit.os, "rename", flaky)
    with pytest.raises(OSError):
        ksplit.split_frames(mini_tree_light, seqs=["1"], conditions=["occ0"])
    assert snapshot(mini_tree_light) == before and not (mini_tree_light / ksplit.JOURNAL).exists()


@pytest.mark.slow  # ~2 s: the command line imports every command
def test_a_killed_split_is_undone_by_the_next(mini_tree_light, snapshot, monkeypatch):
    before = snapshot(mini_tree_light)
    real, calls = os.rename, []

    def killed(src, dst):
        calls.append(src)
        if len(calls) == 2:
            raise SystemExit(137)
        real(src, dst)

    monkeypatch.setattr(ksplit.os, "rename", killed)
    monkeypatch.setattr(ksplit, "_roll_back", lambda *a: None)  # a kill runs no clean-up
    with pytest.raises(SystemExit):
        ksplit.split_frames(mini_tree_light, seqs=["1"], conditions=["occ0"])
    monkeypatch.undo()
    assert (mini_tree_light / ksplit.JOURNAL).exists() and snapshot(mini_tree_light) != before
    assert cli.main(["split", str(mini_tree_light)]) == 0  # klane split ROOT alone finishes the undo
    assert snapshot(mini_tree_light) == before and not ksplit.recover_split(mini_tree_light)
    assert cli.main(["split", str(mini_tree_light)]) == 2  # nothing left to undo, nothing named


@pytest.mark.slow  # ~2 s: the command line imports every command
def test_command_line_from_a_fresh_folder(mini_tree_light, monkeypatch, capsys):
    monkeypatch.chdir(mini_tree_light.parent)
    assert cli.main(["split", "KLane", "--frame", SEQ1_TRAIN[1]]) == 2
    assert "--conditions: required" in capsys.readouterr().err
    assert cli.main(["split", "KLane", "--frame", SEQ1_TRAIN[1], "--conditions", "occ0"]) == 0
    assert "moved 1 frames into test (seq_1)" in capsys.readouterr().out
    assert kio.DatasetIndex("KLane").frame(SEQ1_TRAIN[1]).split == "test"
    assert cli.main(["split", "KLane", "--frame", SEQ1_TRAIN[1], "--to", "train"]) == 0
    assert kio.DatasetIndex("KLane").frame(SEQ1_TRAIN[1]).split == "train"
