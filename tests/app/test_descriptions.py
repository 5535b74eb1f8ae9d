"""Editing the whole description_frames_test.txt: read, check a draft, save (versioned, numbered backup)."""

from __future__ import annotations

import pytest

import klane.io
from tests.app.test_api import client_for
from tests.app.tree import OTHER_LINE, TS


def test_read_check_and_save_the_whole_file(tree):
    client = client_for(tree)
    path = tree / "description_frames_test.txt"
    got = client.get("/api/descriptions").json()
    assert got["text"] == path.read_text() and got["problems"] == [] and got["path"] == path.name
    new = got["text"].replace(f"{TS['test_a']},4, daylight, highway, occ0", f"{TS['test_a']},2, night, urban, occ5")
    assert client.post("/api/descriptions/check", json={"text": new}).json()["problems"] == []
    res = client.put("/api/descriptions", json={"text": new, "base_version": got["version"]})
    assert res.status_code == 200, res.text
    assert res.json()["changed"] == 1 and res.json()["backup"] == f"{path.name}.1.bak"
    assert path.read_text() == new and (tree / f"{path.name}.1.bak").read_text() == got["text"]
    desc = klane.io.read_test_descriptions(path)[TS["test_a"]]
    assert desc.num_lanes == 2 and set(desc.conditions) == {"night", "urban", "occ5"}
    # the frame list follows at once
    assert [f["ts"] for f in client.get("/api/frames?cond=occ5").json()["frames"]] == [TS["test_a"]]
    assert client.get(f"/api/frames/{TS['test_a']}/conditions").json()["num_lanes"] == 2
    # the old version is stale now
    stale = client.put("/api/descriptions", json={"text": got["text"], "base_version": got["version"]})
    assert stale.status_code == 409 and path.read_text() == new


def test_a_bad_draft_is_refused_and_nothing_written(snapshot, tree):
    client = client_for(tree)
    got = client.get("/api/descriptions").json()
    before = snapshot(tree)
    bad = got["text"] + "000123000000000,3, daylight, sunny, occ1\n" + f"{TS['test_b']},2, night, occ1\n"
    check = client.post("/api/descriptions/check", json={"text": bad}).json()
    assert len(check["problems"]) == 2 and "line 4" in check["problems"][0] and "sunny" in check["problems"][0]
    assert "line 5" in check["problems"][1] and "already described" in check["problems"][1]
    res = client.put("/api/descriptions", json={"text": bad, "base_version": got["version"]})
    assert res.status_code == 400 and "sunny" in res.json()["detail"] and "1 more" in res.json()["detail"]
    assert snapshot(tree) == before


def test_lines_of_frames_outside_the_tree_are_kept(tree):
    client = client_for(tree)
    got = client.get("/api/descriptions").json()
    assert OTHER_LINE in got["text"]
    text = got["text"].replace(
        f"{TS['test_b']},3, night, highway, curve, occ2", f"{TS['test_b']},3, night, highway, occ2"
    )
    res = client.put("/api/descriptions", json={"text": text, "base_version": got["version"]})
    assert res.status_code == 200
    assert OTHER_LINE in (tree / "description_frames_test.txt").read_text()
    assert client.get(f"/api/frames/{TS['test_b']}").json()["conditions"] == ["night", "highway", "occ2"]


@pytest.mark.parametrize(
    "name, words",
    [("train_a", "train frame"), ("unlabelled", "no label yet"), (None, "no frame of the tree")],
)
def test_a_line_that_klane_check_would_call_broken_is_refused(snapshot, tree, name, words):
    """A line for a frame without a label in test/ (klane check: "described but has no label in test/")."""
    client = client_for(tree)
    got = client.get("/api/descriptions").json()
    ts = TS[name] if name else "000123000000000"
    draft = got["text"].rstrip("\n") + f"\n{ts},3, daylight, urban, occ0\n"
    check = client.post("/api/descriptions/check", json={"text": draft}).json()
    assert len(check["problems"]) == 1 and ts in check["problems"][0] and words in check["problems"][0]
    before = snapshot(tree)
    res = client.put("/api/descriptions", json={"text": draft, "base_version": got["version"]})
    detail = res.json()["detail"]
    assert res.status_code == 400 and "klane check" in detail and "\n" not in detail and "nothing was written" in detail
    assert snapshot(tree) == before


def test_removing_a_test_frames_line_is_refused(snapshot, tree):
    client = client_for(tree)
    got = client.get("/api/descriptions").json()
    text = got["text"].replace(f"{TS['test_b']},3, night, highway, curve, occ2\n", "")
    before = snapshot(tree)
    res = client.put("/api/descriptions", json={"text": text, "base_version": got["version"]})
    assert res.status_code == 400 and TS["test_b"] in res.json()["detail"] and "klane check" in res.json()["detail"]
    assert snapshot(tree) == before
