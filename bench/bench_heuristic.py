"""Speed of the heuristic baseline on K-Lane-Sim frames, one core.

    python bench/bench_heuristic.py --data-root TREE [--frames 20]

Prints, side by side, the time to read a frame's point cloud and the time to detect lanes in it (mean and median
over frames, after one warm-up frame that pays for importing scikit-learn), the detector's frames per second and
the ratio to the 1 s a frame budget (and to the published heuristic's 18.3 FPS).
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core

import numpy as np


def main() -> None:
    from klane.heuristic import HeuristicDetector
    from klane.io import DatasetIndex, read_pcd

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data-root", required=True)
    ap.add_argument("--frames", type=int, default=20)
    args = ap.parse_args()
    frames = [r for r in DatasetIndex(args.data_root).frames if r.has("pc")][: args.frames + 1]
    detector = HeuristicDetector()
    read_s, detect_s = [], []
    for i, rec in enumerate(frames):
        t0 = time.perf_counter()
        points = read_pcd(rec.paths["pc"])
        t1 = time.perf_counter()
        detector.detect(points)
        t2 = time.perf_counter()
        if i:  # the first frame imports scikit-learn
            read_s.append(t1 - t0)
            detect_s.append(t2 - t1)
    read_ms, det_ms = 1000 * np.array(read_s), 1000 * np.array(detect_s)
    print(f"{len(det_ms)} frames of {args.data_root} ({len(points)} points each)")
    print(f"{'':12s} {'mean ms':>9s} {'median ms':>10s}")
    print(f"{'read_pcd':12s} {read_ms.mean():9.1f} {np.median(read_ms):10.1f}")
    print(f"{'detect':12s} {det_ms.mean():9.1f} {np.median(det_ms):10.1f}")
    fps = 1000.0 / det_ms.mean()
    print(
        f"detector: {fps:.1f} FPS; {1000.0 / det_ms.mean():.1f}x faster than the 1 s budget; "
        f"{fps / 18.3:.2f}x the published heuristic's 18.3 FPS (different CPU)"
    )


if __name__ == "__main__":
    main()
