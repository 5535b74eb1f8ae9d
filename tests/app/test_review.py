"""Review states: kept beside the vertices sidecar (never in the published files), tied to the label's version,
set under the save rules (409 on a label that changed since it was looked at), counted per sequence."""

from __future__ import annotations

import json

import pytest

import klane.io
from klane.io import review as RV
from tests.app.test_api import client_for, lanes_json
from tests.app.tree import TS, lane_polylines


def _set(client, ts, state, version=None):
    version = version or client.get(f"/api/frames/{ts}").json()["versions"]["label"]
    return client.put(f"/api/frames/{ts}/review", json={"state": state, "base_version": version})


def _published_listing(root):
    """Every file outside hidden folders: what the published loaders may list."""
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if not any(s.startswith(".") for s in p.parts))


@pytest.mark.slow  # ~1 s
def test_states_are_set_counted_and_kept_beside_the_vertices(tree):
    client = client_for(tree)
    before = _published_listing(tree)
    assert client.get(f"/api/frames/{TS['train_a']}/review").json()["state"] == "labelled"
    assert client.get(f"/api/frames/{TS['unlabelled']}/review").json()["state"] == "unlabelled"
    assert _set(client, TS["train_a"], "reviewed").status_code == 200
    assert _set(client, TS["train_b"], "needs-fix").status_code == 200
    assert _set(client, TS["test_a"], "reviewed").status_code == 200  # a test frame: kept in its sequence folder
    body = client.get("/api/review").json()
    assert body["frames"] == {TS["train_a"]: "reviewed", TS["train_b"]: "needs-fix", TS["test_a"]: "reviewed"}
    seq1 = body["sequences"]["seq_1"]
    assert (seq1["unlabelled"], seq1["labelled"], seq1["reviewed"], seq1["needs-fix"]) == (1, 0, 1, 1)
    assert body["sequences"]["seq_2"]["reviewed"] == 1 and body["sequences"]["seq_2"]["labelled"] == 1
    path = tree / "train" / "seq_1" / ".klane-vertices" / "review_states.json"
    assert json.loads(path.read_text())["format"] == RV.FORMAT
    assert _published_listing(tree) == before  # nothing new where the published loaders look
    assert not list(tree.rglob(".*.tmp"))
    assert not klane.io.DatasetIndex(tree).problems  # klane's index (klane check's scan) stays clean
    # back to labelled: the entry goes
    assert _set(client, TS["train_b"], "labelled").status_code == 200
    assert client.get("/api/review").json()["frames"] == {TS["train_a"]: "reviewed", TS["test_a"]: "reviewed"}


@pytest.mark.slow  # ~0.5 s
def test_a_changed_label_is_labelled_again_and_an_old_review_is_refused(tree):
    client = client_for(tree)
    ts = TS["train_a"]
    old = client.get(f"/api/frames/{ts}").json()["versions"]["label"]
    assert _set(client, ts, "reviewed", old).status_code == 200
    label = client.get(f"/api/frames/{ts}/label").json()
    lanes = lanes_json({k: v + [0.0, 0.3] for k, v in lane_polylines().items()})
    assert (
        client.put(f"/api/frames/{ts}/label", json={"lanes": lanes, "base_version": label["version"]}).status_code
        == 200
    )
    assert client.get(f"/api/frames/{ts}/review").json()["state"] == "labelled"  # reviewed an older label
    res = _set(client, ts, "reviewed", old)  # a reviewer still looking at the old label
    assert res.status_code == 409 and "\n" not in res.json()["detail"]
    assert client.get(f"/api/frames/{ts}/review").json()["state"] == "labelled"


@pytest.mark.parametrize(
    "name, state, status",
    [("unlabelled", "reviewed", 400), ("train_a", "great", 400), ("train_a", "unlabelled", 400)],
)
def test_bad_reviews_are_refused(tree, name, state, status):
    client = client_for(tree)
    res = _set(client, TS[name], state)
    assert res.status_code == status and "\n" not in res.json()["detail"]
    assert not (tree / "train" / "seq_1" / ".klane-vertices" / "review_states.json").exists()


def test_a_review_file_klane_did_not_write_is_never_overwritten(tree):
    path = tree / "train" / "seq_1" / ".klane-vertices" / "review_states.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text("my notes\n")
    client = client_for(tree)
    assert client.get("/api/review").json()["frames"] == {}
    res = _set(client, TS["train_a"], "reviewed")
    assert res.status_code == 409 and "review_states.json" in res.json()["detail"]
    assert path.read_text() == "my notes\n"


@pytest.mark.slow  # ~0.6 s
def test_klane_stats_reports_the_states(tree, monkeypatch, capsys):
    from klane.cli import main

    client = client_for(tree)
    assert _set(client, TS["train_a"], "reviewed").status_code == 200
    assert _set(client, TS["train_b"], "needs-fix").status_code == 200
    ts = TS["test_a"]  # reviewed, then its label changed: labelled again
    assert _set(client, ts, "reviewed").status_code == 200
    label = client.get(f"/api/frames/{ts}/label").json()
    lanes = lanes_json(lane_polylines(0.4))
    assert (
        client.put(f"/api/frames/{ts}/label", json={"lanes": lanes, "base_version": label["version"]}).status_code
        == 200
    )
    monkeypatch.chdir(tree.parent)
    assert main(["stats", "KLane", "--json"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["review"] == {"unlabelled": 1, "labelled": 2, "reviewed": 1, "needs-fix": 1}
    assert stats["sequences"]["seq_1"]["review"] == {"unlabelled": 1, "labelled": 0, "reviewed": 1, "needs-fix": 1}
    assert main(["stats", "KLane"]) == 0
    table = capsys.readouterr().out
    assert "| review state | frames | % |" in table and "| needs-fix | 1 | 20.0 |" in table
    assert "| seq_1 | 1 | 0 | 1 | 1 |" in table


def test_a_review_folder_linked_out_of_the_tree_is_refused(tree, tmp_path, snapshot):
    outside = tmp_path / "outside"
    outside.mkdir()
    (tree / "train" / "seq_1" / ".klane-vertices").symlink_to(outside, target_is_directory=True)
    client = client_for(tree)
    before = snapshot(tree)
    res = _set(client, TS["train_a"], "reviewed")
    assert res.status_code == 403 and "outside the data root" in res.json()["detail"]
    assert list(outside.iterdir()) == [] and snapshot(tree) == before
    assert client.get("/api/review").status_code == 403


def test_the_temp_of_a_killed_review_write_is_removed_at_start(tree):
    folder = tree / "train" / "seq_1" / ".klane-vertices"
    folder.mkdir()
    temp = folder / ".review_states.json.a1b2c3d4.tmp"
    temp.write_text("{")
    client_for(tree)
    assert not temp.exists()
