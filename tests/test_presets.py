"""The presets state only what differs from the defaults (nanoGPT's config files): a keyword that repeats the
default of the config field it sets is refused, so a default changed in klane.config reaches every preset."""

from __future__ import annotations

import ast
import dataclasses
import importlib.resources
from pathlib import Path

import pytest

import klane.config as K
from klane.config import model as M
from klane.presets import _paper

CONFIGS = {cls.__name__: cls for cls in (K.DataConfig, K.TrainConfig, K.EvalConfig, K.ExperimentConfig)}
CONFIGS |= {
    cls.__name__: cls
    for cls in (
        M.ProjectorConfig,
        M.PillarEncoderConfig,
        M.GFCTConfig,
        M.GFCMConfig,
        M.RNFConfig,
        M.HeadConfig,
        M.RowRefHeadConfig,
    )
}
PRESET_FILES = sorted(p for p in importlib.resources.files("klane.presets").iterdir() if p.name.endswith(".py"))


def _default_of(cls, name: str):
    f = next((f for f in dataclasses.fields(cls) if f.name == name), None)
    if f is None or f.default is dataclasses.MISSING:
        return dataclasses.MISSING
    return f.default


def repeated_defaults(source: str, where: str) -> list[str]:
    """Keywords in ``source`` whose literal value equals the default they would set: a config class's own field, a
    ``paper(...)`` TrainConfig field (against the Table-1 training), or a ``model_config(name, section={...})`` key
    (against that network's defaults)."""
    found = []
    for node in ast.walk(ast.parse(source, where)):
        if not isinstance(node, ast.Call) or not isinstance(node.func, ast.Name):
            continue
        for kw in node.keywords:
            try:
                value = ast.literal_eval(kw.value)
            except ValueError:
                continue
            if isinstance(value, list):
                value = tuple(value)
            if node.func.id in CONFIGS:
                default = _default_of(CONFIGS[node.func.id], kw.arg)
                if default is not dataclasses.MISSING and default == value:
                    found.append(f"{where}:{kw.lineno} {node.func.id}({kw.arg}={value!r}) is the default")
            elif node.func.id == "paper" and getattr(_paper.TRAIN, kw.arg, dataclasses.MISSING) == value:
                found.append(f"{where}:{kw.lineno} paper({kw.arg}={value!r}) is the Table-1 training's")
            elif node.func.id == "model_config" and isinstance(value, dict) and isinstance(node.args[0], ast.Constant):
                section = getattr(M.ModelConfig.named(node.args[0].value), kw.arg)
                same = [k for k, v in value.items() if getattr(section, k, dataclasses.MISSING) == v]
                found += [f"{where}:{kw.lineno} model_config({kw.arg}={{{k!r}: ...}}) is the default" for k in same]
    return found


@pytest.mark.parametrize("path", PRESET_FILES, ids=lambda p: p.name)
def test_preset_states_only_differences(path):
    assert repeated_defaults(Path(path).read_text(), path.name) == []


def test_a_repeated_default_is_found():
    """The check fails on the presets as they were (every Table-1 file repeated the paper's TrainConfig)."""
    old = """
def config():
    return ExperimentConfig(
        name="proj28-gfc-t3",
        model=model_config("proj28-gfc-t3-rowref", head={"faithful": True, "hidden": 16}),
        data=DataConfig(workers=4),
        train=TrainConfig(epochs=60, batch_size=4, lr=2e-4, seed=2021, val_every=5, log_every=20, ckpt_every=500),
    )
"""
    assert repeated_defaults(old, "old.py") == [
        "old.py:5 model_config(head={'faithful': ...}) is the default",
        "old.py:7 TrainConfig(epochs=60) is the default",
        "old.py:7 TrainConfig(batch_size=4) is the default",
        "old.py:7 TrainConfig(lr=0.0002) is the default",
        "old.py:7 TrainConfig(seed=2021) is the default",
        "old.py:7 TrainConfig(log_every=20) is the default",
    ]
    assert repeated_defaults("paper('proj28-gfc-t3', val_every=5, epochs=35)", "p.py") == [
        "p.py:1 paper(val_every=5) is the Table-1 training's"
    ]


def test_table1_presets_keep_their_training():
    """The shared Table-1 training is what the presets held before (Adam 2e-4, batch 4, 60 epochs, seed 2021,
    validation every 5 epochs, checkpoints every 500 steps, 4 workers)."""
    for name in ("proj28-gfc-t3", "pillars-gfc-m5", "proj28-rnf-s13"):
        cfg = K.load_preset(name)
        t = cfg.train
        assert (t.lr, t.batch_size, t.epochs, t.seed, t.val_every, t.log_every, t.ckpt_every) == (
            2e-4,
            4,
            60,
            2021,
            5,
            20,
            500,
        )
        assert cfg.data.workers == 4 and cfg.model == M.ModelConfig.named(name) and cfg.name == name
    rowref = K.load_preset("proj28-gfc-t3-rowref")
    assert (rowref.train.epochs, rowref.train.lr, rowref.train.val_every) == (35, 1e-4, 5)
    assert rowref.model.head.faithful is True
