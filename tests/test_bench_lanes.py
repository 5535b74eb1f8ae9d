"""bench/bench_lane_metrics.py and ``bench/figures.py lanes`` run as the docs write them, and print / record the
figures ``klane evaluate`` gives (docs/timings.md#lane-figures)."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _run(argv: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO / "src"), "OMP_NUM_THREADS": "1"}
    return subprocess.run(argv, cwd=cwd, env=env, text=True, capture_output=True, timeout=600, check=False)


@pytest.mark.slow  # the heuristic and the bench in subprocesses
def test_the_bench_prints_the_ratio_and_the_figures_klane_evaluate_gives(sim_tree, tmp_path):
    os.symlink(sim_tree, tmp_path / "KLane")
    heuristic = _run(
        [sys.executable, "-m", "klane", "heuristic", "--data-root", "KLane", "--out", "pred-heuristic"], tmp_path
    )
    assert heuristic.returncode == 0, heuristic.stderr[-2000:]
    bench = [sys.executable, str(REPO / "bench/bench_lane_metrics.py"), "--data-root", "KLane"]
    proc = _run([*bench, "--pred-dir", "pred-heuristic", "--repeat", "2"], tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "| ratio (goal <= 2x) |" in proc.stdout and "median of 2 rounds" in proc.stdout
    scored = _run(
        [
            sys.executable,
            "-m",
            "klane",
            "evaluate",
            "--data-root",
            "KLane",
            "--pred-dir",
            "pred-heuristic",
            "--json",
            "r.json",
        ],
        tmp_path,
    )
    assert scored.returncode == 0, scored.stderr[-2000:]
    lanes = json.loads((tmp_path / "r.json").read_text())["lanes"]["total"]
    row = next(line for line in proc.stdout.splitlines() if line.startswith("| ") and " m |" in line)
    assert row.split(" | ")[1] == f"{lanes['f1']:.1f}" and row.split(" | ")[4] == f"{lanes['lateral_near_m']:.2f} m"


def _figures_module(tmp_path, monkeypatch):
    """bench/figures.py writing into tmp_path/figures.json, on a 6-frame bench tree."""
    spec = importlib.util.spec_from_file_location("bench_figures", REPO / "bench/figures.py")
    figures = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(figures)
    monkeypatch.setattr(figures, "FIGURES", tmp_path / "figures.json")
    monkeypatch.setattr(figures, "LANES_TREE", ["synth", "KLane", "--frames", "6", "--seed", "0", "--no-camera"])
    monkeypatch.setenv("PYTHONPATH", str(REPO / "src"))
    return figures


@pytest.mark.slow  # synthesises a tree
def test_figures_lanes_records_the_cost_and_the_heuristics_lane_figures(tmp_path, monkeypatch):
    figures = _figures_module(tmp_path, monkeypatch)
    figures.lanes(runs=1)
    data = json.loads((tmp_path / "figures.json").read_text())
    names = {"lane_cost_ratio", "lane_eval_ms", "cell_eval_ms", "heuristic_lane_f1", "heuristic_lateral_far_m"}
    assert names <= set(data)
    ratio = data["lane_cost_ratio"]
    # the text is the measured ratio to two places and the value to three, so they agree to half a hundredth
    # (1.755 stored can read "1.76": the measurement was 1.7551)
    assert ratio["value"] > 1 and "--frames 6" in ratio["source"]
    assert re.fullmatch(r"\d+\.\d\d", ratio["text"]) and abs(float(ratio["text"]) - ratio["value"]) <= 0.0051
    assert data["lane_eval_ms"]["value"] > data["cell_eval_ms"]["value"] > 0


@pytest.mark.slow  # synthesises a tree and runs every zoo network on it
def test_figures_zoo_records_every_shipped_networks_lane_figures(tmp_path, monkeypatch):
    from klane.models.zoo import zoo_names

    figures = _figures_module(tmp_path, monkeypatch)
    figures.zoo()
    data = json.loads((tmp_path / "figures.json").read_text())
    for name in zoo_names():  # each network's lanes on the same frames, in [0, 100]
        key = name.replace("-", "_")
        assert 0 <= data[f"{key}_lane_f1"]["value"] <= 100 and f"{key}_lateral_far_m" in data, key
        assert "--frames 6" in data[f"{key}_lane_f1"]["source"]
