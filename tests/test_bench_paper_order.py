"""bench/bench_paper_order.py run as its docstring writes it: both networks trained the same short way on one tree and
scored, beside the heuristic and the label-only baselines, on another tree's test split (unseen drives), with the
frames each column counts printed under the table."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow  # trains two tiny networks for one epoch each in a subprocess
def test_rows_are_scored_on_the_unseen_tree_with_its_frame_counts(sim_tree, tmp_path):
    from klane.io import DatasetIndex
    from klane.sim import generate

    generate(tmp_path / "unseen", frames=8, seed=5, preset="small", pcd_format="binary", camera=False)
    os.symlink(sim_tree, tmp_path / "KLane")
    env = {**os.environ, "PYTHONPATH": str(REPO / "src"), "OMP_NUM_THREADS": "1"}
    argv = [sys.executable, str(REPO / "bench/bench_paper_order.py"), "--data-root", "KLane", "--test-root", "unseen"]
    argv += ["--out", "po", "--epochs", "1", "--threads", "1"]
    done = subprocess.run(argv, cwd=tmp_path, env=env, text=True, capture_output=True, timeout=900, check=False)
    assert done.returncode == 0, done.stderr[-3000:]

    unseen_test = DatasetIndex(tmp_path / "unseen").split("test")
    own_test = DatasetIndex(sim_tree).split("test")
    assert len(unseen_test) != len(own_test)  # else the count below could not tell the trees apart
    assert f"frames per column (unseen, test split): Total {len(unseen_test)}," in done.stdout
    summary = json.loads((tmp_path / "po/paper_order.json").read_text())
    rows = summary["rows"]
    assert {"heuristic", "RNF (proj14-rnf-s13, demo-sized)", "GFC (proj14-gfc-t1, demo)"} <= set(rows)
    # every row was scored on the unseen tree: the heuristic's predictions name its frames only
    predicted = {p.stem for p in (tmp_path / "po/pred-heuristic").rglob("*") if p.is_file() and p.suffix != ".json"}
    assert predicted and predicted <= {r.ts for r in unseen_test} | {"metrics", "report"}
