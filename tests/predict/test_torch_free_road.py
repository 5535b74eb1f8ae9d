"""The heuristic's road needs no network: `klane heuristic`, `klane eval --model heuristic` and the app started with
the heuristic never import torch, nor do their worker processes (which fork from the command's process). Each runs
in a fresh interpreter so the answer does not depend on which tests ran before."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

# Run the code, then fail with 3 if torch (or any torch layer of klane) was imported here or in a worker.
CHECK = """
import sys
{body}
heavy = sorted(m for m in sys.modules if m == "torch" or m.split(".")[0] == "torch" or m.startswith(
    ("klane.inference", "klane.train", "klane.data", "klane.models", "klane.predict.network")))
if heavy:
    print("imported:", heavy[:8])
    sys.exit(3)
"""


def run_fresh(body: str) -> subprocess.CompletedProcess:
    code = CHECK.format(body=textwrap.dedent(body))
    return subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, timeout=120)


@pytest.mark.slow  # ~2 s: a fresh interpreter and two worker processes
def test_klane_heuristic_with_workers_never_imports_torch(sim_tree, tmp_path):
    out = tmp_path / "pred"
    proc = run_fresh(f"""
        from klane.cli import main
        rc = main(["heuristic", "--data-root", {str(sim_tree)!r}, "--out", {str(out)!r}, "--workers", "2"])
        assert rc == 0, rc
    """)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert len(list(out.glob("*.npz"))) == 3  # the tree's test split


@pytest.mark.slow  # ~2 s
def test_heuristic_workers_hold_no_torch(sim_tree, tmp_path):
    """The worker processes themselves: a detector whose detect records the worker's sys.modules."""
    proc = run_fresh(f"""
        import json, os
        from klane.heuristic import HeuristicDetector
        from klane.io import DatasetIndex
        from klane.predict.predictor import HeuristicPredictor
        from klane.predict.split import run_split

        class Probe(HeuristicDetector):
            def detect(self, points):
                path = os.path.join({str(tmp_path)!r}, f"worker-{{os.getpid()}}.json")
                with open(path, "w") as f:
                    json.dump(sorted(m for m in sys.modules if m.split(".")[0] == "torch"), f)
                return super().detect(points)

        open(os.path.join({str(tmp_path)!r}, "parent"), "w").write(str(os.getpid()))
        run = run_split(HeuristicPredictor(Probe()), DatasetIndex({str(sim_tree)!r}), "test", score=True, workers=2)
        assert len(run.predicted) > 0 and run.result is not None
    """)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    import json

    parent = (tmp_path / "parent").read_text()
    seen = {p.stem.split("-")[1]: json.loads(p.read_text()) for p in tmp_path.glob("worker-*.json")}
    assert seen and parent not in seen  # the frames were predicted in worker processes ...
    assert all(modules == [] for modules in seen.values()), seen  # ... and none of them held torch


@pytest.mark.slow  # ~2 s
def test_klane_eval_with_the_heuristic_never_imports_torch(sim_tree, tmp_path):
    out = tmp_path / "ev"
    proc = run_fresh(f"""
        from klane.cli import main
        rc = main(["eval", "--model", "heuristic", "--data-root", {str(sim_tree)!r}, "--out", {str(out)!r}])
        assert rc == 0, rc
    """)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert (out / "metrics.json").is_file()


@pytest.mark.slow  # ~3 s: the app's stack in a fresh interpreter
def test_klane_app_with_the_heuristic_predicts_without_torch(sim_tree):
    """`klane app --model heuristic` as the command starts it; instead of listening, the served app is asked for a
    prediction of the first frame."""
    proc = run_fresh(f"""
        import contextlib

        from fastapi.testclient import TestClient
        import klane.app.server
        from klane.cli import main

        answers = []

        def serve(app, host, port, sock=None):
            client = TestClient(app, base_url="http://127.0.0.1")
            ts = client.get("/api/frames").json()["frames"][0]["ts"]
            answers.append(client.get(f"/api/frames/{{ts}}/prediction"))

        klane.app.server.serve = serve
        klane.app.server.bind = lambda host, port: contextlib.nullcontext()  # no real port
        assert main(["app", "--data-root", {str(sim_tree)!r}, "--model", "heuristic"]) == 0
        assert answers and answers[0].status_code == 200, answers[0].text
        body = answers[0].json()
        assert body["model"] == "heuristic" and len(body["cls"]) == 144 * 144
    """)
    assert proc.returncode == 0, proc.stdout + proc.stderr
