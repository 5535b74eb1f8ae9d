"""klane models / convert-official / export commands."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import torch

from klane.cli import main
from klane.models import build, dummy_batch, load_checkpoint, model_config, save_checkpoint
from klane.models.cost import cost_table, model_cost
from tests.models.reference import random_official_state, read_key_list
from tests.models.test_models import small_overrides

KEYS = Path(__file__).parent / "data" / "official-proj28-gfc-t3-seg.keys.txt"


def test_models_command_json(capsys):
    assert main(["models", "proj28-gfc-t3", "--json"]) == 0
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)}
    assert rows["proj28-gfc-t3"]["parameters"] == 27_272_520 and rows["proj28-gfc-t3"]["gflops"] == 558.25
    assert rows["proj28-gfc-t3"]["input"] == "proj"
    assert main(["models", "proj99-gfc-t3"]) == 2
    assert "unknown model" in capsys.readouterr().err


def test_cost_table_adds_up_like_whole_models():
    table = cost_table(["pillars-gfc-t1", "pillars-rnf-d8"])
    for name, cost in table.items():
        assert cost == model_cost(name)


@pytest.mark.slow  # ~2.2 s
def test_convert_official(tmp_path, capsys):
    sd = random_official_state(read_key_list(KEYS), seed=3)
    src, dst = tmp_path / "official.pth", tmp_path / "ours.pt"
    torch.save({"net": {"module." + k: v for k, v in sd.items()}, "epoch": 59}, src)
    assert main(["convert-official", str(src), str(dst)]) == 0
    model, ckpt = load_checkpoint(dst)
    assert ckpt["config"]["model"] == dataclasses.asdict(model_config("proj28-gfc-t3"))
    assert torch.equal(model.head.cls[1].weight, sd["heads.class_predictor.1.weight"])
    assert main(["convert-official", str(src), str(dst)]) == 2  # refuses to overwrite
    assert "already exists" in capsys.readouterr().err
    bad = tmp_path / "bad.pth"
    torch.save({"net": {"pcencoder.resnet.model.conv9.weight": torch.zeros(1)}}, bad)
    assert main(["convert-official", str(bad), str(tmp_path / "x.pt")]) == 2
    assert "unexpected key 'pcencoder.resnet.model.conv9.weight'" in capsys.readouterr().err
    assert not (tmp_path / "x.pt").exists()


@pytest.mark.parametrize(
    "name", ["proj28-gfc-t3", "pillars-gfc-m1", pytest.param("proj14-rnf-c8", marks=pytest.mark.slow)]
)
def test_export_onnx_matches_torch(tmp_path, name):
    ort = pytest.importorskip("onnxruntime")
    torch.manual_seed(0)
    model = build(name, **small_overrides(name))
    model(dummy_batch(model, 2))  # train-mode step: non-trivial BN statistics
    model.eval()
    ckpt = tmp_path / "m.pt"
    save_checkpoint(ckpt, model, {}, epoch=1)
    out = tmp_path / "m.onnx"
    assert main(["export", "--ckpt", str(ckpt), "--onnx", str(out)]) == 0
    assert main(["export", "--ckpt", str(ckpt), "--onnx", str(out)]) == 2  # no silent overwrite
    batch = dummy_batch(model, 2, seed=5)  # batch 2: the batch axis is dynamic
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    conf, cls_logits = session.run(["conf", "cls_logits"], {k: v.numpy() for k, v in batch.items()})
    with torch.no_grad():
        ref = model(batch)
    assert abs(conf - ref["conf"].numpy()).max() < 1e-4
    assert abs(cls_logits - ref["cls_logits"].numpy()).max() < 1e-3
