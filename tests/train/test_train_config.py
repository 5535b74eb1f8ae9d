from __future__ import annotations

import dataclasses
import json

import pytest

from klane.config import (
    ExperimentConfig,
    GFCMConfig,
    apply_overrides,
    config_from_dict,
    load_preset,
    model_config,
    preset_names,
)

TABLE1 = ["proj28-gfc-t3", "proj28-gfc-m3", "proj28-rnf-c13", "pillars-gfc-t5", "pillars-gfc-m5", "demo"]


@pytest.mark.parametrize("name", TABLE1)
def test_presets_load(name):
    cfg = load_preset(name)
    assert isinstance(cfg, ExperimentConfig)
    assert name in preset_names()
    if name != "demo":
        assert cfg.model.name == name
        t = cfg.train
        assert (t.lr, t.batch_size, t.epochs, t.seed) == (2e-4, 4, 60, 2021)


def test_load_preset_by_path(tmp_path):
    path = tmp_path / "mine.py"
    path.write_text(
        "from klane.config import ExperimentConfig, TrainConfig\n"
        "def config():\n    return ExperimentConfig(name='mine', train=TrainConfig(epochs=3 * 2))\n"
    )
    cfg = load_preset(str(path))
    assert cfg.name == "mine" and cfg.train.epochs == 6


def test_unknown_preset_lists_names():
    with pytest.raises(FileNotFoundError, match="proj28-gfc-t3"):
        load_preset("no-such-preset")


def test_overrides_parse_and_typecheck():
    cfg = apply_overrides(
        load_preset("proj28-gfc-t3"),
        [
            "train.lr=3e-4",
            "train.epochs=5",
            "model.backbone.hidden_dim=128",
            "model.name=proj28-gfc-m3",
            "data.max_train_frames=None",
            "train.tf32=False",
            "train.precision=fp16",
            "train.lr=1",
        ],
    )
    assert cfg.train.lr == 1.0 and isinstance(cfg.train.lr, float)
    assert cfg.train.epochs == 5 and cfg.train.tf32 is False and cfg.train.precision == "fp16"
    # The name picks the variant first (whatever the order of the keys), then its fields are set.
    assert cfg.model.name == "proj28-gfc-m3" and isinstance(cfg.model.backbone, GFCMConfig)
    assert cfg.model.backbone.hidden_dim == 128 and cfg.model.backbone.depth == 3
    assert cfg.data.max_train_frames is None


def test_model_keys_are_typed_like_every_other_key():
    cfg = apply_overrides(
        load_preset("proj28-gfc-t3"),
        ["model.backbone.depth=5", "model.encoder.layers=[1, 1, 1]", "model.head.hidden=None"],
    )
    assert cfg.model.backbone.depth == 5 and cfg.model.encoder.layers == (1, 1, 1) and cfg.model.head.hidden is None
    assert cfg.model == model_config("proj28-gfc-t3", backbone={"depth": 5}, encoder={"layers": (1, 1, 1)})
    with pytest.raises(TypeError, match=r"model\.backbone\.depth: got 2\.5"):
        apply_overrides(cfg, ["model.backbone.depth=2.5"])
    with pytest.raises(KeyError, match=r"'kind'.*'depth'"):
        apply_overrides(cfg, ["model.backbone.kind='s'"])  # a GFC-T backbone has no RNF kind
    with pytest.raises(ValueError, match="positive int"):
        apply_overrides(cfg, ["model.backbone.depth=0"])
    with pytest.raises(TypeError, match="expected 3"):
        apply_overrides(cfg, ["model.encoder.layers=(1, 1)"])
    with pytest.raises(ValueError, match="unknown model 'proj29-gfc-t3'"):
        apply_overrides(cfg, ["model.name=proj29-gfc-t3"])
    with pytest.raises(KeyError, match="section"):
        apply_overrides(cfg, ["model.backbone=3"])
    # A section given as a dict updates it key by key.
    assert apply_overrides(cfg, ["model.backbone={'depth': 1}"]).model.backbone.depth == 1


def test_override_errors():
    cfg = ExperimentConfig()
    with pytest.raises(KeyError, match=r"'lrr'.*'lr'"):
        apply_overrides(cfg, ["train.lrr=1e-3"])
    with pytest.raises(KeyError, match="trainn"):
        apply_overrides(cfg, ["trainn.lr=1e-3"])
    with pytest.raises(TypeError, match="train.epochs"):
        apply_overrides(cfg, ["train.epochs=2.5"])
    with pytest.raises(TypeError, match="train.tf32"):
        apply_overrides(cfg, ["train.tf32=1"])
    with pytest.raises(ValueError, match=r"train.precision='fp8': expected one of auto, fp32, bf16, fp16"):
        apply_overrides(cfg, ["train.precision=fp8"])
    with pytest.raises(ValueError, match=r"eval.precision='auto': expected one of fp32, bf16, fp16"):
        apply_overrides(cfg, ["eval.precision=auto"])
    with pytest.raises(ValueError, match="key=value"):
        apply_overrides(cfg, ["train.lr"])
    with pytest.raises(KeyError, match="section"):
        apply_overrides(cfg, ["train=3"])


def test_config_dict_round_trip():
    cfg = apply_overrides(load_preset("demo"), ["model.backbone.depth=2", "data.source_args={'x': 1}"])
    assert config_from_dict(json.loads(cfg.to_json())) == cfg  # through JSON: tuples come back as lists
    with pytest.raises(KeyError, match="bogus"):
        config_from_dict({**cfg.to_dict(), "bogus": 1})
    assert dataclasses.is_dataclass(cfg)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.train.lr = 1.0  # type: ignore[misc]


def test_klane_0_1_model_config_converts_on_read():
    old = {
        "name": "proj14-gfc-t1",
        "overrides": {
            "encoder_width": 8,
            "proj_blocks": [1, 1, 1],
            "encoder_channels": 16,
            "patch_size": 4,
            "hidden_dim": 128,
            "heads": 2,
            "dim_head": 32,
            "mlp_dim": 256,
            "c_out": 32,
            "head_hidden": 16,
        },
    }
    assert config_from_dict({**ExperimentConfig().to_dict(), "model": old}).model == load_preset("demo").model
    with pytest.raises(ValueError, match="'hiden_dim'"):
        config_from_dict({"model": {"name": "proj28-gfc-t3", "overrides": {"hiden_dim": 1}}})


def test_preset_name_wins_over_a_folder_of_that_name(tmp_path, monkeypatch):
    (tmp_path / "demo").mkdir()
    monkeypatch.chdir(tmp_path)
    assert load_preset("demo").name == "demo"
