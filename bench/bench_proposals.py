"""What a model's proposals save a labeller, priced without a browser: the app's proposals against its old ones.

    python bench/bench_proposals.py [--ckpt sim-drives-rnf] [--seeds 7,57,81] [--frames 8]

For each seed, a ``--frames``-frame K-Lane-Sim sequence (the same drive as ``bench/bench_labelling.py --seed``
makes: one sequence of the ``small`` preset) is predicted by the network, and its lanes become proposals three ways:

- cells: the network's decoded cells as they are, one polyline per lane id (what the app proposed before
  klane.app.proposals: ``fit_lane`` of each id's row centres);
- fitted: ``klane.app.proposals.proposal_lanes`` without the cloud (pieces joined, strays dropped, the road's
  course, K-Lane numbering);
- fitted + paint: the same laid onto the frame's lidar paint and followed along it (what ``klane app`` proposes).

Each is priced by bench_labelling's labeller that knows the truth (``choose``: "A" then its policy, or its policy
alone, whichever is shorter; a lane is done at F1 >= 0.95 with the one-cell tolerance), from an empty frame, as
the pre-labelled way starts; scratch is the same policy with no proposals. The browser bench measures the same
policy through the page (``bench/bench_labelling.py --ways scratch,pre-labelled``) and agrees within an action or
two a frame (a mend planned again after a pixel's miss).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "src"), str(ROOT)]

WAYS = ("cells", "fitted", "fitted + paint")


def cell_proposals(ids: np.ndarray) -> dict[int, np.ndarray]:
    """The app's proposals before klane.app.proposals: each lane id's row centres, few vertices."""
    from klane.app.editing import fit_lane
    from klane.geometry.labels import grid_to_polylines

    return {k: fit_lane(chain) for k, chain in grid_to_polylines(ids).items() if len(chain) >= 3}


def frame_points(rec) -> np.ndarray:
    """(N, 4) x, y, z, intensity of a frame's returns (no-return points dropped), as the app reads them."""
    import klane.io

    pts = klane.io.read_pcd(rec.paths["pc"], fields=["x", "y", "z", "intensity"])
    arr = np.stack([np.asarray(pts[n], np.float32) for n in ("x", "y", "z", "intensity")], axis=1)
    return arr[np.any(arr[:, :3] != 0, axis=1)]


def price_seed(tmp: Path, predictor, seed: int, frames: int) -> list[dict]:
    import klane.io
    from bench.bench_labelling import DONE_F1, choose, lane_f1, make_sequence, plan, truth_of
    from klane.app import scoring
    from klane.app.proposals import proposal_lanes

    root, order, labels = make_sequence(tmp / f"seed{seed}", frames, seed)
    index = klane.io.DatasetIndex(root)
    rows = []
    for ts in order:
        rec = index.frame(ts)
        truth = truth_of(labels[ts])
        pred = predictor.predict(rec)
        conf, cls = np.asarray(pred["conf"]), np.asarray(pred["cls"])
        _, ids = scoring.decoded(conf, cls)
        ways = {
            "cells": cell_proposals(ids),
            "fitted": proposal_lanes(conf, ids),
            "fitted + paint": proposal_lanes(conf, ids, frame_points(rec)),
        }
        row = {"ts": ts, "scratch": len(plan({}, 2, {}, truth, True)), "lanes": len(truth.ids)}
        for way, props in ways.items():
            props = {int(k): np.asarray(v, float).tolist() for k, v in props.items()}
            row[way] = len(choose({}, 2, props, truth, True))
            row[f"{way} done"] = sum(lane_f1(props.get(k), k, truth) >= DONE_F1 for k in truth.ids)
        rows.append(row)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--ckpt",
        default="sim-drives-rnf",
        help="the network: a checkpoint file or a zoo name (default: the app's pre-labeller, sim-drives-rnf)",
    )
    parser.add_argument("--seeds", default="7,57,81", help="comma-separated seeds of the sequences (unseen drives)")
    parser.add_argument("--frames", type=int, default=8)
    parser.add_argument("--json", help="also write every figure to this file")
    args = parser.parse_args()
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s]
    except ValueError:
        parser.error(f"--seeds {args.seeds}: expected comma-separated integers")
    if not seeds or args.frames < 1:
        parser.error("--seeds and --frames: expected at least one seed and one frame")
    from klane.models.zoo import resolve_checkpoint

    try:
        ckpt = resolve_checkpoint(args.ckpt)
    except FileNotFoundError as e:
        parser.error(f"--ckpt {e}")
    from klane.predict.network import NetworkPredictor

    predictor = NetworkPredictor.from_checkpoint(ckpt, device="cpu")
    started = time.perf_counter()
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for seed in seeds:
            results[seed] = price_seed(Path(tmp), predictor, seed, args.frames)
    print(f"proposals of {args.ckpt} on {args.frames}-frame K-Lane-Sim sequences (small preset), priced by")
    print("bench_labelling's labeller that knows the truth (actions a frame, save included; from an empty frame)")
    print(f"{'seed':>5s} {'way':>15s}  actions per frame")
    for seed, rows in results.items():
        for way in ("scratch", *WAYS):
            print(f"{seed:5d} {way:>15s}  {' '.join(f'{r[way]:3d}' for r in rows)}")
    every = [r for rows in results.values() for r in rows]
    print(f"\nall {len(every)} frames: median (mean) actions a frame, frames at <= 5, lanes done as proposed")
    lanes = sum(r["lanes"] for r in every)
    for way in ("scratch", *WAYS):
        acts = [r[way] for r in every]
        done = "" if way == "scratch" else f", {sum(r[f'{way} done'] for r in every)} of {lanes} lanes done"
        print(
            f"{way:>15s}: {statistics.median(acts):5.1f} ({statistics.mean(acts):5.1f}), "
            f"{sum(a <= 5 for a in acts)} of {len(acts)} frames at <= 5{done}"
        )
    worse = [(r["ts"], r["fitted + paint"], r["scratch"]) for r in every if r["fitted + paint"] > r["scratch"]]
    print(f"frames where the proposals cost more than scratch: {worse or 'none'}")
    print(f"({time.perf_counter() - started:.0f} s)")
    if args.json:
        Path(args.json).write_text(json.dumps({str(k): v for k, v in results.items()}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
