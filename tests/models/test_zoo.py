"""klane's model zoo: the shipped K-Lane-Sim network loads by name wherever a checkpoint is taken, and predicts."""

from __future__ import annotations

import fnmatch
import tomllib
from pathlib import Path

import numpy as np
import pytest

from klane.models.zoo import DEFAULT_PRELABELLER, ZOO, ZOO_DIR, resolve_checkpoint, zoo_model

ROOT = Path(__file__).resolve().parents[2]


def test_every_zoo_file_is_package_data_and_small():
    patterns = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["klane"]
    for model in ZOO:
        assert model.path.is_file(), model.path
        rel = model.path.relative_to(ROOT / "src" / "klane").as_posix()
        assert any(fnmatch.fnmatch(rel, p) for p in patterns), f"{rel} is not in pyproject's package-data"
        assert model.path.stat().st_size < 5_000_000  # small enough for the wheel
    assert sorted(p.name for p in ZOO_DIR.glob("*.pt")) == sorted(m.file for m in ZOO)  # nothing unlisted


@pytest.mark.slow  # torch, the network and one frame (~2 s)
@pytest.mark.parametrize(("name", "network"), [("sim-drives-rnf", "proj14-rnf-s13"), ("sim-drives", "proj14-gfc-t1")])
def test_load_by_name_and_predict(sim_tree, name, network):
    import torch

    from klane.config import load_preset
    from klane.io import DatasetIndex
    from klane.models import count_parameters, load_checkpoint
    from klane.predict.network import NetworkPredictor

    model, ckpt = load_checkpoint(name)
    assert ckpt["config"]["model"]["name"] == network == zoo_model(name).network.split()[0]
    assert ckpt["config"]["name"] == name  # named after the preset that trained it
    assert json_like(ckpt["config"]["model"]["backbone"]) == json_like(load_preset(name).model.backbone)
    assert count_parameters(model) == zoo_model(name).parameters
    assert "optimizer" not in ckpt  # weights only
    record = DatasetIndex(sim_tree).split("test")[0]
    predictor = NetworkPredictor(model, device="cpu")
    with torch.no_grad():
        pred = predictor.predict(record)
    conf = np.asarray(pred.conf)
    assert conf.shape == (144, 144) and np.isfinite(conf).all()
    assert 0 < np.count_nonzero(conf > 0.5) < conf.size // 4  # it finds some lane cells, not everything


def json_like(section) -> dict:
    """A config section (a dataclass or a dict) as JSON holds it (tuples as lists)."""
    import dataclasses
    import json

    return json.loads(json.dumps(section if isinstance(section, dict) else dataclasses.asdict(section)))


def test_a_file_of_that_name_wins(tmp_path, monkeypatch):
    from klane.models import read_checkpoint
    from klane.models.checkpoint import CheckpointError

    monkeypatch.chdir(tmp_path)
    Path("sim-drives").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="^sim-drives: "):
        read_checkpoint("sim-drives")
    assert resolve_checkpoint("sim-drives") == Path("sim-drives")


def test_unknown_name_is_not_found(tmp_path, monkeypatch):
    from klane.models import read_checkpoint

    monkeypatch.chdir(tmp_path)
    with pytest.raises(FileNotFoundError, match="no-such-model"):
        read_checkpoint("no-such-model")
    with pytest.raises(FileNotFoundError, match="zoo model: sim-drives"):
        resolve_checkpoint("no-such-model")


@pytest.mark.slow  # loads the network three times (~1.3 s)
def test_app_prelabels_with_the_shipped_model_by_default():
    from klane.app.models import build_catalog

    catalog = build_catalog([], [])
    assert catalog.active is not None and catalog.active.path == zoo_model(DEFAULT_PRELABELLER).path
    assert build_catalog([], [], start_heuristic=True).active.id == "heuristic"
    assert DEFAULT_PRELABELLER == "sim-drives-rnf"  # the zoo's best on unseen drives (docs/sim.md)
    named = build_catalog(["sim-drives"], [])
    assert named.active.path == zoo_model("sim-drives").path and len(named.choices) == 2  # heuristic + it


@pytest.mark.slow  # klane eval of the shipped model over the 3 test frames (~3 s)
def test_cli_eval_by_name(sim_tree, tmp_path, monkeypatch):
    import shutil

    from klane.cli import main

    monkeypatch.chdir(tmp_path)
    shutil.copytree(sim_tree, "KLane")
    assert main(["eval", "--ckpt", "sim-drives", "--data-root", "KLane", "--out", "ev", "--device", "cpu"]) == 0
    assert Path("ev/metrics.json").is_file()
