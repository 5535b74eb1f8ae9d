"""Labelling a sequence through the API: the labeller's vertices kept beside the label where the published
loaders never look, starting points from the neighbouring labelled frame and from the model, the nominal-calibration
flag, and an imported tree (relative OUT) opening in the app."""

from __future__ import annotations

import json

import numpy as np
import pytest

import klane.io
import klane.labels
from klane.io import vertices as VX
from klane.io.check import check_tree
from klane.io.pickles import read_label
from tests.app.test_api import client_for, lanes_json
from tests.app.tree import TS, lane_polylines
from tests.io import published_loaders

FOUR_POINTS = {
    2: np.array([[2.5, 1.6], [15.0, 2.1], [30.0, 1.2], [44.0, 1.9]]),
    3: np.array([[3.0, -1.8], [44.0, -1.7]]),
}


def save(client, ts, lanes, unchanged=()):
    version = client.get(f"/api/frames/{ts}/label").json()["version"]
    body = {"lanes": lanes_json(lanes), "base_version": version, "unchanged": list(unchanged)}
    res = client.put(f"/api/frames/{ts}/label", json=body)
    assert res.status_code == 200, res.text
    return res.json()


def test_vertices_come_back_as_drawn(tree):
    client = client_for(tree)
    for ts in (TS["unlabelled"], TS["test_b"]):  # a train and a test frame: both sidecars sit in the sequence
        res = save(client, ts, FOUR_POINTS)
        seq = "seq_1" if ts == TS["unlabelled"] else "seq_2"
        sidecar = tree / "train" / seq / ".klane-vertices" / f"vertices_{ts}.json"
        assert res["vertices"] == str(sidecar.relative_to(tree)) and sidecar.is_file()
        body = client.get(f"/api/frames/{ts}/label").json()
        assert body["vertices"] == "saved"
        assert {k: len(v) for k, v in body["polylines"].items()} == {"2": 4, "3": 2}  # not a refitted staircase
        np.testing.assert_allclose(body["polylines"]["2"], FOUR_POINTS[2], atol=1e-4)
        assert set(body["exact_lanes"]) == {2, 3}
    assert klane.io.DatasetIndex(tree).problems == []


@pytest.mark.slow
def test_the_published_loaders_still_load_a_tree_with_sidecars(sim_tree_copy):
    client = client_for(sim_tree_copy)
    index = klane.io.DatasetIndex(sim_tree_copy)
    frames = {split: next(r for r in index.frames if r.split == split) for split in ("train", "test")}
    for rec in frames.values():
        save(client, rec.ts, FOUR_POINTS)
        assert VX.vertices_path(sim_tree_copy, rec.seq, rec.ts).is_file()
    for split in ("train", "test"):
        infos = published_loaders.data_infos(sim_tree_copy, split)
        assert sorted(str(i["bev_tensor_label"]) for i in infos) == sorted(
            str(r.paths["label"]) for r in index.frames if r.split == split
        )
        items = published_loaders.load_every_frame(sim_tree_copy, split)
        assert len(items) == len(infos)
    saved = next(
        i
        for i in published_loaders.data_infos(sim_tree_copy, "test")
        if frames["test"].ts in str(i["bev_tensor_label"])
    )
    np.testing.assert_array_equal(read_label(saved["bev_tensor_label"]), klane.labels.rasterize_polylines(FOUR_POINTS))
    report = check_tree(sim_tree_copy, depth="quick")
    assert report.tree_problems == [] and report.broken == {}
    assert klane.io.DatasetIndex(sim_tree_copy).problems == []


def test_a_label_changed_by_another_tool_is_refitted_not_shown_with_stale_vertices(tree):
    client = client_for(tree)
    ts = TS["unlabelled"]
    save(client, ts, FOUR_POINTS)
    other = lane_polylines(0.5)  # another tool rewrites the label
    path = klane.io.frame_paths(tree, "seq_1", ts, "train")["label"]
    klane.io.write_label(path, klane.labels.rasterize_polylines(other), overwrite=True)
    body = client.get(f"/api/frames/{ts}/label").json()
    assert body["vertices"] == "fitted" and sorted(body["polylines"]) == ["1", "2", "3", "4"]
    sidecar = VX.vertices_path(tree, "seq_1", ts)
    sidecar.write_text("{not json")  # a broken sidecar costs the vertices only
    assert client.get(f"/api/frames/{ts}/label").json()["vertices"] == "fitted"
    with pytest.raises(ValueError, match="not JSON"):
        VX.read_vertices(sidecar, path.read_bytes())


def test_sidecar_format_is_checked(tmp_path):
    path = tmp_path / "v.json"
    label = b"label bytes"
    VX.write_vertices(path, "000001000000000", {2: [[1.0, 2.0], [3.0, 4.0]], 4: []}, label)
    assert VX.read_vertices(path, label) == {2: [[1.0, 2.0], [3.0, 4.0]]}
    assert VX.read_vertices(path, b"other label") is None
    data = json.loads(path.read_text())
    data["lanes"]["7"] = [[0.0, 0.0]]
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="lane id '7'"):
        VX.read_vertices(path, label)
    with pytest.raises(ValueError, match="no sequence folder"):
        VX.vertices_path(tmp_path, "", "000001000000000")


# -- starting points ------------------------------------------------------------------------------------------


