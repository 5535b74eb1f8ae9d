"""Putting frames into the test split from the app (POST /api/split): klane split's rules and files exactly (the
label moves to test/, description_frames_test.txt gains the frame's line), under the app's save lock, all or
nothing; and back to train."""

from __future__ import annotations

import json
import shutil

import pytest

import klane.io
from klane.cli import main
from tests.app.test_api import client_for
from tests.app.tree import TS


def _split(client, frames, to="test", conditions=("occ1",)):
    return client.post("/api/split", json={"frames": list(frames), "to": to, "conditions": list(conditions)})


@pytest.mark.slow  # ~0.9 s
def test_frames_go_into_the_test_split_as_klane_split_puts_them(tree, tmp_path, monkeypatch):
    twin = tmp_path / "twin" / "KLane"
    shutil.copytree(tree, twin)
    client = client_for(tree)
    res = _split(client, [TS["train_a"], TS["train_b"]], conditions=["curve", "occ1"])
    assert res.status_code == 200, res.text
    assert res.json()["moved"] == [TS["train_a"], TS["train_b"]]
    monkeypatch.chdir(twin.parent)  # the same move by the command, as docs/format.md writes it
    cli = ["split", "KLane", "--frame", TS["train_a"], "--frame", TS["train_b"], "--conditions", "curve,occ1"]
    assert main(cli) == 0
    desc = (tree / "description_frames_test.txt").read_bytes()
    assert desc == (twin / "description_frames_test.txt").read_bytes()
    for ts in (TS["train_a"], TS["train_b"]):
        assert (tree / "test" / f"bev_tensor_label_{ts}.pickle").is_file()
        assert not (tree / "train" / "seq_1" / "bev_tensor_label" / f"bev_tensor_label_{ts}.pickle").exists()
    line = klane.io.read_test_descriptions(tree / "description_frames_test.txt")[TS["train_a"]]
    assert set(line.conditions) == {"urban", "daylight", "curve", "occ1"}  # the sequence's time and road words
    # the app follows at once: the frame list's filter, the conditions, the frame's label path
    tests = [f["ts"] for f in client.get("/api/frames?split=test").json()["frames"]]
    assert TS["train_a"] in tests and TS["train_b"] in tests
    cond = client.get(f"/api/frames/{TS['train_a']}/conditions").json()
    assert cond["is_test"] and cond["exists"] and "curve" in cond["conditions"]
    label = client.get(f"/api/frames/{TS['train_a']}/label").json()
    assert label["exists"] and label["path"].startswith("test/")
    assert not [p for p in klane.io.DatasetIndex(tree).problems if TS["train_a"] in str(p)]
    # and back to train: the line goes, every other line byte for byte
    back = _split(client, [TS["train_a"]], to="train", conditions=())
    assert back.status_code == 200, back.text
    assert TS["train_a"] not in klane.io.read_test_descriptions(tree / "description_frames_test.txt")
    assert (tree / "train" / "seq_1" / "bev_tensor_label" / f"bev_tensor_label_{TS['train_a']}.pickle").is_file()
    assert client.get(f"/api/frames/{TS['train_a']}").json()["split"] == "train"
    assert not (tree / ".klane-split.json").exists()


@pytest.mark.parametrize(
    "frames, conditions, words",
    [
        (["train_a"], [], "occ0..occ6"),
        (["train_a"], ["occ1", "occ2"], "occ"),
        (["train_a"], ["night", "occ1"], "night"),
        (["unlabelled"], ["occ1"], "no label yet"),
        (["train_a", "unlabelled"], ["occ1"], "no label yet"),
    ],
)
def test_a_bad_move_changes_nothing(snapshot, tree, frames, conditions, words):
    client = client_for(tree)
    before = snapshot(tree)
    res = _split(client, [TS[f] for f in frames], conditions=conditions)
    assert res.status_code == 400 and words in res.json()["detail"] and "\n" not in res.json()["detail"]
    assert snapshot(tree) == before
    assert client.get(f"/api/frames/{TS['train_a']}").json()["split"] == "train"


def _killed_split(tree):
    """What a split killed mid-way leaves: its journal, train_b's label moved, the description file not written."""
    src = tree / "train" / "seq_1" / "bev_tensor_label" / f"bev_tensor_label_{TS['train_b']}.pickle"
    dst = tree / "test" / src.name
    plan = {"moves": [[str(src.relative_to(tree)), str(dst.relative_to(tree))]]}
    plan["descriptions"] = (tree / "description_frames_test.txt").read_text()
    (tree / ".klane-split.json").write_text(json.dumps(plan))
    src.rename(dst)
    return src, dst


@pytest.mark.parametrize("when", ["before the app starts", "while the app runs"])
def test_an_unfinished_split_is_undone_first(tree, when):
    if when == "before the app starts":
        src, dst = _killed_split(tree)
        client = client_for(tree)  # the app's start-up undoes it before it indexes the tree
        assert src.is_file() and not dst.exists() and not (tree / ".klane-split.json").exists()
        assert client.get(f"/api/frames/{TS['train_b']}").json()["split"] == "train"
    else:
        client = client_for(tree)
        src, dst = _killed_split(tree)
    assert _split(client, [TS["train_a"]]).status_code == 200
    assert src.is_file() and not dst.exists() and not (tree / ".klane-split.json").exists()
    assert TS["train_b"] not in klane.io.read_test_descriptions(tree / "description_frames_test.txt")


def test_klane_split_waits_for_no_app_save_and_says_who_holds_the_tree(tree, capsys, monkeypatch):
    """While the app holds its save lock (the flock every tree writer takes), `klane split` refuses in one line."""
    client = client_for(tree)
    state = client.app.state.klane
    monkeypatch.chdir(tree.parent)
    with state.write_lock:
        assert main(["split", "KLane", "--frame", TS["train_a"], "--conditions", "occ0"]) == 2
    err = capsys.readouterr().err
    assert "klane app" in err and len(err.strip().splitlines()) == 1
    assert (tree / "train" / "seq_1" / "bev_tensor_label" / f"bev_tensor_label_{TS['train_a']}.pickle").is_file()
