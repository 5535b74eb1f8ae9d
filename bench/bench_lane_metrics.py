"""Lanes in metres: their cost beside the per-cell F1, and the figures of a prediction folder.

    python bench/bench_lane_metrics.py --data-root KLane --pred-dir pred-heuristic [--repeat 5]

On the labelled frames of a split (test by default) that have a prediction, prints:
1. CPU time per frame (process time, best of ``--repeat``: steady on a shared machine), in memory (labels and
   predictions read once beforehand): the per-cell scores of one frame (klane.eval.evaluate.score_frame: every
   metric of the table) against the lane figures of the same frame (lanes from label and prediction, OpenLane-style
   matching, the score sweep, Chamfer AP);
2. the whole ``klane evaluate`` path (reading the files, scoring, aggregating) with and without the lane figures,
   measured in turns (one of each per round, so that a busy spell slows both), and their ratio: of the best times,
   and the median of the rounds' ratios (the issue's goal: at most 2x the per-cell evaluation);
3. the lane figures of the predictions (total): lane F1, precision, recall, lateral error near and far, lane-id
   accuracy, Chamfer AP, sweep AP; and the per-cell conf/cls F1 they sit beside.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")


def _cpu(fn) -> float:
    t0 = time.process_time()  # CPU time: the figures hold on a shared, busy machine
    fn()
    return time.process_time() - t0


def _best(fn, repeat: int) -> float:
    return min(_cpu(fn) for _ in range(repeat))


def measure(data_root: str, pred_dir: str, split: str = "test", repeat: int = 3) -> dict:
    """The bench's figures: ms per frame in memory ("cell_ms", "lane_ms") and on the evaluate path ("plain_ms",
    "both_ms": best of ``repeat`` rounds), "ratio" (of those bests), "median_ratio" (of the rounds' ratios), the
    frame count "frames", and the evaluation's "total" (per-cell) and "lanes" (the lane figures' total)."""
    from klane.eval.evaluate import evaluate, score_frame
    from klane.eval.lanes import score_frame_lanes
    from klane.io import DatasetIndex, label_lanes, prediction_lanes, read_label, read_prediction

    index = DatasetIndex(data_root)
    records = [
        r for r in index.split(split) if "label" in r.paths and os.path.isfile(os.path.join(pred_dir, f"{r.ts}.npz"))
    ]
    if not records:
        raise SystemExit(f"{pred_dir}: no <ts>.npz for the {split} frames of {data_root}")
    frames = [(read_label(r.paths["label"]), read_prediction(os.path.join(pred_dir, f"{r.ts}.npz"))) for r in records]
    score_frame_lanes(label_lanes(frames[0][0]), prediction_lanes(frames[0][1]))  # imports scipy.optimize once

    def cells():
        for label, pred in frames:
            score_frame(label, pred)

    def lanes():
        for label, pred in frames:
            score_frame_lanes(label_lanes(label), prediction_lanes(pred))

    n = len(frames)
    cell_s, lane_s = _best(cells, repeat) / n, _best(lanes, repeat) / n
    allow = len(records) < len(index.split(split))
    rounds = [
        (
            _cpu(lambda: evaluate(index, pred_dir, split, allow_missing=allow)),
            _cpu(lambda: evaluate(index, pred_dir, split, allow_missing=allow, lanes=True)),
        )
        for _ in range(repeat)
    ]
    plain, both = min(r[0] for r in rounds) / n, min(r[1] for r in rounds) / n
    result = evaluate(index, pred_dir, split, allow_missing=allow, lanes=True)
    return {
        "frames": n,
        "cell_ms": 1e3 * cell_s,
        "lane_ms": 1e3 * lane_s,
        "plain_ms": 1e3 * plain,
        "both_ms": 1e3 * both,
        "ratio": both / plain,
        "median_ratio": statistics.median(b / a for a, b in rounds),
        "total": result.total,
        "lanes": result.lanes["total"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data-root", required=True)
    ap.add_argument("--pred-dir", required=True)
    ap.add_argument("--split", default="test")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    m = measure(args.data_root, args.pred_dir, args.split, args.repeat)
    print(f"{m['frames']} {args.split} frames of {args.data_root} with predictions in {args.pred_dir}")
    print("| in memory, per frame | ms |")
    print("|---|---|")
    print(f"| per-cell scores (every metric of the table) | {m['cell_ms']:.2f} |")
    print(f"| lane figures (lanes, matching, sweep, Chamfer) | {m['lane_ms']:.2f} |")
    print(f"| ratio lanes / per-cell | {m['lane_ms'] / m['cell_ms']:.2f}x |")
    print()
    print("| klane evaluate path (read, score, aggregate), per frame | ms |")
    print("|---|---|")
    print(f"| per-cell only (--no-lanes) | {m['plain_ms']:.2f} |")
    print(f"| per-cell and lane figures (default) | {m['both_ms']:.2f} |")
    print(f"| ratio (goal <= 2x) | {m['ratio']:.2f}x (median of {args.repeat} rounds {m['median_ratio']:.2f}x) |")
    print(
        f"| a 7,695-frame test split at this rate | {7.695 * m['both_ms']:.0f} s (per-cell only "
        f"{7.695 * m['plain_ms']:.0f} s) |"
    )
    total, t = m["total"], m["lanes"]

    def fmt(v, unit=""):
        return "-" if v is None else f"{v:.{2 if unit.strip() == 'm' else 1}f}{unit}"

    print()
    print(
        "| conf/cls F1 | lane F1 | precision | recall | lateral near | lateral far | lane-id acc. | Chamfer AP | "
        "sweep AP |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    print(
        f"| {total['conf']:.1f}/{total['cls']:.1f} | {fmt(t['f1'])} | {fmt(t['precision'])} | "
        f"{fmt(t['recall'])} | {fmt(t['lateral_near_m'], ' m')} | {fmt(t['lateral_far_m'], ' m')} | "
        f"{fmt(t['id_accuracy'])} | {fmt(t['chamfer_ap'])} | {fmt(t.get('ap'))} |"
    )
    print(
        f"({t['gt_lanes']} truth lanes, {t['pred_lanes']} predicted, {t['matched']} matched; Chamfer AP at "
        f"0.5/1.0/1.5 m: {t['chamfer_ap_0.5m']:.1f}/{t['chamfer_ap_1.0m']:.1f}/{t['chamfer_ap_1.5m']:.1f})"
    )


if __name__ == "__main__":
    main()
