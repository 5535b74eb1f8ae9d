"""What training says: a start summary printed and kept in run.json, TensorBoard when installed, and Ctrl-C naming
the --resume command."""

from __future__ import annotations

import json
import sys
import types
from pathlib import Path

import pytest
import torch

import klane
from klane import cli
from klane.config import apply_overrides, load_preset
from klane.train import resume, train

HERE = Path(__file__).resolve().parent
PRESET = str(HERE / "tiny_preset.py")
PLUGINS = ("train_fakes",)  # the tiny preset's network is out-of-tree code: named, as --plugin names it
pytestmark = pytest.mark.slow  # each trains a tiny run (0.4-2.5 s; the first in a process ~6 s of imports)


@pytest.fixture(autouse=True)
def _fakes_on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(HERE))


def test_the_start_summary_is_printed_and_recorded(tmp_path, capsys):
    cfg = apply_overrides(load_preset(PRESET), ["train.epochs=1", "train.val_every=1"])
    train(cfg, tmp_path / "run", plugins=PLUGINS)
    out = capsys.readouterr().out
    assert "klane train: tiny (train_fakes:TinyNet) into" in out
    assert f"klane {klane.__version__}, torch {torch.__version__}" in out and "device cpu, precision fp32" in out
    assert "train 12 frames (train); validation 12 frames of heldout every 1 epochs" in out and "seed 7" in out
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert run["config"] == "tiny" and run["klane"] == klane.__version__ and run["torch"] == torch.__version__
    assert (run["device"], run["precision"], run["seed"], run["train_frames"]) == ("cpu", "fp32", 7, 12)
    assert run["run_dir"] == str(tmp_path / "run") and run["resumes"] == []


def test_a_resume_is_appended_to_run_json(tmp_path, capsys):
    cfg = apply_overrides(load_preset(PRESET), ["train.epochs=1"])
    train(cfg, tmp_path / "run", plugins=PLUGINS)
    ckpt = torch.load(tmp_path / "run" / "last.pt", weights_only=True)
    ckpt["epoch"], ckpt["epoch_step"] = 0, 3  # as if killed mid-epoch
    torch.save(ckpt, tmp_path / "run" / "last.pt")
    resume(tmp_path / "run", plugins=PLUGINS)
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert run["start_step"] == 0 and [r["start_step"] for r in run["resumes"]] == [ckpt["step"]]
    assert "resumed at step" in capsys.readouterr().out


def test_tensorboard_logs_when_installed(tmp_path, monkeypatch, capsys):
    scalars = []

    class Writer:
        def __init__(self, logdir):
            self.logdir = logdir

        def add_scalar(self, key, value, step):
            scalars.append((key, step))

        def close(self):
            pass

    fake = types.ModuleType("torch.utils.tensorboard")
    fake.SummaryWriter = Writer
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", fake)
    train(apply_overrides(load_preset(PRESET), ["train.epochs=1"]), tmp_path / "run", plugins=PLUGINS)
    assert ("loss", 1) in scalars
    tb = str(tmp_path / "run" / "tb")
    assert f"TensorBoard {tb} (tensorboard --logdir {tb})" in capsys.readouterr().out
    assert json.loads((tmp_path / "run" / "run.json").read_text())["tensorboard"] == tb


def test_without_tensorboard_the_summary_says_how_to_get_it(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)  # import fails: not installed
    train(apply_overrides(load_preset(PRESET), ["train.epochs=1"]), tmp_path / "run", plugins=PLUGINS)
    assert "TensorBoard off (pip install 'klane[tensorboard]'" in capsys.readouterr().out


def test_ctrl_c_names_the_resume_command(tmp_path, monkeypatch, capsys):
    from klane.train.trainer import Trainer

    real = Trainer._save

    def interrupt_after_first_checkpoint(self, name):
        real(self, name)
        self._writer.wait()
        raise KeyboardInterrupt

    monkeypatch.setattr(Trainer, "_save", interrupt_after_first_checkpoint)
    monkeypatch.chdir(tmp_path)
    assert cli.main(["train", "--config", PRESET, "--out", "runs/tiny", "--plugin", "train_fakes"]) == 130
    err = capsys.readouterr().err
    assert "klane train: interrupted; continue with: klane train --resume runs/tiny --plugin train_fakes" in err
    monkeypatch.undo()
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(HERE))
    assert cli.main(["train", "--resume", "runs/tiny", "--plugin", "train_fakes"]) == 0  # the command it named works
