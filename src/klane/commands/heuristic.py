"""`klane heuristic`: the paper's threshold + DBSCAN + line-fit baseline over a split, one prediction file a frame."""

from __future__ import annotations

import argparse
import dataclasses
import time

from klane.config import check_field, set_fields
from klane.constants import SPLITS
from klane.heuristic import HeuristicParams
from klane.io import DatasetIndex

NAME = "heuristic"
HELP = "run the heuristic lane baseline (no training) and write one prediction npz per frame"
DESCRIPTION = (
    "Run the classical baseline of the K-Lane paper (bright ground points, DBSCAN, line fit) on every frame of a "
    "split and write PRED_DIR/<ts>.npz, the files `klane evaluate` reads. Parameters default to values tuned on "
    "K-Lane-Sim train frames; --set overrides them (e.g. --set threshold=25 fit_order=2)."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data-root", required=True, help="K-Lane tree (real or synthetic)")
    parser.add_argument("--out", required=True, help="prediction folder (created)")
    parser.add_argument("--split", default="test", choices=SPLITS, help="default: test")
    parser.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    parser.add_argument("--overwrite", action="store_true", help="replace existing prediction files")
    parser.add_argument("--set", nargs="*", default=[], metavar="NAME=VALUE", help="detector parameters")


def parse_params(items: list[str]) -> HeuristicParams:
    """NAME=VALUE strings -> HeuristicParams (values parsed as Python literals, type-checked like config keys)."""
    return set_fields(HeuristicParams(), items, option="--set")


def run(args: argparse.Namespace) -> int:
    from klane.predict.predictor import HeuristicPredictor  # no torch on this road (tests/test_layering.py)
    from klane.predict.split import run_split

    check_field("data.workers", args.workers, "--workers")  # 0 and 1: this process
    params = parse_params(args.set)
    predictor = HeuristicPredictor(**dataclasses.asdict(params))
    start = time.perf_counter()
    run = run_split(
        predictor,
        DatasetIndex(args.data_root),
        args.split,
        args.out,
        score=False,
        overwrite=args.overwrite,
        workers=args.workers,
        progress=True,
    )
    print(timing_line(len(run.predicted), run.seconds, time.perf_counter() - start, max(1, args.workers), args.out))
    if run.skipped:
        print(f"{len(run.skipped)} frames without a point cloud skipped")
    return 0


def timing_line(frames: int, detect_s: float, wall_s: float, workers: int, out: str) -> str:
    """What a run cost: the detector alone (summed over frames, one core) and the whole run per frame (reading the
    point cloud, detecting and writing the prediction, wall clock over ``workers`` processes)."""
    n = max(1, frames)
    procs = "1 process" if workers == 1 else f"{workers} processes"
    return (
        f"wrote {frames} predictions to {out}: the detector took {detect_s / n * 1000:.1f} ms a frame (one core); "
        f"with reading the cloud and writing, {wall_s / n * 1000:.0f} ms a frame ({procs}, wall clock)"
    )
