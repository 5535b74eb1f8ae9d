"""Benchmark K-Lane-Sim: seconds per frame on one core, without and with the camera, and the writing cost.

Usage: python bench/bench_sim.py [--frames 6] [--seed 0]

Prints wall and CPU (process) time per frame for: the lidar scan + labels alone, the camera render alone,
writing one frame's files (ASCII pcd, pickles, JPEG), and the full `generate` path, next to the targets
(about 1 s per frame without camera, a few s with it). CPU time is the honest figure on a shared machine.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def _timed(fn):
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w0, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    from klane.sim import SENSORS, build_world, generate, plan_dataset, simulate_frame, world_rng, write_frame
    from klane.sim.camera import draw_calibration, render_camera
    from klane.sim.generate import calib_rng, frame_rng
    from klane.sim.scene import frame_scene

    sensor = SENSORS["os2-64"]
    plans = plan_dataset(max(args.frames, 30), args.seed, "klane")
    rows = {"scan+labels": [], "camera render": [], "write files": []}
    tmp = Path(tempfile.mkdtemp(prefix="bench_sim_"))
    for k in range(args.frames):
        plan = plans[k % len(plans)]
        world = build_world(world_rng(args.seed, plan.spec.index), plan.spec)
        res, w, c = _timed(
            lambda world=world, plan=plan: simulate_frame(world, plan, 0, args.seed, sensor, camera=False)
        )
        rows["scan+labels"].append((w, c))
        scene = frame_scene(world, 0, frame_rng(args.seed, plan.spec.index, 0))
        calib = draw_calibration(calib_rng(args.seed, plan.spec.index))
        img, w, c = _timed(
            lambda s=scene, cb=calib, pl=plan, k=k: render_camera(s, cb, pl.spec.night, frame_rng(args.seed, 99, k))
        )
        rows["camera render"].append((w, c))
        res.camera = img
        _, w, c = _timed(lambda res=res, k=k: write_frame(res, tmp / f"t{k}", "ascii", True))
        rows["write files"].append((w, c))

    n = args.frames
    _, w_nc, c_nc = _timed(lambda: generate(tmp / "gen_nocam", n, args.seed, "small", camera=False))
    _, w_c, c_c = _timed(lambda: generate(tmp / "gen_cam", n, args.seed, "small", camera=True))

    print(f"K-Lane-Sim benchmark, {n} frames, one process (wall s / CPU s per frame)")
    for name, vals in rows.items():
        w = sum(v[0] for v in vals) / n
        c = sum(v[1] for v in vals) / n
        print(f"  {name:<28s} {w:6.2f} / {c:6.2f}")
    print(
        f"  {'generate, no camera':<28s} {w_nc / n:6.2f} / {c_nc / n:6.2f}   target <= ~1 s  "
        f"(ratio to target {c_nc / n / 1.0:.2f})"
    )
    print(
        f"  {'generate, with camera':<28s} {w_c / n:6.2f} / {c_c / n:6.2f}   target a few s (<= 3 s) "
        f"(ratio to target {c_c / n / 3.0:.2f})"
    )
    sim_only = sum(v[1] for v in rows["scan+labels"]) / n
    print(
        f"  simulation share of the no-camera frame: {sim_only / max(c_nc / n, 1e-9):.0%} "
        f"(the rest is klane.io writing, mostly the ASCII pcd)"
    )


if __name__ == "__main__":
    main()
