"""Speed of `klane stats` on a K-Lane-sized tree (15 sequences, 15k frames), without parsing any point cloud.

    python bench/bench_stats.py [--frames 15000] [--root /tmp/klane-stats-bench]

Builds (once) a tree of empty placeholder raw files, real label-file names and real description files, then times
the index scan (klane.io.DatasetIndex) and the counting (klane.io.stats.dataset_stats) side by side, plus the table.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def build_tree(root: Path, frames: int) -> None:
    from klane import io as kio

    if (root / "description_frames_test.txt").exists():
        return
    rng = np.random.default_rng(0)
    descs = []
    per_seq = frames // 15
    for s in range(1, 16):
        seq = f"seq_{s}"
        words = ["urban" if s % 3 else "highway", "daylight" if s % 2 else "night"]
        kio.write_description(root / "train" / seq / "description.txt", words, overwrite=True)
        for k in range(per_seq):
            ts = f"{s:06d}{k:09d}"
            split = "test" if k % 2 else "train"
            paths = kio.frame_paths(root, seq, ts, split)
            for kind in ("pc", "bev_tensor", "label", "frontal_img"):
                paths[kind].parent.mkdir(parents=True, exist_ok=True)
                paths[kind].touch()
            if split == "test":
                descs.append(kio.TestDescription(ts, int(rng.integers(1, 6)), (*words, f"occ{rng.integers(0, 4)}")))
    kio.write_test_descriptions(root / "description_frames_test.txt", descs, overwrite=True)


def main() -> None:
    from klane.io import DatasetIndex
    from klane.io.stats import dataset_stats, render_stats_table

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=15000)
    ap.add_argument("--root", default="/tmp/klane-stats-bench")
    args = ap.parse_args()
    root = Path(args.root)
    t0 = time.perf_counter()
    build_tree(root, args.frames)
    t1 = time.perf_counter()
    index = DatasetIndex(root)
    t2 = time.perf_counter()
    stats = dataset_stats(index)
    render_stats_table(stats)
    t3 = time.perf_counter()
    print(f"{stats['num_frames']} frames in {len(stats['sequences'])} sequences (tree built in {t1 - t0:.1f} s)")
    print(f"{'index scan':16s} {t2 - t1:7.2f} s")
    print(f"{'counts + table':16s} {t3 - t2:7.2f} s   ({(t3 - t2) / max(t2 - t1, 1e-9):.2f}x the scan)")
    print(f"{'klane stats':16s} {t3 - t1:7.2f} s total (target: seconds for 15k frames)")


if __name__ == "__main__":
    main()