def test_start_from_the_neighbouring_labelled_frame(tree):
    client = client_for(tree)
    ts = TS["unlabelled"]  # seq_1: train_a, train_b (labelled), then this one
    prev = client.get(f"/api/frames/{ts}/start?source=previous").json()
    assert prev["from_ts"] == TS["train_b"] and sorted(prev["polylines"]) == ["1", "2", "3", "4"]
    assert all(len(v) == 2 for v in prev["polylines"].values())  # straight lanes: two vertices each
    assert client.get(f"/api/frames/{ts}/start?source=next").json()["from_ts"] is None  # the sequence's last frame
    first = client.get(f"/api/frames/{TS['train_a']}/start?source=next").json()
    assert first["from_ts"] == TS["train_b"]
    assert client.get(f"/api/frames/{TS['train_a']}/start?source=previous").json()["from_ts"] is None
    save(client, TS["train_b"], FOUR_POINTS)  # the labeller's own vertices propagate, not a refit
    again = client.get(f"/api/frames/{ts}/start?source=previous").json()
    np.testing.assert_allclose(again["polylines"]["2"], FOUR_POINTS[2], atol=1e-4)
    bad = client.get(f"/api/frames/{ts}/start?source=sideways")
    assert bad.status_code == 400 and "previous, next, model" in bad.json()["detail"]


class FixedLanes:
    """A fake model: the tree's four straight lanes, numbered one too high (as the heuristic numbered them)."""

    name = "fixed-lanes"
    model = None

    def predict(self, record):
        polylines = {k + 1: v for k, v in lane_polylines(0.0).items()}
        grid = klane.labels.grid_of(klane.labels.rasterize_polylines(polylines))
        return {"conf": (grid != 255).astype(np.float32), "cls": grid}


def test_start_from_the_model_gives_few_point_lanes_with_ids(tree):
    assert client_for(tree).get(f"/api/frames/{TS['unlabelled']}/start?source=model").status_code == 404
    body = client_for(tree, FixedLanes()).get(f"/api/frames/{TS['unlabelled']}/start?source=model").json()
    # numbered by the K-Lane rule from where they run beside the car (klane.app.proposals), not as the model did
    assert body["model"] == "fixed-lanes" and sorted(body["polylines"]) == ["1", "2", "3", "4"]
    assert all(len(v) == 2 for v in body["polylines"].values())
    y = {k: np.mean(np.array(v)[:, 1]) for k, v in body["polylines"].items()}
    # the model draws the lanes at 5.25 ... -5.25; the frame's paint lies 0.2 m to the left (tests/app/tree.py):
    # the proposals lie on the paint
    assert y["1"] == pytest.approx(5.45, abs=0.05) and y["4"] == pytest.approx(-5.05, abs=0.05)


def test_model_proposals_without_a_readable_cloud_are_the_models_lanes(tree):
    """A broken cloud does not take the proposals down: they are the model's lanes, not laid onto paint."""
    paths = klane.io.frame_paths(tree, "seq_1", TS["unlabelled"], "train")
    paths["pc"].write_bytes(b"not a point cloud")
    body = client_for(tree, FixedLanes()).get(f"/api/frames/{TS['unlabelled']}/start?source=model").json()
    y = {k: np.mean(np.array(v)[:, 1]) for k, v in body["polylines"].items()}
    assert sorted(y) == ["1", "2", "3", "4"] and y["1"] == pytest.approx(5.25, abs=0.1)


def test_nominal_calibration_is_flagged(tree):
    client = client_for(tree)
    assert client.get(f"/api/frames/{TS['train_a']}").json()["calibration_nominal"] is False
    nominal = klane.io.Calibration(960.0, 960.0, 960.0, 600.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # import-bag's placeholder
    klane.io.write_calib(tree / "train" / "seq_1" / "calib_seq.txt", nominal, backup=False, overwrite=True)
    assert client_for(tree).get(f"/api/frames/{TS['train_a']}").json()["calibration_nominal"] is True


@pytest.mark.slow
def test_an_imported_tree_with_a_relative_out_opens_in_the_app(tmp_path, monkeypatch):
    from klane.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["synth", "KLane", "--frames", "2", "--preset", "small", "--seed", "1", "--no-camera"]) == 0
    assert main(["export-bag", "KLane", "drive.bag", "--no-camera"]) == 0
    assert main(["import-bag", "drive.bag", "relout", "--conditions", "urban,daylight", "--no-camera"]) == 0
    client = client_for("relout")
    frames = client.get("/api/frames").json()["frames"]
    assert len(frames) == 2 and all(f["split"] == "unlabelled" for f in frames)
    detail = client.get(f"/api/frames/{frames[0]['ts']}").json()
    assert detail["calibration_nominal"] is True and detail["description"] == ["urban", "daylight"]
    assert client.get(f"/api/frames/{frames[0]['ts']}/bev.png").status_code == 200
    res = save(client, frames[0]["ts"], FOUR_POINTS)
    assert res["vertices"].startswith("train/seq_1/.klane-vertices/")


def test_a_second_save_from_the_same_base_does_not_blame_someone_else(tree):
    """The page saved a new label, then saved again from the version it loaded (``absent``): the 409 must not say
    another person created it, since it may be the user's own earlier save."""
    client = client_for(tree)
    body = {"lanes": lanes_json(FOUR_POINTS), "base_version": "absent"}
    assert client.put(f"/api/frames/{TS['unlabelled']}/label", json=body).status_code == 200
    again = client.put(f"/api/frames/{TS['unlabelled']}/label", json=body)
    assert again.status_code == 409
    assert "someone else" not in again.text and "was created since you loaded it" in again.text
    assert "a save this page did not see" in again.text
