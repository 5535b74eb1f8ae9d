"""A RowRef network through everything a user runs, on a tiny K-Lane tree: train (row loss, validation through the
decode rule), eval (predictions as written), infer, explain (lane-correlation attention), export (ONNX checked
with onnxruntime, safetensors)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
import train_fakes

from klane import cli
from klane.config import apply_overrides, load_preset, model_config
from klane.data.batches import frame_batch
from klane.inference import predictions_from_outputs
from klane.io import DatasetIndex
from klane.io.prediction import class_ids, lane_ids, read_prediction
from klane.models import load_checkpoint
from klane.train import train


@pytest.fixture(autouse=True)
def _fakes_on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parent))


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = train_fakes.make_tree(tmp_path_factory.mktemp("kl") / "tree")
    model = model_config(
        "proj14-gfc-t1-rowref",
        encoder={"width": 8, "layers": (1, 1, 1), "out_channels": 4},
        backbone={"hidden_dim": 64, "heads": 2, "dim_head": 8, "mlp_dim": 32},  # 8 x 8 patches: F = 1 channel
        head={"hidden": 8, "token_dim": 16, "heads": 2, "dim_head": 8, "mlp_dim": 16, "faithful": False},
    )
    cfg = apply_overrides(
        dataclasses.replace(load_preset("demo-rowref"), model=model),
        [
            f"data.data_root={str(root)!r}",
            "data.workers=0",
            "train.epochs=2",
            "train.val_every=1",
            "train.progress=False",
            "train.threads=1",
            "data.val_split='test'",  # the tiny tree's one train sequence trains whole (as this tiny model always has)
        ],
    )
    run = root.parent / "run"
    return root, run, train(cfg, run)


@pytest.mark.slow  # ~1.5 s
def test_training_uses_the_row_loss_and_validates(trained):
    _, run, result = trained
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    steps = [x for x in lines if "loss" in x]
    assert {"ext", "cls", "ext2", "cls2"} <= set(steps[0]) and "dice" not in steps[0]
    assert steps[-1]["loss"] < steps[0]["loss"]
    vals = [x["val"] for x in lines if "val" in x]
    assert len(vals) == 2 and len(result.history) == 2 and all(0.0 <= v["conf_f1"] <= 100.0 for v in vals)
    best = torch.load(run / "best.pt", weights_only=True)
    assert best["config"]["model"]["name"] == "proj14-gfc-t1-rowref"
    assert best["config"]["model"]["head"]["faithful"] is False


@pytest.mark.slow  # ~0.9 s
def test_eval_writes_the_decoded_map_and_lane_ids(trained, tmp_path, capsys):
    root, run, _ = trained
    out = tmp_path / "ev"
    assert (
        cli.main(
            ["eval", "--ckpt", str(run / "best.pt"), "--data-root", str(root), "--out", str(out), "--device", "cpu"]
        )
        == 0
    )
    assert "| proj14-gfc-t1-rowref |" in capsys.readouterr().out
    data = json.loads((out / "metrics.json").read_text())
    assert data["frames"] == 2 and data["gflops"] > 0
    model, _ = load_checkpoint(run / "best.pt")
    model.eval()
    index = DatasetIndex(root)
    for record in index.split("test"):
        pred = read_prediction(out / "predictions" / f"{record.ts}.npz")
        with torch.no_grad():
            raw = model(frame_batch(model, record))  # the unfused network; eval ran the fused one
        conf = raw["conf"][0].numpy()
        assert set(np.unique(pred["conf"])) <= {0.0, 1.0} and np.array_equal(pred["conf"], conf)
        ids = raw["cls_logits"][0].argmax(0).numpy()
        lane = conf > 0.5
        assert np.array_equal(lane_ids(pred["conf"], pred["cls"])[lane], ids[lane])  # the published lane id
        assert (pred["cls"][~lane] == 255).all()  # background off the map
        assert np.array_equal(pred["cls"], class_ids(pred["cls_logits"]))
        assert np.array_equal(predictions_from_outputs(raw)[0]["cls"], pred["cls"])


@pytest.mark.slow  # ~2.0 s
def test_infer_gives_polylines(trained, tmp_path):
    root, run, _ = trained
    pcds = sorted(str(p) for p in root.glob("train/seq_1/pc/*.pcd"))[:2]
    out, preds = tmp_path / "lanes.json", tmp_path / "preds"
    assert (
        cli.main(
            [
                "infer",
                "--ckpt",
                str(run / "best.pt"),
                *pcds,
                "--out",
                str(out),
                "--pred-dir",
                str(preds),
                "--device",
                "cpu",
            ]
        )
        == 0
    )
    data = json.loads(out.read_text())
    assert data["model"].startswith("proj14-gfc-t1-rowref") and len(data["frames"]) == 2
    assert list(data["frames"]) == [Path(p).stem.removeprefix("pc_") for p in pcds]  # keyed by frame name
    for name, frame in data["frames"].items():
        pred = read_prediction(preds / f"{name}.npz")
        assert frame["lane_cells"] == int((pred["conf"] > 0.5).sum())
        ids = {lane["id"] for lane in frame["lanes"]}
        assert ids == set(np.unique(lane_ids(pred["conf"], pred["cls"]))) - {255}


@pytest.mark.slow  # ~0.8 s
def test_explain_draws_the_lane_attention(trained, tmp_path):
    root, run, _ = trained
    ts = DatasetIndex(root).split("test")[0].ts
    out = tmp_path / "exp"
    args = ["explain", "--ckpt", str(run / "best.pt"), "--data-root", str(root), "--frame", ts, "--out", str(out)]
    assert cli.main(args) == 0
    names = sorted(p.name for p in out.glob("*.png"))
    assert names == sorted(f"explain_{ts}_{k}.png" for k in ("attention", "features", "input", "lane_attention"))
    assert cli.main(args) == 2  # not overwritten unless asked (the lane picture is checked too)
    (out / f"explain_{ts}_input.png").unlink()
    (out / f"explain_{ts}_features.png").unlink()
    (out / f"explain_{ts}_attention.png").unlink()
    assert cli.main(args) == 2


@pytest.mark.slow  # ~1.8 s
def test_export_onnx_checked_and_safetensors(trained, tmp_path, capsys):
    pytest.importorskip("onnxruntime")
    _, run, _ = trained
    onnx, st = tmp_path / "m.onnx", tmp_path / "m.safetensors"
    assert cli.main(["export", "--ckpt", str(run / "best.pt"), "--onnx", str(onnx), "--safetensors", str(st)]) == 0
    assert "onnxruntime gives the same map on 2 random frames" in capsys.readouterr().out
    model, _ = load_checkpoint(st)
    ref, _ = load_checkpoint(run / "best.pt")
    assert model.config == ref.config and all(
        torch.equal(v, ref.state_dict()[k]) for k, v in model.state_dict().items()
    )


@pytest.mark.slow  # ~1.0 s
def test_app_predicts_and_explains(trained):
    from fastapi.testclient import TestClient

    from klane.app.predict import checkpoint_predictor
    from klane.app.server import create_app

    root, run, _ = trained
    ts = DatasetIndex(root).split("test")[0].ts
    client = TestClient(
        create_app(root, predictor=checkpoint_predictor(run / "best.pt")), base_url="http://127.0.0.1:8765"
    )
    body = client.get(f"/api/frames/{ts}/prediction").json()
    assert set(np.unique(body["conf"])) <= {0, 255}  # the 0/1 map, as the app scales probabilities
    res = client.get(f"/api/frames/{ts}/explain?row=60&col=50")
    assert res.status_code == 200, res.text
    titles = [im["title"] for im in res.json()["images"]]
    assert len(titles) == 4 and "lane-to-lane attention of the lane-correlation block (RowRef)" in titles
