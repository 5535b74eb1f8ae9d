"""The run-folder lock: two ``klane train --resume RUN`` of one run at once (a requeued job while the first still
runs): the second is refused with one line naming the holder, and writes nothing; a lock left by a SIGKILLed run
never blocks the next one (the kernel releases it)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from klane.cli import main
from klane.config import apply_overrides, load_preset
from klane.train import train
from klane.train.runlock import LOCK_NAME

TRAIN = Path(__file__).resolve().parents[1] / "train"
REPO = TRAIN.parents[1]
PRESET = str(TRAIN / "tiny_preset.py")


@pytest.fixture(autouse=True)
def _fakes_on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(TRAIN))


def _cut_run(run: Path, delay: float) -> None:
    """A run of the tiny preset stopped after its checkpoint of step 2 (8 frames, 2 epochs of 4 steps)."""
    import train_fakes

    cfg = apply_overrides(load_preset(PRESET), [f"data.source_args={{'n': 8, 'delay': {delay}}}"])
    with train_fakes.crash_after(5), pytest.raises(RuntimeError, match="simulated crash"):
        train(cfg, run, plugins=("train_fakes",))
    assert torch.load(run / "last.pt", weights_only=True)["step"] == 2


def _holder_pid(run: Path) -> int | None:
    try:
        return json.loads((run / LOCK_NAME).read_text())["pid"]
    except (OSError, ValueError, KeyError):
        return None


@pytest.mark.slow  # ~8 s: a second interpreter trains
def test_a_second_resume_is_refused_and_a_killed_holder_blocks_nothing(tmp_path, capsys):
    run = tmp_path / "run"
    _cut_run(run, delay=0.1)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TRAIN), str(REPO / "src")]), OMP_NUM_THREADS="1")
    first = subprocess.Popen(
        [sys.executable, "-m", "klane", "train", "--resume", str(run), "--plugin", "train_fakes"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 60
        while _holder_pid(run) != first.pid:
            assert first.poll() is None, first.stderr.read().decode()[-2000:]
            assert time.monotonic() < deadline, "the first resume never took the lock"
            time.sleep(0.05)
        assert main(["train", "--resume", str(run), "--plugin", "train_fakes"]) == 2
        err = capsys.readouterr().err
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in err, err
        assert f"pid {first.pid}" in lines[0] and str(run) in lines[0]
        assert first.poll() is None, "the first run should still be training"
        os.killpg(first.pid, signal.SIGKILL)  # its lock dies with it
        first.wait(timeout=30)
    finally:
        if first.poll() is None:
            os.killpg(first.pid, signal.SIGKILL)
            first.wait()
    assert (run / LOCK_NAME).exists()  # left by the kill, held by nobody
    assert main(["train", "--resume", str(run), "--plugin", "train_fakes", "--no-progress"]) == 0
    assert torch.load(run / "last.pt", weights_only=True)["step"] == 8
    assert not (run / LOCK_NAME).exists()  # a finished run removes its lock file


@pytest.mark.slow  # ~0.8 s
def test_a_stale_lock_file_blocks_nothing(tmp_path):
    """A lock file no process holds (what a kill leaves; here with junk in it) is taken over."""
    run = tmp_path / "run"
    _cut_run(run, delay=0.0)
    (run / LOCK_NAME).write_text('{"pid": 1, "host": "elsewhere"')
    assert main(["train", "--resume", str(run), "--plugin", "train_fakes", "--no-progress"]) == 0
    assert torch.load(run / "last.pt", weights_only=True)["step"] == 8 and not (run / LOCK_NAME).exists()


def test_a_refused_new_run_leaves_no_folder(tmp_path):
    out = tmp_path / "new"
    assert main(["train", "--config", PRESET, "--out", str(out), "--set", "train.batch_size=0"]) == 2
    assert not out.exists()
