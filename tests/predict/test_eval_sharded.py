"""klane eval under torchrun: the frames sharded over 2 gloo ranks give one prediction set, one table.md and one
metrics.json, those of a single process (FPS aside); a job SIGKILLed mid-way leaves --out as it was and the same
command, rerun, gives the same result."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "train"))
import train_fakes

from klane.cli import main
from klane.io.prediction import read_prediction
from klane.models import build, save_checkpoint

REPO = Path(__file__).resolve().parents[2]
TINY = {
    "encoder": {"out_channels": 4},
    "head": {"hidden": 8},
    "backbone": {"hidden_dim": 64, "heads": 2, "dim_head": 8, "mlp_dim": 32, "c_out": 8},
}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _eval_cmd(root: Path, ckpt: Path, out: Path) -> list[str]:
    return [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nnodes",
        "1",
        "--nproc-per-node",
        "2",
        "--rdzv-backend",
        "c10d",
        "--rdzv-endpoint",
        f"127.0.0.1:{_free_port()}",
        "-m",
        "klane",
        "eval",
        "--ckpt",
        str(ckpt),
        "--data-root",
        str(root),
        "--out",
        str(out),
        "--device",
        "cpu",
    ]


def _job_pids(out: Path) -> list[int]:
    """The live processes whose command line names ``out``: this test's launcher and its ranks."""
    pids = []
    for proc in Path("/proc").glob("[0-9]*"):
        try:
            if (
                str(out) in (proc / "cmdline").read_bytes().decode(errors="replace")
                and "State:\tZ" not in (proc / "status").read_text()
            ):
                pids.append(int(proc.name))
        except (OSError, ValueError):
            continue
    return pids


def _results(out: Path) -> tuple[dict, str, dict[str, dict[str, np.ndarray]]]:
    metrics = json.loads((out / "metrics.json").read_text())
    metrics.pop("fps")
    preds = {p.name: read_prediction(p) for p in sorted((out / "predictions").iterdir())}
    table = [line.rsplit("|", 2)[0] for line in (out / "table.md").read_text().splitlines()]  # FPS column aside
    return metrics, table, preds


def _assert_same(a, b) -> None:
    assert a[0] == b[0]  # every score, every condition group, every frame
    assert a[1] == b[1]
    assert a[2].keys() == b[2].keys()
    for name, arrays in a[2].items():
        for key, value in arrays.items():
            assert np.array_equal(value, b[2][name][key]), (name, key)


@pytest.mark.slow  # ~40 s: three torchrun jobs of 2 ranks
def test_sharded_eval_equals_one_process_and_a_killed_job_reruns(tmp_path):
    root = train_fakes.make_tree(tmp_path / "kl", n_train=1, n_test=7)  # 7: an uneven split over 2 ranks
    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "tiny.pt", build("pillars-gfc-t3", **TINY), epoch=1)
    assert (
        main(["eval", "--ckpt", str(ckpt), "--data-root", str(root), "--out", str(tmp_path / "one"), "--device", "cpu"])
        == 0
    )
    one = _results(tmp_path / "one")
    assert len(one[2]) == 7 and len({p["conf"].tobytes() for p in one[2].values()}) == 7
    env = dict(os.environ, PYTHONPATH=str(REPO / "src"), OMP_NUM_THREADS="1")
    sharded = tmp_path / "sharded"
    proc = subprocess.run(
        _eval_cmd(root, ckpt, sharded), env=env, capture_output=True, text=True, timeout=240, check=False
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    assert "7 frames on 2 ranks" in proc.stdout
    _assert_same(_results(sharded), one)
    # SIGKILL the whole job once a prediction is staged: --out stays as it was; the same command finishes it
    killed = tmp_path / "killed"
    job = subprocess.Popen(
        _eval_cmd(root, ckpt, killed),
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 180
        while not list(killed.glob(".klane-eval-new/predictions/*.npz")):
            assert job.poll() is None, "the job ended before it could be killed"
            assert time.monotonic() < deadline, "no prediction staged in 180 s"
            time.sleep(0.02)
        for pid in _job_pids(killed):  # torchrun starts each rank in a session of its own: kill them by id
            os.kill(pid, signal.SIGKILL)
        os.killpg(job.pid, signal.SIGKILL)
        job.wait(timeout=30)
    finally:
        if job.poll() is None:
            os.killpg(job.pid, signal.SIGKILL)
            job.wait(timeout=30)
    deadline = time.monotonic() + 20
    while _job_pids(killed):
        assert time.monotonic() < deadline, "a rank outlived its job"
        time.sleep(0.1)
    assert not (killed / "metrics.json").exists()
    proc = subprocess.run(
        _eval_cmd(root, ckpt, killed), env=env, capture_output=True, text=True, timeout=240, check=False
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    _assert_same(_results(killed), one)
    assert not (killed / ".klane-eval-new").exists()
    # a bad checkpoint: every rank stops with one line naming it (exit 2), no rank waits for another
    bad = tmp_path / "notes.pt"
    bad.write_text("my notes, not weights\n")
    proc = subprocess.run(
        _eval_cmd(root, bad, tmp_path / "bad"), env=env, capture_output=True, text=True, timeout=240, check=False
    )
    lines = [x for x in (proc.stdout + proc.stderr).splitlines() if x.startswith("klane eval: ")]
    assert proc.returncode != 0 and len(lines) == 2 and all(str(bad) in x for x in lines), proc.stderr[-3000:]
    assert "exitcode: 2" in proc.stderr and not (tmp_path / "bad" / "metrics.json").exists()
