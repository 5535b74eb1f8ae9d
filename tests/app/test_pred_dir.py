"""``klane app --pred-dir PRED``: any method's prediction folder offered beside the models, drawn and scored like a
model's output; a folder that cannot serve is named in one line at start, a frame without a file is shown as
missing on that frame (422 naming it), never a crash."""

from __future__ import annotations

import fastapi.testclient as fastapi_testclient
import numpy as np
import pytest

import klane.io
from klane.app.models import build_catalog
from klane.app.server import create_app
from klane.cli import main
from klane.eval.metrics import frame_f1
from klane.geometry import labels as L
from klane.io.prediction import write_prediction
from tests.app.test_api import LOCAL
from tests.app.tree import TS


def _write_label_shifted(tree, folder, ts: str, shift: int) -> np.ndarray:
    """A prediction of frame ``ts``: its label moved ``shift`` cells sideways; returns the id grid written."""
    label = klane.io.read_label(klane.io.DatasetIndex(tree).frame(ts).paths["label"])
    ids = np.roll(L.grid_of(label), shift, axis=1)
    conf = (ids != 255).astype(np.float32)
    write_prediction(folder / f"{ts}.npz", conf, ids.astype(np.uint8))
    return ids


def test_a_prediction_folder_is_offered_drawn_and_scored_like_a_model(tree, tmp_path):
    folder = tmp_path / "their-method"
    folder.mkdir()
    ids = _write_label_shifted(tree, folder, TS["train_a"], 2)
    app = create_app(tree, models=build_catalog([], [], pred_dirs=[str(folder)]))
    client = fastapi_testclient.TestClient(app, base_url=LOCAL)
    models = client.get("/api/models").json()
    folder_choices = [c for c in models["choices"] if c["kind"] == "folder"]
    assert [c["name"] for c in folder_choices] == ["their-method (prediction folder)"]
    assert models["active"] == folder_choices[0]["id"]  # no --ckpt, no --model: the folder is active
    body = client.get(f"/api/frames/{TS['train_a']}/prediction").json()
    assert np.array_equal(np.asarray(body["lanes"], np.uint8).reshape(144, 144), ids)
    label = klane.io.read_label(klane.io.DatasetIndex(tree).frame(TS["train_a"]).paths["label"])
    assert body["f1"]["cls"] == pytest.approx(frame_f1(L.grid_of(label), ids, "cls"))
    assert body["f1"]["cls"] < 1.0
    missing = client.get(f"/api/frames/{TS['train_b']}/prediction")  # no file for this frame
    assert missing.status_code == 422 and f"{TS['train_b']}.npz" in missing.json()["detail"]
    assert client.get("/api/info").status_code == 200  # the app goes on


def test_a_wrong_shaped_file_is_named_on_its_frame(tree, tmp_path):
    folder = tmp_path / "bad"
    folder.mkdir()
    np.savez(folder / f"{TS['train_a']}.npz", conf=np.zeros((10, 10), np.float32), cls=np.zeros((10, 10), np.uint8))
    client = fastapi_testclient.TestClient(
        create_app(tree, models=build_catalog([], [], pred_dirs=[str(folder)])), base_url=LOCAL
    )
    res = client.get(f"/api/frames/{TS['train_a']}/prediction")
    assert res.status_code == 422 and f"{TS['train_a']}.npz" in res.json()["detail"] and "conf" in res.json()["detail"]


@pytest.mark.parametrize("case", ["missing", "file", "empty", "twice"])
def test_klane_app_names_a_prediction_folder_it_cannot_serve_in_one_line(tree, tmp_path, capsys, monkeypatch, case):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "empty").mkdir()
    (tmp_path / "a" / "pred").mkdir(parents=True)
    (tmp_path / "b" / "pred").mkdir(parents=True)
    for side in "ab":
        _write_label_shifted(tree, tmp_path / side / "pred", TS["train_a"], 0)
    (tmp_path / "file").write_text("not a folder")
    given = {"missing": ["nowhere"], "file": ["file"], "empty": ["empty"], "twice": ["a/pred", "b/pred"]}[case]
    argv = ["app", "--data-root", str(tree), "--port", "1"]
    for g in given:
        argv += ["--pred-dir", g]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and given[-1] in err[0], err
