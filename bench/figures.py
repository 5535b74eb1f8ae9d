"""Figures the docs quote, written by the benches that measure them into docs/figures.json.

    python bench/figures.py quickstart                 # the README quick start's tree: synthesise it, measure it
    python bench/figures.py demo klane-demo            # a finished `klane demo` folder: its totals and heuristic
    python bench/figures.py lanes [--runs 5]           # the lane figures' cost and the heuristic's lanes (bench tree)
    python bench/figures.py zoo                        # every shipped network's lanes on the same bench tree
    python bench/figures.py show                       # print docs/figures.json

A quoted figure in README.md or docs/*.md carries a marker right after it, ``216.5<!-- fig:quickstart_tree_mb -->``
(invisible when rendered); tests/test_figures.py checks that every marked number is the text figures.json holds,
so a figure is changed by re-running its bench, not by typing. Each entry records the text, the value and where
it came from (the command, or for a figure measured elsewhere, who measured it).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

FIGURES = Path(__file__).resolve().parents[1] / "docs" / "figures.json"


def load() -> dict:
    return json.loads(FIGURES.read_text(encoding="utf-8")) if FIGURES.exists() else {}


def record(figures: dict[str, tuple[str, float]], source: str) -> None:
    """Set each name to (its quoted text, its value), with ``source``; the file is rewritten atomically."""
    from klane.atomic import atomic_write_text

    data = load()
    for name, (text, value) in figures.items():
        data[name] = {"text": text, "value": value, "source": source}
        print(f"{name} = {text}   ({source})")
    atomic_write_text(FIGURES, json.dumps(dict(sorted(data.items())), indent=2) + "\n")


def tree_bytes(root: Path) -> int:
    """Apparent size of a folder as ``du -sb`` counts it: every file's and folder's st_size."""
    total = root.stat().st_size
    for folder, dirs, files in os.walk(root):
        total += sum(os.lstat(os.path.join(folder, n)).st_size for n in (*dirs, *files))
    return total


def quickstart() -> None:
    with tempfile.TemporaryDirectory() as work:
        cmd = [sys.executable, "-m", "klane", "synth", "KLane", "--frames", "8", "--seed", "0"]
        subprocess.run(cmd, cwd=work, check=True, stdout=subprocess.DEVNULL)
        mb = tree_bytes(Path(work) / "KLane") / 1e6
    record(
        {"quickstart_tree_mb": (f"{mb:.1f}", round(mb, 3))},
        "python bench/figures.py quickstart (klane synth KLane --frames 8 --seed 0; du -sb / 1e6)",
    )


def demo(folder: Path) -> None:
    metrics = json.loads((folder / "metrics.json").read_text())
    total = metrics["total"]
    figures = {
        "demo_conf_f1": (f"{total['conf']:.1f}", total["conf"]),
        "demo_cls_f1": (f"{total['cls']:.1f}", total["cls"]),
    }
    lanes = (metrics.get("lanes") or {}).get("total", {})  # the demo network's lanes in metres on its test split
    for key in ("f1", "precision", "recall", "id_accuracy", "chamfer_ap"):
        if key in lanes:
            figures[f"demo_lane_{key}"] = (f"{lanes[key]:.1f}", lanes[key])
    for key in ("lateral_near_m", "lateral_far_m"):
        if key in lanes:
            figures[f"demo_{key}"] = (f"{lanes[key]:.2f}", lanes[key])
    record(figures, f"python bench/figures.py demo {folder} (klane demo's metrics.json)")


LANES_TREE = ["synth", "KLane", "--frames", "40", "--seed", "0", "--no-camera"]


def lanes(runs: int) -> None:
    """bench/bench_lane_metrics.py ``runs`` times on the bench tree (klane synth ... --no-camera, klane heuristic):
    the median of the runs' figures (a shared machine's load moves them), and the heuristic's lane figures."""
    import statistics

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_lane_metrics import measure

    with tempfile.TemporaryDirectory() as work:
        for cmd in (LANES_TREE, ["heuristic", "--data-root", "KLane", "--out", "pred-heuristic"]):
            subprocess.run([sys.executable, "-m", "klane", *cmd], cwd=work, check=True, capture_output=True)
        ms = [measure(f"{work}/KLane", f"{work}/pred-heuristic", repeat=7) for _ in range(runs)]
    med = {k: statistics.median(m[k] for m in ms) for k in ("plain_ms", "both_ms", "median_ratio")}
    t = ms[0]["lanes"]  # the same predictions every run: the same figures
    figures = {
        "lane_cost_ratio": (f"{med['median_ratio']:.2f}", round(med["median_ratio"], 3)),
        "lane_eval_ms": (f"{med['both_ms']:.2f}", round(med["both_ms"], 3)),
        "cell_eval_ms": (f"{med['plain_ms']:.2f}", round(med["plain_ms"], 3)),
        "heuristic_lane_f1": (f"{t['f1']:.1f}", t["f1"]),
        "heuristic_lane_precision": (f"{t['precision']:.1f}", t["precision"]),
        "heuristic_lane_recall": (f"{t['recall']:.1f}", t["recall"]),
        "heuristic_lateral_near_m": (f"{t['lateral_near_m']:.2f}", t["lateral_near_m"]),
        "heuristic_lateral_far_m": (f"{t['lateral_far_m']:.2f}", t["lateral_far_m"]),
    }
    ratios = ", ".join(f"{m['median_ratio']:.2f}" for m in ms)
    record(
        figures,
        f"python bench/figures.py lanes --runs {runs} (klane {' '.join(LANES_TREE)}; klane heuristic; "
        f"bench/bench_lane_metrics.py --repeat 7 each run, CPU ms per frame and the median of its rounds' ratios, "
        f"then the median over the runs: {ratios})",
    )


