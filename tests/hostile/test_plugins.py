"""Hostile names: a checkpoint, config or run folder naming ``"module:callable"`` code (a network or a dataset
source) never imports it by itself, ``klane train --resume RUN`` included; a run folder shipping the module beside
its last.pt, resumed from inside that folder (where ``python -m klane`` looks for modules first), runs nothing.
Only ``--plugin MODULE`` on the command line allows an out-of-tree module. The planted module writes a marker
file when imported: it must never appear, and the command fails with one line, exit 2."""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from klane.cli import main
from klane.config import DataConfig, ExperimentConfig, ModelConfig, TrainConfig
from klane.models import build
from klane.models.checkpoint import CKPT_FORMAT
from klane.train import resume

REPO = Path(__file__).resolve().parents[2]
_names = itertools.count()


def _plant(folder: Path, marker: Path, name: str | None = None) -> str:
    """A module in ``folder`` whose import writes ``marker``; its name (unique: sys.modules caches imports)."""
    name = name or f"klane_evil_{os.getpid()}_{next(_names)}"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{name}.py").write_text(
        f"open({str(marker)!r}, 'w').write('ran')\n"
        "def net():\n    raise SystemExit('called')\n"
        "def data(**kw):\n    raise SystemExit('called')\n"
    )
    return name


def _run_folder(run: Path, model: str = "proj28-gfc-t3", source: str = "klane") -> Path:
    """A run folder whose last.pt names ``model`` and ``data.source`` (the weights are never reached)."""
    cfg = ExperimentConfig(
        name="x",
        model=ModelConfig.named(model),
        data=DataConfig(source=source, data_root="nowhere", workers=0),
        train=TrainConfig(epochs=1, progress=False, threads=1),
    )
    run.mkdir(parents=True, exist_ok=True)
    torch.save(
        {"format": CKPT_FORMAT, "model": {}, "config": cfg.to_dict(), "epoch": 0, "epoch_step": 0, "step": 0},
        run / "last.pt",
    )
    (run / "config.json").write_text(cfg.to_json() + "\n")
    return run


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.mark.parametrize("where", ["model.name", "data.source"])
def test_resume_never_imports_a_name_in_the_checkpoint(tmp_path, monkeypatch, capsys, where):
    marker = tmp_path / "marker"
    run = tmp_path / "run"
    module = _plant(run, marker)
    monkeypatch.syspath_prepend(str(run))  # the module is importable: only klane's refusal keeps it out
    if where == "model.name":
        _run_folder(run, model=f"{module}:net")
    else:
        _run_folder(run, source=f"{module}:data")
    assert main(["train", "--resume", str(run), "--no-progress"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert where in line and "--plugin" in line and str(run / "last.pt") in line
    assert not marker.exists()
    with pytest.raises(ValueError, match="--plugin"):
        resume(run)  # the Python API refuses it too
    assert not marker.exists()


def test_a_config_naming_code_needs_plugin(tmp_path, monkeypatch, capsys):
    """A .py config runs because the user named it; a "module:callable" name inside it still needs --plugin."""
    marker = tmp_path / "marker"
    module = _plant(tmp_path / "mods", marker)
    monkeypatch.syspath_prepend(str(tmp_path / "mods"))
    preset = tmp_path / "preset.py"
    preset.write_text(
        "from klane.config import DataConfig, ExperimentConfig, ModelConfig\n"
        "def config():\n"
        f"    return ExperimentConfig(name='p', model=ModelConfig(name='{module}:net'),\n"
        f"                            data=DataConfig(source='{module}:data'))\n"
    )
    assert main(["train", "--config", str(preset), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
    assert "--plugin " + module in _one_line(capsys.readouterr().err)
    assert not marker.exists() and not (tmp_path / "out").exists()


def test_build_imports_only_what_plugins_names(tmp_path, monkeypatch):
    marker = tmp_path / "marker"
    module = _plant(tmp_path / "mods", marker)
    monkeypatch.syspath_prepend(str(tmp_path / "mods"))
    with pytest.raises(ValueError, match="--plugin"):
        build(f"{module}:net")
    with pytest.raises(ValueError, match="--plugin"):
        build(f"{module}:net", plugins=("other_module",))
    with pytest.raises(TypeError):
        build(f"{module}:net", plugins=True)  # no blanket permission
    assert not marker.exists()
    with pytest.raises(SystemExit, match="called"):
        build(f"{module}:net", plugins=(module,))  # named on the command line: imported, then called
    assert marker.exists()  # the planted module works: the refusals above are klane's


@pytest.mark.slow  # ~3 s: a fresh interpreter
def test_a_run_folder_shipping_klane_extras_runs_nothing(tmp_path):
    """``python -m klane`` puts the current folder first on sys.path: resumed from inside a stranger's run folder,
    a checkpoint naming ``klane_extras:net`` would import the folder's klane_extras.py."""
    marker = tmp_path / "marker"
    run = _run_folder(tmp_path / "run", model="klane_extras:net", source="klane_extras:data")
    _plant(run, marker, name="klane_extras")
    env = dict(os.environ, PYTHONPATH=str(REPO / "src"))
    proc = subprocess.run(
        [sys.executable, "-m", "klane", "train", "--resume", ".", "--no-progress"],
        cwd=run,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 2, proc.stderr
    assert "--plugin klane_extras" in _one_line(proc.stderr)
    assert not marker.exists()
