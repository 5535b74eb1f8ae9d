"""bench/bench_proposals.py runs as docs/labelling.md writes it and prices the app's proposals."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _module():
    spec = importlib.util.spec_from_file_location("bench_proposals", ROOT / "bench" / "bench_proposals.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _run(*args: str, tmp_path: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    cmd = [sys.executable, "bench/bench_proposals.py", *args]
    return subprocess.run(cmd, check=False, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)


def test_bad_seeds_are_a_usage_error(monkeypatch, capsys):
    bench = _module()
    monkeypatch.setattr(sys, "argv", ["bench_proposals.py", "--seeds", "7,x"])
    with pytest.raises(SystemExit) as exc:
        bench.main()
    assert exc.value.code == 2 and "--seeds 7,x: expected comma-separated integers" in capsys.readouterr().err


@pytest.mark.slow  # a few seconds: the zoo's look-up imports torch
def test_a_bad_ckpt_is_a_usage_error(tmp_path):
    bad = _run("--ckpt", "no-such-model", tmp_path=tmp_path)
    assert bad.returncode == 2 and "--ckpt no-such-model: checkpoint not found" in bad.stderr


@pytest.mark.slow  # ~30 s: synthesises a 2-frame sequence and runs the shipped network on it
def test_the_bench_runs_as_the_docs_write_it(tmp_path):
    out = tmp_path / "figures.json"
    run = _run("--seeds", "7", "--frames", "2", "--json", str(out), tmp_path=tmp_path)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "fitted + paint" in run.stdout and "frames at <= 5" in run.stdout
    rows = json.loads(out.read_text())["7"]
    assert len(rows) == 2
    for row in rows:  # the fitted proposals save actions on this drive; the network's raw cells save none
        assert row["fitted + paint"] < row["scratch"] and row["fitted + paint"] <= row["cells"]
