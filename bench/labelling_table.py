"""The labelling bench over several drives: each drive's row and the figures pooled over all of them, from the
files `bench/bench_labelling.py --json` writes (one a drive).

    for s in 226 237 248; do
      python bench/bench_labelling.py --frames 6 --seed $s --ways scratch,propagated --labeller sighted \\
        --views accum --json drives/$s.json
    done
    python bench/labelling_table.py drives/*.json
    python bench/labelling_table.py drives/*.json --markdown     # the rows of docs/labelling.md's table

Per drive and way of working: the median actions a frame (for a propagated way, over the frames after the
first, which has nothing to start from: the goal counts those), the saved labels' conf F1 against the truth near
(x <= 20 m) and far over all its frames, and whether the goal is met (conf F1 >= 0.9 near and far, and for a
propagated way a median of <= 5 actions a propagated frame). Pooled: the cells of every frame of every drive
counted together, the median actions over every drive's frames, and on how many drives the goal is met.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_labelling import NEAR_X_M, RANGES, f1_of

GOAL_F1 = 0.9
GOAL_ACTIONS = 5.0


class TableError(ValueError):
    pass


def load(path: Path) -> dict:
    """One drive's figures, checked: the file bench_labelling.py --json wrote, with its range figures."""
    try:
        figures = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise TableError(f"{path}: expected the JSON file bench/bench_labelling.py --json writes ({e})") from None
    ways = figures.get("results") if isinstance(figures, dict) else None
    ranges = figures.get("range_counts") if isinstance(figures, dict) else None
    if not isinstance(ways, dict) or not isinstance(ranges, dict) or set(ways) != set(ranges):
        raise TableError(f"{path}: expected 'results' and 'range_counts' per way (bench_labelling.py --json)")
    for way, rows in ways.items():
        if not rows or len(rows) != len(ranges[way]) or any("actions" not in r for r in rows):
            raise TableError(f"{path}: way {way!r}: expected one result with 'actions' per frame of its range figures")
    figures.setdefault("seed", path.stem)  # files written before 0.5.4 do not name their seed
    return figures


def counted_actions(way: str, rows: list[dict]) -> list[int]:
    """The actions the goal counts: a propagated way's frames after the first, every frame of any other way."""
    acts = [int(r["actions"]) for r in rows]
    return acts[1:] if way.startswith("propagated") and len(acts) > 1 else acts


def drive_row(figures: dict, way: str) -> dict:
    rows, per = figures["results"][way], figures["range_counts"][way]
    near, far = (f1_of([c[name] for c in per]) for name in RANGES)
    counted = counted_actions(way, rows)
    actions = statistics.median(counted)
    met = near >= GOAL_F1 and far >= GOAL_F1 and (not way.startswith("propagated") or actions <= GOAL_ACTIONS)
    return {
        "seed": figures["seed"],
        "all": statistics.median(r["actions"] for r in rows),
        "actions": actions,
        "near": near,
        "far": far,
        "met": met,
        "counted": counted,
        "per": per,
    }


def table(drives: list[dict]) -> dict[str, list[dict]]:
    """way -> the rows of the drives that ran it, in the order given."""
    out: dict[str, list[dict]] = {}
    for figures in drives:
        for way in figures["results"]:
            out.setdefault(way, []).append(drive_row(figures, way))
    return out


def pooled(rows: list[dict]) -> dict:
    per = [c for r in rows for c in r["per"]]
    near, far = (f1_of([c[name] for c in per]) for name in RANGES)
    actions = statistics.median(a for r in rows for a in r["counted"])
    return {"near": near, "far": far, "actions": actions, "met": sum(r["met"] for r in rows), "drives": len(rows)}


def print_text(ways: dict[str, list[dict]]) -> None:
    print(f"conf F1 against the simulator's truth (one-cell tolerance), near x <= {NEAR_X_M:g} m / far; actions: the")
    print(
        "median a frame (a propagated way: over the frames after the first); goal: F1 >= 0.9 near and far"
        f" (a propagated way: at <= {GOAL_ACTIONS:g} actions)"
    )
    for way, rows in ways.items():
        print(f"\n{way}")
        print(f"{'seed':>8s} {'actions':>8s} {'near':>7s} {'far':>7s}  goal")
        for r in rows:
            print(
                f"{r['seed']!s:>8s} {r['actions']:8.1f} {r['near']:7.3f} {r['far']:7.3f}  {'met' if r['met'] else 'no'}"
            )
        p = pooled(rows)
        print(
            f"{'pooled':>8s} {p['actions']:8.1f} {p['near']:7.3f} {p['far']:7.3f}  met on {p['met']} of {p['drives']}"
        )


def print_markdown(ways: dict[str, list[dict]]) -> None:
    names = list(ways)
    head = ["seed"] + [f"{w}: {c}" for w in names for c in ("actions a frame", "conf F1 near / far")] + ["goal"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    seeds = list(dict.fromkeys(r["seed"] for rows in ways.values() for r in rows))
    drives_met = 0
    for seed in seeds:
        cells, met = [str(seed)], []
        for w in names:
            r = next((r for r in ways[w] if r["seed"] == seed), None)
            if r is None:
                cells += ["", ""]
                continue
            f1 = " / ".join(f"**{v:.3f}**" if v >= GOAL_F1 else f"{v:.3f}" for v in (r["near"], r["far"]))
            acts = f"{r['all']:g} ({r['actions']:g})" if w.startswith("propagated") else f"{r['actions']:g}"
            cells += [acts, f1]
            if w.startswith("propagated"):
                met.append(r["met"])
        cells.append(("met" if all(met) else "no") if met else "")
        drives_met += bool(met) and all(met)
        print("| " + " | ".join(cells) + " |")
    cells = ["pooled"]
    for w in names:
        p = pooled(ways[w])
        cells += [f"{p['actions']:g}", f"{p['near']:.3f} / {p['far']:.3f}"]
    props = any(w.startswith("propagated") for w in names)  # the goal column: met by every propagated way
    cells.append(f"{drives_met} of {len(seeds)}" if props else "")
    print("| " + " | ".join(cells) + " |")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="+", type=Path, help="one bench_labelling.py --json file a drive")
    parser.add_argument("--markdown", action="store_true", help="print the table as Markdown rows")
    args = parser.parse_args(argv)
    try:
        drives = [load(p) for p in args.files]
    except TableError as e:
        print(f"labelling_table: {e}", file=sys.stderr)
        return 2
    ways = table(drives)
    (print_markdown if args.markdown else print_text)(ways)
    return 0


if __name__ == "__main__":
    sys.exit(main())
