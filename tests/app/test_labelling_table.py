"""bench/labelling_table.py: the labelling bench's figures per drive and pooled over drives, from the JSON files
bench/bench_labelling.py --json writes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _drive(seed, scratch_actions, prop_actions, near, far):
    """A bench_labelling.py --json file's figures: ``near`` / ``far`` are (tp, fp, fn) per frame."""
    counts = [{"near": list(n), "far": list(f)} for n, f in zip(near, far)]
    return {
        "results": {
            "scratch+acc": [{"actions": a, "seconds": 1.0} for a in scratch_actions],
            "propagated+acc": [{"actions": a, "seconds": 0.5} for a in prop_actions],
        },
        "range_counts": {"scratch+acc": counts, "propagated+acc": counts},
        "saved_f1": {},
        "labeller": "sighted",
        "seed": seed,
        "frames": len(prop_actions),
    }


def _run(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    cmd = [sys.executable, str(ROOT / "bench" / "labelling_table.py"), *args]
    return subprocess.run(cmd, check=False, cwd=cwd, env=env, capture_output=True, text=True, timeout=120)


def _rows(out: str, way: str) -> dict[str, list[str]]:
    block = out.split(f"\n{way}\n", 1)[1].split("\n\n", 1)[0]
    return {line.split()[0]: line.split()[1:] for line in block.splitlines()[1:]}


def test_each_drive_and_the_pool_as_the_docs_run_it(tmp_path):
    """Relative paths, as the docstring writes the command: a drive that meets the goal, one that misses it far
    out, pooled by counting every frame's cells together (not averaging the drives' F1); a propagated way's
    actions are counted over the frames after the first."""
    drives = tmp_path / "drives"
    drives.mkdir()
    # drive 226: near and far 0.95 (tp 95, fp 5, fn 5 over its three frames); propagated 40 (scratch), 4, 4
    near, far = [(40, 2, 2), (30, 1, 2), (25, 2, 1)], [(40, 2, 2), (30, 2, 1), (25, 1, 2)]
    good = _drive(226, [30, 20, 25], [40, 4, 4], near, far)
    # drive 248: near 1.0, far 0.5 (tp 10, fp 10, fn 10); propagated 40 (scratch), then 1
    bad = _drive(248, [10, 10], [40, 1], [(80, 0, 0), (20, 0, 0)], [(5, 5, 5), (5, 5, 5)])
    (drives / "a.json").write_text(json.dumps(good))
    (drives / "b.json").write_text(json.dumps(bad))
    run = _run(tmp_path, "drives/a.json", "drives/b.json")
    assert run.returncode == 0, run.stderr
    prop = _rows(run.stdout, "propagated+acc")
    assert prop["226"] == ["4.0", "0.950", "0.950", "met"]
    assert prop["248"] == ["1.0", "1.000", "0.500", "no"]
    # pooled: near tp 195 fp 5 fn 5 -> 0.975; far tp 105 fp 15 fn 15 -> 0.875; actions median of (4, 4, 1) = 4
    assert prop["pooled"] == ["4.0", "0.975", "0.875", "met", "on", "1", "of", "2"]
    scratch = _rows(run.stdout, "scratch+acc")
    assert scratch["226"][0] == "25.0" and scratch["pooled"][0] == "20.0"  # every frame counts: (30, 20, 25, 10, 10)


def test_markdown_rows_mark_the_figures_that_meet_the_goal(tmp_path):
    figures = _drive(7, [18, 19], [18, 3], [(99, 0, 1), (99, 1, 0)], [(90, 10, 10), (90, 10, 10)])
    (tmp_path / "7.json").write_text(json.dumps(figures))
    run = _run(tmp_path, "7.json", "--markdown")
    assert run.returncode == 0, run.stderr
    row = next(line for line in run.stdout.splitlines() if line.startswith("| 7 |"))
    assert row == "| 7 | 18.5 | **0.995** / **0.900** | 10.5 (3) | **0.995** / **0.900** | met |"
    assert run.stdout.splitlines()[-1].endswith("| 1 of 1 |")


def test_the_markdown_goal_needs_every_propagated_way(tmp_path):
    """A drive run on both views: the goal column and its pooled count agree, met only where both ways meet it."""
    figures = _drive(7, [18, 19], [18, 3], [(99, 0, 1), (99, 1, 0)], [(90, 10, 10), (90, 10, 10)])
    figures["results"]["propagated"] = [{"actions": a} for a in (18, 9)]  # 9 actions a propagated frame: no
    figures["range_counts"]["propagated"] = figures["range_counts"]["propagated+acc"]
    (tmp_path / "7.json").write_text(json.dumps(figures))
    run = _run(tmp_path, "7.json", "--markdown")
    assert run.returncode == 0, run.stderr
    lines = run.stdout.splitlines()
    assert lines[2].endswith("| no |") and lines[-1].endswith("| 0 of 1 |")


def test_a_file_without_the_figures_is_named_in_one_line(tmp_path):
    (tmp_path / "old.json").write_text(json.dumps({"results": {"scratch": [{"actions": 3}]}}))
    (tmp_path / "broken.json").write_text("{")
    for name, expected in (("old.json", "expected 'results' and 'range_counts'"), ("broken.json", "expected the JSON")):
        run = _run(tmp_path, name)
        assert run.returncode == 2 and run.stdout == ""
        assert run.stderr.count("\n") == 1 and run.stderr.startswith(f"labelling_table: {name}: {expected}")


def test_a_file_from_before_the_seed_was_written_is_named_by_its_stem(tmp_path):
    figures = _drive(0, [5], [5], [(1, 0, 0)], [(1, 0, 0)])
    del figures["seed"]
    (tmp_path / "seed99.json").write_text(json.dumps(figures))
    run = _run(tmp_path, "seed99.json")
    assert run.returncode == 0, run.stderr
    assert "seed99" in _rows(run.stdout, "scratch+acc")
