from __future__ import annotations

import dataclasses

import pytest

from klane.config import ExperimentConfig, apply_overrides, config_from_dict, load_preset, preset_names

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
    cfg = apply_overrides(load_preset("proj28-gfc-t3"),
                          ["train.lr=3e-4", "train.epochs=5", "model.overrides.hidden_dim=128", "model.name=proj28-gfc-m3",
                           "data.max_train_frames=None", "train.amp=False", "train.lr=1"])
    assert cfg.train.lr == 1.0 and isinstance(cfg.train.lr, float)
    assert cfg.train.epochs == 5 and cfg.train.amp is False
    assert cfg.model.overrides == {"hidden_dim": 128} and cfg.model.name == "proj28-gfc-m3"
    assert cfg.data.max_train_frames is None


def test_override_errors():
    cfg = ExperimentConfig()
    with pytest.raises(KeyError, match=r"'lrr'.*'lr'"):
        apply_overrides(cfg, ["train.lrr=1e-3"])
    with pytest.raises(KeyError, match="trainn"):
        apply_overrides(cfg, ["trainn.lr=1e-3"])
    with pytest.raises(TypeError, match="train.epochs"):
        apply_overrides(cfg, ["train.epochs=2.5"])
    with pytest.raises(TypeError, match="train.amp"):
        apply_overrides(cfg, ["train.amp=1"])
    with pytest.raises(ValueError, match="key=value"):
        apply_overrides(cfg, ["train.lr"])
    with pytest.raises(KeyError, match="section"):
        apply_overrides(cfg, ["train=3"])


def test_config_dict_round_trip():
    cfg = apply_overrides(load_preset("demo"), ["model.overrides.x=1"])
    assert config_from_dict(cfg.to_dict()) == cfg
    with pytest.raises(KeyError, match="bogus"):
        config_from_dict({**cfg.to_dict(), "bogus": 1})
    assert dataclasses.is_dataclass(cfg)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.train.lr = 1.0  # type: ignore[misc]


def test_preset_name_wins_over_a_folder_of_that_name(tmp_path, monkeypatch):
    (tmp_path / "demo").mkdir()
    monkeypatch.chdir(tmp_path)
    assert load_preset("demo").name == "demo"
