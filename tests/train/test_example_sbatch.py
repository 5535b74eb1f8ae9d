"""examples/slurm/train.sbatch runs as written under bash on one "node" (scontrol and srun stood in for by shims,
2 gloo processes), and the same script run again, as a requeue runs it, continues the run (--resume auto)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
SCRIPT = REPO / "examples" / "slurm" / "train.sbatch"


def _job_id() -> int:
    """A job id whose port (29500 + id % 20000, as the script derives it) is free now."""
    for _ in range(50):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if 29500 <= port < 49500:
            return port - 29500
    pytest.skip("no free port in the script's range")


def _shims(folder: Path) -> Path:
    folder.mkdir()
    (folder / "scontrol").write_text("#!/bin/sh\necho 127.0.0.1\n")  # show hostnames: the one node
    (folder / "srun").write_text('#!/bin/sh\nwhile [ "${1#-}" != "$1" ]; do shift; done\nexec "$@"\n')  # 1 task
    (folder / "torchrun").write_text(f'#!/bin/sh\nexec {sys.executable} -m torch.distributed.run "$@"\n')
    for shim in folder.iterdir():
        shim.chmod(0o755)
    return folder


def _run(env: dict[str, str], cwd: Path) -> subprocess.CompletedProcess:
    proc = subprocess.Popen(
        ["bash", str(SCRIPT)],
        env=env,
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        out, _ = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, "")


@pytest.mark.slow  # ~20 s: two 2-process jobs
def test_the_sbatch_example_trains_and_a_requeue_continues(tmp_path):
    env = dict(
        os.environ,
        PATH=f"{_shims(tmp_path / 'bin')}{os.pathsep}{os.environ['PATH']}",
        PYTHONPATH=os.pathsep.join([str(HERE), str(REPO / "src")]),
        OMP_NUM_THREADS="1",
        SLURM_JOB_NODELIST="node1",
        SLURM_JOB_NUM_NODES="1",
        SLURM_GPUS_ON_NODE="2",
        SLURM_JOB_ID=str(_job_id()),
        SLURM_JOB_NAME="tiny",
        CONFIG=str(HERE / "tiny_preset.py"),
        DATA="unused",
        RUN="runs/tiny",
        CACHE="cache",
        KLANE_ARGS="--plugin train_fakes",
    )
    first = _run(env, tmp_path)
    assert first.returncode == 0, first.stdout[-3000:]
    state = torch.load(tmp_path / "runs" / "tiny" / "last.pt", weights_only=True)
    assert state["world_size"] == 2 and state["epoch"] == 2
    again = _run(dict(env, SLURM_RESTART_COUNT="1"), tmp_path)  # the requeued job: the same script
    assert again.returncode == 0, again.stdout[-3000:]
    assert "restart 1" in again.stdout and "continuing" in again.stdout
