"""Benchmark: the ego motion ``klane import-bag`` estimates from the clouds, against K-Lane-Sim's true poses.

A K-Lane-Sim tree (preset ``klane``: 15 sequences of K-Lane's urban/highway, day/night and traffic mix) is written
first (not timed); each sequence's clouds are fed in time order to klane.bag.motion.MotionEstimator, as the
import does, and every step between consecutive frames is compared with the sidecar's truth: the error along the
direction of travel and across it (metres, in the earlier frame) and of the yaw (degrees). Prints the median, 90th
percentile and maximum over all steps, per sequence the worst step, and the estimator's time a frame (CPU and wall
clock, one process, on a shared machine).

    python bench/bench_motion.py [--frames 75] [--seed 11] [--preset klane|small]
"""

from __future__ import annotations

import argparse
import itertools
import math
import tempfile
import time
from pathlib import Path

import numpy as np

import klane.io
from klane.bag.motion import MotionEstimator
from klane.io.poses import poses_path, read_poses, relative_pose
from klane.sim import generate


def step_errors(truth: dict, est: dict, order: list[str]) -> np.ndarray:
    """(steps, 3): |along|, |across| (m) and |yaw| (deg) of the estimate's error of each step."""
    out = []
    for a, b in itertools.pairwise(order):
        err = np.linalg.inv(relative_pose(truth[a], truth[b])) @ relative_pose(est[a], est[b])
        out.append((abs(err[0, 2]), abs(err[1, 2]), abs(math.degrees(math.atan2(err[1, 0], err[0, 0])))))
    return np.array(out).reshape(-1, 3)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=75)
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--preset", default="klane", choices=("klane", "small"))
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_motion_") as tmp:
        root = Path(tmp) / "KLane"
        generate(root, frames=args.frames, seed=args.seed, preset=args.preset, pcd_format="binary", camera=False)
        index = klane.io.DatasetIndex(root)
        errors, seconds, cpu, frames = [], 0.0, 0.0, 0
        for seq in index.sequences:
            recs = sorted((r for r in index.frames if r.seq == seq), key=lambda r: r.ts)
            words = ",".join(klane.io.read_description(index.sequence_dir(seq) / "description.txt"))
            est = MotionEstimator()
            for rec in recs:
                points = klane.io.read_pcd(rec.paths["pc"], fields=["x", "y", "z", "intensity"])
                start, start_cpu = time.perf_counter(), time.process_time()
                est.add(rec.ts, points)
                seconds += time.perf_counter() - start
                cpu += time.process_time() - start_cpu
            frames += len(recs)
            err = step_errors(read_poses(poses_path(root, seq)), est.poses, [r.ts for r in recs])
            errors.append(err)
            if len(err):
                worst = err.max(axis=0)
                print(
                    f"{seq:7s} {words:18s} {len(err)} steps: worst along {worst[0]:.3f} m, across {worst[1]:.3f} m, "
                    f"yaw {worst[2]:.3f} deg"
                )
        err = np.concatenate(errors)
        print(f"\n{len(err)} steps of {len(index.sequences)} sequences (seed {args.seed}, preset {args.preset})")
        for k, (name, unit) in enumerate((("along", "m"), ("across", "m"), ("yaw", "deg"))):
            col = err[:, k]
            print(
                f"  {name:6s} median {np.median(col):.4f} {unit}, p90 {np.percentile(col, 90):.4f}, max {col.max():.4f}"
            )
        print(
            f"  estimator time {1000 * cpu / frames:.0f} ms of CPU a frame ({1000 * seconds / frames:.0f} ms wall clock)"
        )


if __name__ == "__main__":
    main()
