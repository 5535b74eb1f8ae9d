"""Hostile checkpoints: a crafted pickle that would run code is refused by every command that takes a checkpoint
(exit 2, one line naming the file, no traceback), the code never runs, and no file changes. Truncated, empty and
text files get one-line errors too. klane 0.1 checkpoints (plain data plus numpy RNG states) still load."""

from __future__ import annotations

import os
import pickle
import random
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from klane.app.predict import checkpoint_predictor
from klane.cli import main
from klane.errors import CheckpointError
from klane.models import build, load_checkpoint, save_checkpoint

TINY = {
    "encoder": {"out_channels": 4},
    "head": {"hidden": 8},
    "backbone": {"hidden_dim": 64, "heads": 2, "dim_head": 8, "mlp_dim": 32, "c_out": 8},
}


class _RunsCode:
    """Unpickling this calls os.system: a checkpoint holding it would write the marker file."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"echo pwned > {self.marker}",)


def _evil_files(folder: Path, marker: Path) -> dict[str, Path]:
    """The same payload as a torch.save zip (inside a plausible checkpoint dict) and as a bare legacy pickle."""
    folder.mkdir(parents=True, exist_ok=True)
    zipped = folder / "evil.pt"
    torch.save(
        {
            "format": "klane-ckpt-1",
            "model": {},
            "config": {"model": {"name": "proj28-gfc-t3"}},
            "epoch": _RunsCode(marker),
        },
        zipped,
    )
    legacy = folder / "evil-legacy.pth"
    with open(legacy, "wb") as f:
        pickle.dump({"net": _RunsCode(marker)}, f, protocol=2)  # the protocol torch.save writes
    return {"zip": zipped, "legacy": legacy}


def _commands(ckpt: Path, work: Path) -> dict[str, list[str]]:
    pcd = work / "frame.pcd"
    run = work / "run"
    run.mkdir(exist_ok=True)
    (run / "last.pt").write_bytes(ckpt.read_bytes())
    return {
        "eval": ["eval", "--ckpt", str(ckpt), "--data-root", str(work), "--out", str(work / "ev")],
        "infer": ["infer", "--ckpt", str(ckpt), str(pcd)],
        "explain": [
            "explain",
            "--ckpt",
            str(ckpt),
            "--data-root",
            str(work),
            "--frame",
            "000000000000001",
            "--out",
            str(work / "ex"),
        ],
        "export": [
            "export",
            "--ckpt",
            str(ckpt),
            "--onnx",
            str(work / "m.onnx"),
            "--safetensors",
            str(work / "m.safetensors"),
        ],
        "convert-official": ["convert-official", str(ckpt), str(work / "converted.pt")],
        "train --resume": ["train", "--resume", str(run)],
        "app --ckpt": ["app", "--ckpt", str(ckpt), "--data-root", str(work)],
    }


@pytest.mark.slow  # ~1.0 s
@pytest.mark.parametrize("form", ["zip", "legacy"])
@pytest.mark.parametrize(
    "command", ["eval", "infer", "explain", "export", "convert-official", "train --resume", "app --ckpt"]
)
def test_code_in_a_checkpoint_never_runs(snapshot, tmp_path, capsys, form, command):
    marker = tmp_path / "marker"
    work = tmp_path / "work"
    work.mkdir()
    (work / "frame.pcd").write_text("not read: the checkpoint is refused first\n")
    evil = _evil_files(tmp_path / "files", marker)[form]
    args = _commands(evil, work)[command]
    before = snapshot(tmp_path)
    assert main(args) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    shown = str(work / "run" / "last.pt") if command == "train --resume" else str(evil)
    assert shown in lines[0] and "refused" in lines[0] and "Traceback" not in err
    assert not marker.exists()
    assert snapshot(tmp_path) == before  # nothing written, nothing changed


def test_the_app_loader_refuses_it_too(tmp_path):
    marker = tmp_path / "marker"
    for path in _evil_files(tmp_path, marker).values():
        with pytest.raises(CheckpointError, match="refused"):
            checkpoint_predictor(path)
        with pytest.raises(CheckpointError, match="refused"):
            load_checkpoint(path)
    assert not marker.exists()


@pytest.fixture(scope="module")
def good_ckpt(tmp_path_factory) -> Path:
    torch.manual_seed(0)
    return save_checkpoint(tmp_path_factory.mktemp("ck") / "tiny.pt", build("pillars-gfc-t3", **TINY), epoch=1)


@pytest.mark.slow  # ~1.0 s
@pytest.mark.parametrize("kind", ["empty", "text", "truncated", "not a checkpoint"])
@pytest.mark.parametrize("command", ["eval", "export", "convert-official"])
def test_broken_files_get_one_line(snapshot, tmp_path, capsys, good_ckpt, kind, command):
    bad = tmp_path / "bad.pt"
    if kind == "empty":
        bad.write_bytes(b"")
    elif kind == "text":
        bad.write_text("these are my notes, not weights\n")
    elif kind == "truncated":
        bad.write_bytes(good_ckpt.read_bytes()[:5000])
    else:
        torch.save([1, 2, 3], bad)
    work = tmp_path / "work"
    work.mkdir()
    args = _commands(bad, work)[command]
    before = snapshot(tmp_path)
    assert main(args) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and str(bad) in err and "Traceback" not in err, err
    assert snapshot(tmp_path) == before


def test_klane_0_1_checkpoints_still_load(tmp_path, good_ckpt):
    """0.1 wrote config["model"] as {"name", "overrides"} and numpy's own RNG state tuple in training checkpoints."""
    model, ckpt = load_checkpoint(good_ckpt)
    old = {
        "format": "klane-ckpt-1",
        "model": ckpt["model"],
        "epoch": 3,
        "config": {
            "model": {
                "name": "pillars-gfc-t3",
                "overrides": {
                    "encoder_channels": 4,
                    "hidden_dim": 64,
                    "heads": 2,
                    "dim_head": 8,
                    "mlp_dim": 32,
                    "c_out": 8,
                    "head_hidden": 8,
                },
            }
        },
        "rng": {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()},
    }
    torch.save(old, tmp_path / "old.pt")
    again, back = load_checkpoint(tmp_path / "old.pt")
    assert again.config == model.config and back["rng"]["numpy"][1].dtype == np.uint32
    for key, value in model.state_dict().items():
        assert torch.equal(value, again.state_dict()[key]), key


def test_safetensors_export_loads_everywhere_a_checkpoint_does(tmp_path, capsys, good_ckpt):
    out = tmp_path / "tiny.safetensors"
    assert main(["export", "--ckpt", str(good_ckpt), "--safetensors", str(out)]) == 0
    assert out.read_bytes()[8:9] == b"{"  # a safetensors header, no pickle
    model, _ = load_checkpoint(good_ckpt)
    again, _ = load_checkpoint(out)
    assert again.config == model.config
    for key, value in model.state_dict().items():
        assert torch.equal(value, again.state_dict()[key]), key
    assert main(["export", "--ckpt", str(good_ckpt), "--safetensors", str(out)]) == 2  # no silent overwrite
    assert "already exists" in capsys.readouterr().err
