"""Trainer: loss goes down, checkpoints are complete, and a run killed with SIGKILL mid-epoch resumes bit for bit."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from klane import cli
from klane.config import apply_overrides, load_preset
from klane.train import resume, train

HERE = Path(__file__).resolve().parent
PRESET = str(HERE / "tiny_preset.py")
ROWREF_PRESET = str(HERE / "tiny_rowref_preset.py")  # a real klane network: the RowRef head and its row loss
REPO = HERE.parents[1]


@pytest.fixture(autouse=True)
def _fakes_on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(HERE))


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path, map_location="cpu", weights_only=True)["model"]


def test_train_lowers_loss_and_writes_run(tmp_path):
    cfg = apply_overrides(load_preset(PRESET), ["train.epochs=3"])
    result = train(cfg, tmp_path / "run", plugins=("train_fakes",))
    assert result.steps == 3 * 6 and result.epochs == 3
    lines = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    losses = [x["loss"] for x in lines if "loss" in x]
    assert len(losses) == 18 and losses[-1] < losses[0]
    assert [x["step"] for x in lines] == list(range(1, 19))
    ckpt = torch.load(tmp_path / "run" / "last.pt", weights_only=True)
    for key in ("model", "config", "epoch", "optimizer", "scheduler", "rng", "sampler", "step"):
        assert key in ckpt
    assert ckpt["epoch"] == 3 and ckpt["step"] == 18 and ckpt["format"] == "klane-ckpt-1"
    assert ckpt["config"]["model"]["name"] == "train_fakes:TinyNet"
    assert json.loads((tmp_path / "run" / "config.json").read_text()) == json.loads(cfg.to_json())
    # cosine over all iterations: the lr ends at min_lr
    assert lines[-1]["lr"] == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(FileExistsError, match="--resume"):
        train(cfg, tmp_path / "run", plugins=("train_fakes",))


def test_resume_from_mid_epoch_checkpoint_is_exact(tmp_path):
    """In-process: stop after a mid-epoch checkpoint (by truncating the epoch budget), resume, compare."""
    cfg = load_preset(PRESET)
    train(cfg, tmp_path / "full", plugins=("train_fakes",))
    # A run whose last.pt is the mid-epoch checkpoint of step 4 (epoch 0 has 6 steps): copy it from a run
    # stopped there by raising from the data pipeline.
    import train_fakes

    with train_fakes.crash_after(9), pytest.raises(RuntimeError, match="simulated crash"):
        train(cfg, tmp_path / "cut", plugins=("train_fakes",))  # 4 batches of 2 served, then the 5th batch fails
    state = torch.load(tmp_path / "cut" / "last.pt", weights_only=True)
    assert (state["epoch"], state["epoch_step"], state["step"]) == (0, 4, 4)
    resume(tmp_path / "cut", plugins=("train_fakes",))
    full, cut = _weights(tmp_path / "full" / "last.pt"), _weights(tmp_path / "cut" / "last.pt")
    assert full.keys() == cut.keys()
    for key in full:
        assert torch.equal(full[key], cut[key]), key
    steps = [json.loads(x)["step"] for x in (tmp_path / "cut" / "metrics.jsonl").read_text().splitlines()]
    assert steps == list(range(1, 13))


@pytest.mark.slow  # ~11.7 s
@pytest.mark.parametrize("preset", [PRESET, ROWREF_PRESET], ids=["tinynet", "rowref"])
def test_sigkill_mid_epoch_then_resume_is_bit_identical(tmp_path, preset):
    run = tmp_path / "killed"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(HERE), str(REPO / "src")]))
    args = dict(load_preset(preset).data.source_args)
    cmd = [
        sys.executable,
        "-m",
        "klane",
        "train",
        "--config",
        preset,
        "--out",
        str(run),
        "--no-progress",
        "--plugin",
        "train_fakes",
        "--set",
        f"data.source_args={dict(args, delay=0.05)!r}",
    ]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    metrics = run / "metrics.jsonl"
    deadline = time.time() + 60
    try:
        # Kill once step 7 (epoch 1, between the checkpoints of steps 6 and 8) is logged.
        while time.time() < deadline and proc.poll() is None:
            if metrics.exists() and any(
                json.loads(x).get("step") == 7 for x in metrics.read_text().splitlines() if x.endswith("}")
            ):
                break
            time.sleep(0.01)
        assert proc.poll() is None, f"the run ended before it could be killed: {proc.stderr.read().decode()[-2000:]}"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    state = torch.load(run / "last.pt", weights_only=True)
    assert state["step"] < 12, "the killed run should not have finished"
    assert cli.main(["train", "--resume", str(run), "--plugin", "train_fakes"]) == 0
    cfg = apply_overrides(load_preset(preset), [f"data.source_args={dict(args, delay=0.0)!r}"])
    train(cfg, tmp_path / "straight", plugins=("train_fakes",))
    a, b = _weights(run / "last.pt"), _weights(tmp_path / "straight" / "last.pt")
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key
    last = torch.load(run / "last.pt", weights_only=True)
    assert last["step"] == 12
    if preset == ROWREF_PRESET:  # the head's loss trained it, and the checkpoint records the write-back choice
        assert "head.correlator.out.weight" in a and last["config"]["model"]["head"]["faithful"] is False
        lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
        assert {"ext", "cls", "ext2", "cls2"} <= set(lines[-1])
    assert not list(run.glob(".*.tmp"))


def test_cli_train_errors(tmp_path, capsys):
    assert cli.main(["train", "--config", PRESET, "--out", str(tmp_path / "r"), "--set", "train.nope=1"]) == 2
    assert "nope" in capsys.readouterr().err
    assert cli.main(["train", "--resume", str(tmp_path / "missing")]) == 2
    assert cli.main(["train"]) == 2


@pytest.mark.slow  # trains a tiny run
def test_train_threads_apply_to_the_run_only(tmp_path):
    """train.threads sets torch's thread count for the run; the caller's count is back afterwards (a library
    caller's next forward, e.g. klane export's onnxruntime check, runs as it would have)."""
    before = torch.get_num_threads()
    cfg = apply_overrides(load_preset(PRESET), ["train.epochs=1", f"train.threads={1 if before > 1 else 2}"])
    train(cfg, tmp_path / "run", plugins=("train_fakes",))
    assert torch.get_num_threads() == before
