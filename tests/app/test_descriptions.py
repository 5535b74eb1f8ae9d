"""Editing the whole description_frames_test.txt: read, check a draft, save (versioned, numbered backup)."""

from __future__ import annotations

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
    text = got["text"].replace(f"{TS['test_b']},3, night, highway, curve, occ2\n", "")
    res = client.put("/api/descriptions", json={"text": text, "base_version": got["version"]})
    assert res.status_code == 200
    assert OTHER_LINE in (tree / "description_frames_test.txt").read_text()
    assert "without a line" in client.get("/api/descriptions").json()["notes"][0]
    assert client.get(f"/api/frames/{TS['test_b']}").json()["conditions"] == []
