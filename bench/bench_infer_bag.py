"""Benchmark: ``klane infer --bag`` frames per second on the CPU (the heuristic), and what ``export-bag --lanes``
adds to an export.

A K-Lane-Sim sequence of N frames is exported as a ROS1 bag (not timed); then timed: ``infer_bag`` with the
heuristic (decode, scratch .pcd, predict, lane heights, cloud + markers written), and ``export_bag`` with and
without ``--lanes labels``. Prints wall-clock and CPU-time rates, since this machine is shared.

    python bench/bench_infer_bag.py [--frames 8]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from klane.bag import export_bag
from klane.bag.infer import infer_bag
from klane.io import FrameRecord, write_pcd
from klane.predict.predictor import HeuristicPredictor
from klane.sim import generate


def _timed(fn):
    wall, cpu = time.perf_counter(), time.process_time()
    result = fn()
    return result, time.perf_counter() - wall, time.process_time() - cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=8)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        tree = generate(tmp / "KLane", frames=args.frames, seed=1, preset="small")
        n = args.frames
        _, wall, cpu = _timed(lambda: export_bag(tree, tmp / "plain.bag", camera_topic=None))
        print(f"export-bag            {n / wall:6.2f} frames/s wall, {n / cpu:6.2f} frames/s CPU")
        _, wall, cpu = _timed(lambda: export_bag(tree, tmp / "lanes.bag", camera_topic=None, lanes="labels"))
        print(f"export-bag --lanes    {n / wall:6.2f} frames/s wall, {n / cpu:6.2f} frames/s CPU")
        predictor = HeuristicPredictor()
        scratch = tmp / "pc_cloud.pcd"

        def predict(points):
            write_pcd(scratch, points, data="binary", overwrite=True)
            return predictor.predict(FrameRecord(seq="", ts="cloud", split="unlabelled", paths={"pc": scratch}))

        result, wall, cpu = _timed(lambda: infer_bag(tmp / "plain.bag", tmp / "out.bag", predict, predictor.name))
        print(
            f"infer --bag heuristic {result.clouds / wall:6.2f} frames/s wall, {result.clouds / cpu:6.2f} "
            f"frames/s CPU ({result.lanes} lanes)"
        )
        print(f"load average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
