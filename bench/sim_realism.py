"""K-Lane-Sim lidar realism: the realism figures of docs/sim.md measured from a written tree, next to the real K-Lane targets.

Usage:
    python bench/sim_realism.py [--frames 100] [--seed 0] [--workers 1]     # synthesise a --preset klane tree
    python bench/sim_realism.py --tree PATH [--max-frames N]                # measure an existing (even real) tree

Prints the markdown table "figure | sim | real target" (klane.measure.realism counts every figure the same way on
sim and real trees: ground = the published "down" slice, near/away from the labelled cells, 7-30 m ahead).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tree", type=Path, default=None, help="measure this tree instead of synthesising one")
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--max-frames", type=int, default=None)
    args = ap.parse_args()

    from klane.measure.realism import format_table, measure_tree

    root = args.tree
    if root is None:
        from klane.sim import generate

        root = Path(tempfile.mkdtemp(prefix="sim_realism_")) / "tree"
        t0 = time.process_time()
        generate(root, args.frames, args.seed, "klane", workers=args.workers, camera=False)
        print(
            f"synthesised {args.frames} frames (--preset klane --no-camera --seed {args.seed}) in {root}; "
            f"main-process CPU {time.process_time() - t0:.1f} s"
        )
    print(format_table(measure_tree(root, args.max_frames)))
    if args.tree is None:
        print()
        print(_material_auc(args.seed, min(args.frames, 30)))


def _material_auc(seed: int, frames: int) -> str:
    """Paint-vs-asphalt AUC by material id (generator internals, only for the synthesised tree): the figure a
    "1.000 in every band" target counts, which a written tree cannot (dash gaps sit in the lane cells)."""
    import numpy as np

    from klane.measure.realism import BANDS_M, auc
    from klane.sim import SENSORS, build_world, plan_dataset, simulate_frame, world_rng
    from klane.sim import materials as M

    plans = plan_dataset(frames, seed, "klane")
    acc = {"intensity": ([], [], []), "reflectivity": ([], [], [])}
    for plan in plans:
        world = build_world(world_rng(seed, plan.spec.index), plan.spec)
        fr = simulate_frame(world, plan, 0, seed, SENSORS["os2-64"], camera=False, keep_scan=True)
        p, mat, ok = fr.scan.points, fr.scan.material, fr.scan.returned
        roi = ok & (np.abs(p["y"]) < 11.52) & (p["z"] >= -2.0) & (p["z"] <= -1.2)
        for name, (xs, vals, is_paint) in acc.items():
            sel = roi & ((mat == M.PAINT) | (mat == M.ASPHALT))
            xs.append(p["x"][sel])
            vals.append(p[name][sel].astype(float))
            is_paint.append(mat[sel] == M.PAINT)
    rows = []
    for name, (xs, vals, is_paint) in acc.items():
        x, v, pp = np.concatenate(xs), np.concatenate(vals), np.concatenate(is_paint)
        per = [auc(v[pp & (x >= a) & (x < b)], v[~pp & (x >= a) & (x < b)]) for a, b in BANDS_M]
        rows.append(
            f"| AUC paint vs asphalt by material, {name} (sim internals, frame 0 of each sequence) | "
            + " / ".join(f"{a:.3f}" for a in per)
            + " | clearly below 1 |"
        )
    return "\n".join(rows)


if __name__ == "__main__":
    main()
