"""Restarts nobody types: ``klane train --resume auto`` run again as it is, by torchrun's elastic agent after a
rank died (``--max-restarts 1``) or by SLURM after a requeue (the whole job SIGKILLed, the same command run again),
finishes the job with the weights of an uninterrupted run; and two torchrun launchers of one node each
(``--nnodes 2``, c10d rendezvous on 127.0.0.1, gloo) train the weights of one launcher with two processes.

Every wait is bounded (subprocess timeouts; a launcher and its ranks are killed as a group whatever happens)."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from klane import cli
from klane.config import apply_overrides, load_preset
from klane.train import train

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
PRESET = str(HERE / "tiny_preset.py")
TRAIN = [
    "-m",
    "klane",
    "train",
    "--config",
    PRESET,
    "--resume",
    "auto",
    "--plugin",
    "train_fakes",
    "--no-progress",
    "--set",
    "train.dist_timeout_s=60.0",
]


@pytest.fixture(autouse=True)
def _fakes_on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(HERE))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("TRAIN_FAKES_", "SLURM_", "TORCHELASTIC_"))}
    return dict(env, PYTHONPATH=os.pathsep.join([str(HERE), str(REPO / "src")]), OMP_NUM_THREADS="1", **extra)


def _torchrun(*args: str) -> list[str]:
    return [sys.executable, "-m", "torch.distributed.run", *args]


def _descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (torchrun starts each rank in a session of its own: no process group holds them)."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    found, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found


def _kill_job(proc: subprocess.Popen) -> None:
    """SIGKILL a launcher, its process group and every rank below it, then reap the launcher."""
    for pid in _descendants(proc.pid):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)


def _launch(cmd: list[str], env: dict[str, str], timeout: float = 240) -> subprocess.CompletedProcess:
    """Run a launcher in its own process group; on a timeout the launcher and its ranks are killed."""
    proc = subprocess.Popen(
        cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
    )
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        _kill_job(proc)
        out, _ = proc.communicate(timeout=30)
        pytest.fail(f"{cmd[2:6]}: no end in {timeout:.0f} s: {out[-3000:]}")
    finally:
        if proc.poll() is None:
            _kill_job(proc)
    return subprocess.CompletedProcess(cmd, proc.returncode, out, "")


def _two_ranks(run: Path, *extra: str) -> list[str]:
    port = _free_port()
    return _torchrun(
        "--nnodes",
        "1",
        "--nproc-per-node",
        "2",
        "--rdzv-backend",
        "c10d",
        "--rdzv-endpoint",
        f"127.0.0.1:{port}",
        *extra,
        *TRAIN,
        "--out",
        str(run),
    )


def _alive(pid_file: Path) -> bool:
    try:
        return "State:\tZ" not in Path(f"/proc/{int(pid_file.read_text())}/status").read_text()  # a zombie is dead
    except (FileNotFoundError, ProcessLookupError, ValueError):
        return False


def _weights(run: Path) -> dict[str, torch.Tensor]:
    state = torch.load(run / "last.pt", map_location="cpu", weights_only=True)
    assert state["world_size"] == 2 and state["step"] == 6 and state["epoch"] == 2, (state["step"], state["epoch"])
    return state["model"]


def _assert_equal(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert a.keys() == b.keys()
    for key, value in a.items():
        assert torch.equal(value, b[key]), key


def _steps(run: Path) -> list[int]:
    return [json.loads(x)["step"] for x in (run / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def straight(tmp_path_factory) -> dict[str, torch.Tensor]:
    """The uninterrupted run: one launcher, 2 gloo processes (12 frames, batch 2 a rank: 3 steps an epoch)."""
    run = tmp_path_factory.mktemp("straight") / "run"
    proc = _launch(_two_ranks(run), _env())
    assert proc.returncode == 0, proc.stdout[-3000:]
    return _weights(run)


@pytest.mark.slow  # ~3 s
def test_resume_auto_starts_continues_and_refuses_another_experiment(tmp_path, capsys):
    import train_fakes

    run = tmp_path / "run"
    cmd = [
        "train",
        "--config",
        PRESET,
        "--out",
        str(run),
        "--resume",
        "auto",
        "--plugin",
        "train_fakes",
        "--no-progress",
    ]
    with train_fakes.crash_after(9), pytest.raises(RuntimeError, match="simulated crash"):
        cli.main(cmd)  # a new run (the folder holds none), cut after its checkpoint of step 4
    assert torch.load(run / "last.pt", weights_only=True)["step"] == 4
    assert cli.main(cmd) == 0  # the same command continues it
    assert _steps(run) == list(range(1, 13))
    straight = tmp_path / "straight"
    train(load_preset(PRESET), straight, plugins=("train_fakes",))
    _assert_equal(
        torch.load(run / "last.pt", weights_only=True)["model"],
        torch.load(straight / "last.pt", weights_only=True)["model"],
    )
    mtime = (run / "last.pt").stat().st_mtime_ns
    assert cli.main([*cmd, "--dist-timeout", "99"]) == 0  # finished already; what resume may change may differ
    assert (run / "last.pt").stat().st_mtime_ns == mtime
    capsys.readouterr()
    assert cli.main([*cmd, "--set", "train.lr=0.5"]) == 2  # another experiment in that folder
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "train.lr=0.01 there, 0.5 on this command line" in err[0], err
    assert cli.main(["train", "--config", PRESET, "--resume", "auto", "--plugin", "train_fakes"]) == 2  # no --out
    assert "--out" in capsys.readouterr().err
    assert cli.main([*cmd, "--overwrite"]) == 2


@pytest.mark.slow  # ~1 s
def test_resume_auto_restarts_a_run_killed_before_its_first_checkpoint(tmp_path):
    import train_fakes

    run = tmp_path / "run"
    cfg = apply_overrides(load_preset(PRESET), ["train.ckpt_every=0"])
    with train_fakes.crash_after(3), pytest.raises(RuntimeError, match="simulated crash"):
        train(cfg, run, plugins=("train_fakes",))
    assert (run / "config.json").exists() and not (run / "last.pt").exists()
    from klane.train import train_or_resume

    train_or_resume(cfg, run, plugins=("train_fakes",))
    assert _steps(run) == list(range(1, 13))
    assert (run / "metrics.jsonl.1.bak").exists()  # the killed start's log, kept


@pytest.mark.slow  # ~25 s: two torchrun jobs of 2 gloo ranks, one restarted by its agent
def test_torchrun_restarts_a_killed_rank_and_the_job_ends_with_the_uninterrupted_weights(tmp_path, straight):
    run = tmp_path / "run"
    marker = tmp_path / "killed"
    # rank 1 SIGKILLs itself serving its 8th item: step 4 of 6 (epoch 1) was checkpointed, step 5 is under way
    proc = _launch(_two_ranks(run, "--max-restarts", "1"), _env(TRAIN_FAKES_KILL=f"1:8:{marker}:rank"))
    assert proc.returncode == 0, proc.stdout[-3000:]
    assert marker.exists(), "rank 1 was never killed"
    assert "continuing" in proc.stdout and "TORCHELASTIC_RESTART_COUNT=1" in proc.stdout, proc.stdout[-3000:]
    _assert_equal(_weights(run), straight)
    assert _steps(run) == list(range(1, 7))


@pytest.mark.slow  # ~25 s: a job SIGKILLed whole, then the same command again
def test_a_requeued_job_reruns_the_same_command_and_ends_with_the_uninterrupted_weights(tmp_path, straight):
    run = tmp_path / "run"
    marker = tmp_path / "killed"
    cmd = _two_ranks(run)
    first = _launch(cmd, _env(TRAIN_FAKES_KILL=f"0:8:{marker}:job"))  # rank 0 kills the launcher and both ranks
    assert first.returncode == -signal.SIGKILL and marker.exists(), first.stdout[-3000:]
    deadline = time.monotonic() + 20  # SIGKILL is delivered at once; reaping the orphans may take a moment
    while any(_alive(p) for p in tmp_path.glob("killed.pid*")):
        assert time.monotonic() < deadline, "a rank outlived its job"
        time.sleep(0.1)
    # the step-4 checkpoint was written in the background while step 5 ran: complete, or still a temp file
    assert torch.load(run / "last.pt", weights_only=True)["step"] in (3, 4)
    again = _launch(cmd, _env(SLURM_RESTART_COUNT="1"))  # what sbatch --requeue runs
    assert again.returncode == 0, again.stdout[-3000:]
    assert "SLURM_RESTART_COUNT=1" in again.stdout
    _assert_equal(_weights(run), straight)


@pytest.mark.slow  # ~15 s: two launchers at once
def test_two_nodes_train_the_weights_of_one_node_with_two_processes(tmp_path, straight):
    run = tmp_path / "run"
    port = _free_port()
    cmd = _torchrun(
        "--nnodes",
        "2",
        "--nproc-per-node",
        "1",
        "--rdzv-backend",
        "c10d",
        "--rdzv-endpoint",
        f"127.0.0.1:{port}",
        "--rdzv-id",
        "klane-test",
        *TRAIN,
        "--out",
        str(run),
    )
    nodes = [
        subprocess.Popen(
            cmd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
        )
        for _ in range(2)
    ]
    try:
        outs = [node.communicate(timeout=240)[0] for node in nodes]
    finally:
        for node in nodes:
            if node.poll() is None:
                _kill_job(node)
    assert [node.returncode for node in nodes] == [0, 0], "\n".join(o[-2000:] for o in outs)
    _assert_equal(_weights(run), straight)
