"""Figures the docs quote, written by the benches that measure them into docs/figures.json.

    python bench/figures.py quickstart                 # the README quick start's tree: synthesise it, measure it
    python bench/figures.py demo klane-demo            # a finished `klane demo` folder: its totals and heuristic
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
    record(figures, f"python bench/figures.py demo {folder} (klane demo's metrics.json)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=("quickstart", "demo", "show"))
    parser.add_argument("folder", nargs="?", help="the demo's output folder (demo)")
    args = parser.parse_args()
    if args.what == "quickstart":
        quickstart()
    elif args.what == "demo":
        if not args.folder:
            parser.error("demo needs the demo's output folder")
        demo(Path(args.folder))
    else:
        print(json.dumps(load(), indent=2))


if __name__ == "__main__":
    main()
