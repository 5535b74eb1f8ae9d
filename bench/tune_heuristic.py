"""Grid search of the heuristic's parameters on K-Lane-Sim train frames (how the HeuristicParams defaults were set).

    klane synth /tmp/tune --frames 60 --seed 7 --preset klane --pcd-format binary --no-camera
    python bench/tune_heuristic.py --data-root /tmp/tune --split train

Two stages: a coarse grid over the parameters that matter most (threshold, x_scale, eps, min_length), then a
second grid around the stage-1 winner (z band top, merge distance, min_points, max_rms, fit order). Prints the best
combinations by mean conf F1 (with offset) and writes them as JSON with --json.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

STAGE1 = {
    "threshold": [10.0, 15.0, 20.0, 25.0],
    "x_scale": [0.01, 0.02, 0.03],
    "eps_m": [0.3, 0.5, 0.8],
    "min_length_m": [2.0, 4.0, 8.0],
}
STAGE2 = {
    "z_max_m": [-1.2, -1.35, -1.45],
    "merge_lateral_m": [0.0, 0.5, 1.0],
    "min_points": [6, 15],
    "max_rms_m": [None, 0.3],
    "fit_order": [1, 2],
}


def load_samples(root: str, split: str, limit: int | None):
    from klane.io import DatasetIndex, read_label, read_pcd

    frames = [r for r in DatasetIndex(root).split(split) if r.has("pc") and r.has("label")][:limit]
    if not frames:
        raise SystemExit(f"{root}: no {split} frames with a point cloud and a label")
    return [(read_pcd(r.paths["pc"]), read_label(r.paths["label"])) for r in frames]


def main() -> None:
    from klane.heuristic import HeuristicParams, grid_search

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data-root", required=True)
    ap.add_argument("--split", default="train")
    ap.add_argument("--frames", type=int, default=None, help="use at most this many frames")
    ap.add_argument("--json", help="write the ranked results here")
    ap.add_argument("--top", type=int, default=8)
    args = ap.parse_args()

    samples = load_samples(args.data_root, args.split, args.frames)
    print(f"{len(samples)} {args.split} frames from {args.data_root}")
    default_f1 = grid_search(samples, {"threshold": [HeuristicParams().threshold]})[0][1]
    print(f"current defaults: conf F1 {100 * default_f1:.2f}")
    start = time.perf_counter()
    stage1 = grid_search(samples, STAGE1, progress=True)
    best1 = {k: stage1[0][0][k] for k in STAGE1}
    stage2 = grid_search(samples, STAGE2, base=best1, progress=True)
    elapsed = time.perf_counter() - start
    for name, results in (("stage 1", stage1), ("stage 2", stage2)):
        print(f"\n{name}: best {args.top} of {len(results)}")
        for params, f1 in results[: args.top]:
            print(f"  {100 * f1:6.2f}  {params}")
    print(f"\nwinner: conf F1 {100 * stage2[0][1]:.2f} with {stage2[0][0]} ({elapsed:.0f} s)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"frames": len(samples), "stage1": stage1, "stage2": stage2}, f, indent=1, default=str)


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
