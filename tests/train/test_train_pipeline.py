"""Real pieces end to end on a tiny K-Lane tree: train a small LLDN, klane eval, klane infer, heuristic eval."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
import train_fakes

from klane import cli, metrics
from klane.config import apply_overrides, load_preset, model_config
from klane.data.dataset import default_cache_dir
from klane.train import train

HERE = Path(__file__).resolve().parent


@pytest.fixture(autouse=True)
def _fakes_on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(HERE))


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = train_fakes.make_tree(tmp_path_factory.mktemp("kl") / "tree")
    # The pipeline is checked on the slim pillars network (the demo preset itself uses the projector encoder).
    base = dataclasses.replace(
        load_preset("demo"),
        model=model_config(
            "pillars-gfc-t1",
            encoder={"out_channels": 16},
            backbone={"patch_size": 4, "hidden_dim": 128, "heads": 2, "dim_head": 32, "mlp_dim": 256, "c_out": 32},
            head={"hidden": 16},
        ),
    )
    cfg = apply_overrides(
        base,
        [
            f"data.data_root={str(root)!r}",
            "data.workers=0",
            "train.epochs=2",
            "train.batch_size=2",
            "train.val_every=1",
            "train.progress=False",
            "model.backbone.hidden_dim=128",
            "model.backbone.mlp_dim=128",
            "model.backbone.c_out=16",
            "model.head.hidden=16",
            "model.encoder.out_channels=8",
        ],
    )
    run = root.parent / "run"
    result = train(cfg, run)
    return root, run, result


def test_training_on_a_tree_validates_and_keeps_best(trained):
    root, run, result = trained
    assert (run / "best.pt").exists() and (run / "last.pt").exists()
    assert len(result.history) == 2 and result.best_f1 == max(h["conf_f1"] for h in result.history)
    cache = default_cache_dir(root)  # the user cache folder (tests/conftest.py points XDG_CACHE_HOME at a temp dir)
    assert not (root / ".klane_cache").exists() and len(list(cache.glob("*.pillars.v*.bin"))) == 4
    vals = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines() if "val" in x]
    assert len(vals) == 2 and 0.0 <= vals[-1]["val"]["conf_f1"] <= 100.0
    best = torch.load(run / "best.pt", weights_only=True)
    assert best["config"]["model"]["name"] == "pillars-gfc-t1" and best["epoch"] in (1, 2)


def test_cli_eval_writes_predictions_table_json(trained, tmp_path, capsys):
    root, run, _ = trained
    out = tmp_path / "ev"
    assert (
        cli.main(
            ["eval", "--ckpt", str(run / "best.pt"), "--data-root", str(root), "--out", str(out), "--device", "cpu"]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert "| pillars-gfc-t1 |" in printed  # the row is named after the network
    data = json.loads((out / "metrics.json").read_text())
    assert {"frames", "total", "conditions", "fps", "gflops"} <= set(data)
    assert data["frames"] == 2 and data["fps"] > 0 and data["gflops"] > 0
    # The written predictions score the same through `klane evaluate`'s path.
    from klane.io import DatasetIndex

    again = metrics.evaluate(DatasetIndex(root), out / "predictions").to_json()
    assert again["total"] == pytest.approx(data["total"])
    assert (out / "table.md").read_text().startswith("|")


@pytest.mark.slow  # ~1.2 s: a network over two clouds
def test_cli_infer_gives_polylines(trained, tmp_path):
    root, run, _ = trained
    pcds = sorted(str(p) for p in root.glob("train/seq_1/pc/*.pcd"))[:2]
    out = tmp_path / "lanes.json"
    assert cli.main(["infer", "--ckpt", str(run / "last.pt"), *pcds, "--out", str(out), "--device", "cpu"]) == 0
    data = json.loads(out.read_text())
    assert data["units"] == "m" and [f["pcd"] for f in data["frames"].values()] == pcds
    assert list(data["frames"]) == [Path(p).stem.removeprefix("pc_") for p in pcds]  # keyed by frame
    for frame in data["frames"].values():
        for lane in frame["lanes"]:
            pts = np.asarray(lane["points"])
            assert 0 <= lane["id"] <= 5 and pts.shape[1] == 2 and 0.5 <= lane["score"] <= 1  # conf > 0.5, rounded
            assert np.all(np.diff(pts[:, 0]) > 0), "ordered along the lane"
    assert cli.main(["infer", "--ckpt", str(run / "last.pt"), str(tmp_path / "nope.pcd")]) == 2


def test_eval_errors(tmp_path, capsys):
    assert cli.main(["eval", "--ckpt", str(tmp_path / "none.pt"), "--data-root", str(tmp_path)]) == 2
    assert "none.pt" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_eval_heuristic(trained, tmp_path):
    root, _, _ = trained
    out = tmp_path / "heur"
    assert cli.main(["eval", "--model", "heuristic", "--data-root", str(root), "--out", str(out)]) == 0
    data = json.loads((out / "metrics.json").read_text())
    assert data["frames"] == 2 and data["gflops"] is None
    assert len(list((out / "predictions").glob("*.npz"))) == 2


@pytest.mark.slow
def test_demo_reduced_end_to_end(tmp_path, capsys):
    out = tmp_path / "demo"
    assert cli.main(["demo", "--out", str(out), "--frames", "8", "--epochs", "1", "--pictures", "1"]) == 0
    data = json.loads((out / "metrics.json").read_text())
    assert {"frames", "total", "conditions", "fps", "gflops"} <= set(data) and data["frames"] >= 1
    assert (out / "run" / "best.pt").exists() and (out / "table.md").exists()
    pics = sorted(p.name for p in (out / "pictures").iterdir())
    assert "training_curve.png" in pics and any(p.startswith("bev_") and p.endswith(".png") for p in pics)
    assert any(p.startswith("camera_") and p.endswith(".jpg") for p in pics)  # photographs as JPEG
    summary = json.loads((out / "demo.json").read_text())
    assert summary["timings_s"]["total_s"] > 0
    assert "conf F1" in capsys.readouterr().out


@pytest.mark.slow
def test_validation_and_klane_eval_give_the_same_f1(trained, tmp_path):
    """best.pt is picked by the number klane eval reports: validation and klane eval run one road (the fused
    network in fp32 through klane.inference.run_batch), so the F1s of the same checkpoint on the same
    frames are equal; bf16 on both roads gives equal F1s too."""
    from klane.data import build_dataset
    from klane.models import load_checkpoint
    from klane.train.validate import headline, validate

    root, run, result = trained
    best = torch.load(run / "best.pt", weights_only=True)
    val = next(h for h in result.history if h["epoch"] == best["epoch"])
    assert val["conf_f1"] == result.best_f1
    out = tmp_path / "ev"
    assert (
        cli.main(
            ["eval", "--ckpt", str(run / "best.pt"), "--data-root", str(root), "--out", str(out), "--device", "cpu"]
        )
        == 0
    )
    total = json.loads((out / "metrics.json").read_text())["total"]
    assert (total["conf"], total["cls"]) == (val["conf_f1"], val["cls_f1"])
    assert 0 < total["conf"] < 100
    model, _ = load_checkpoint(run / "best.pt")
    cfg = apply_overrides(load_preset("demo"), [f"data.data_root={str(root)!r}"])
    data = build_dataset(cfg.data, "test", "pillars")
    bf16 = headline(validate(model, data, torch.device("cpu"), batch_size=cfg.eval.batch_size, precision="bf16"))
    out16 = tmp_path / "ev16"
    assert (
        cli.main(
            [
                "eval",
                "--ckpt",
                str(run / "best.pt"),
                "--data-root",
                str(root),
                "--out",
                str(out16),
                "--device",
                "cpu",
                "--precision",
                "bf16",
            ]
        )
        == 0
    )
    total16 = json.loads((out16 / "metrics.json").read_text())["total"]
    assert (total16["conf"], total16["cls"]) == (bf16["conf_f1"], bf16["cls_f1"])


def test_infer_precision_is_refused_when_unknown(trained, tmp_path, capsys):
    root, run, _ = trained
    pcd = str(min(root.glob("train/seq_1/pc/*.pcd")))
    with pytest.raises(SystemExit) as exit_:
        cli.main(["infer", "--ckpt", str(run / "last.pt"), pcd, "--precision", "fp8"])
    assert exit_.value.code == 2 and "--precision" in capsys.readouterr().err
    assert (
        cli.main(
            [
                "infer",
                "--ckpt",
                str(run / "last.pt"),
                pcd,
                "--precision",
                "bf16",
                "--device",
                "cpu",
                "--out",
                str(tmp_path / "l.json"),
            ]
        )
        == 0
    )
    assert next(iter(json.loads((tmp_path / "l.json").read_text())["frames"].values()))["pcd"] == pcd