def zoo() -> None:
    """The lane figures of every network of klane's model zoo (``klane eval --ckpt NAME``) on the frames ``lanes``
    scores the heuristic on: ``<name>_lane_f1``, ``<name>_lateral_near_m``, ... with the name's hyphens as
    underscores."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_lane_metrics import measure

    from klane.models.zoo import zoo_names

    figures = {}
    with tempfile.TemporaryDirectory() as work:
        subprocess.run([sys.executable, "-m", "klane", *LANES_TREE], cwd=work, check=True, capture_output=True)
        for name in zoo_names():
            cmd = ["eval", "--ckpt", name, "--data-root", "KLane", "--out", f"eval-{name}", "--device", "cpu"]
            subprocess.run([sys.executable, "-m", "klane", *cmd], cwd=work, check=True, capture_output=True)
            net = measure(f"{work}/KLane", f"{work}/eval-{name}/predictions", repeat=1)["lanes"]
            key = name.replace("-", "_")
            for m in ("f1", "precision", "recall"):
                figures[f"{key}_lane_{m}"] = (f"{net[m]:.1f}", net[m])
            for m in ("lateral_near_m", "lateral_far_m"):
                figures[f"{key}_{m.replace('_m', '')}_m"] = (f"{net[m]:.2f}", net[m])
    record(figures, f"python bench/figures.py zoo (klane {' '.join(LANES_TREE)}; klane eval --ckpt NAME per zoo model)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=("quickstart", "demo", "lanes", "zoo", "show"))
    parser.add_argument("folder", nargs="?", help="the demo's output folder (demo)")
    parser.add_argument("--runs", type=int, default=5, help="lanes: bench runs to take the median of")
    args = parser.parse_args()
    if args.what == "quickstart":
        quickstart()
    elif args.what == "lanes":
        lanes(args.runs)
    elif args.what == "zoo":
        zoo()
    elif args.what == "demo":
        if not args.folder:
            parser.error("demo needs the demo's output folder")
        demo(Path(args.folder))
    else:
        print(json.dumps(load(), indent=2))


if __name__ == "__main__":
    main()
