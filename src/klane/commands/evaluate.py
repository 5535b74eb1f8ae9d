"""`klane evaluate`: score PRED/<ts>.npz predictions on a K-Lane split with the benchmark's semantics."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from klane.atomic import atomic_write_text
from klane.constants import LABELLED_SPLITS
from klane.eval.evaluate import evaluate
from klane.eval.lanes import LANE_RULE
from klane.eval.tables import COLUMN_LEGEND, render_lanes_table, render_table
from klane.io import DatasetIndex
from klane.outputs import check_output_file

TABLE_FOOTER = (
    "Each cell is conf F1 / cls F1 in percent, the mean over the frames of that column ('-': none). conf: lane cells "
    "found, whatever their lane id; cls: lane cells with the right lane id. Both count a prediction within one cell "
    "of a label cell, over interior cells only, as the published evaluation does; the strict table compares cell "
    "for cell over the whole grid. See docs/benchmark.md."
)

NAME = "evaluate"
HELP = "score PRED/<ts>.npz (or lane polyline) predictions on a split (paper's Table 1, lanes in metres, JSON)"
DESCRIPTION = (
    "Score predictions (PRED/<ts>.npz: conf float32 144x144 probability, cls uint8 144x144 ids 0..5/255, optional "
    "cls_logits float32 7x144x144; label orientation) against every labelled frame of a split. Prints the paper's "
    "Table 1 (conf/cls F1 per condition, percent), the lane-instance figures in metres (OpenLane-style lane F1, "
    "lateral error, lane-id accuracy, Chamfer AP; a score sweep) and optionally writes the scores as JSON. "
    "--pred-dir may instead hold lane polylines: <ts>.json files, or be one JSON keyed by frame (what klane infer "
    "--out writes): those are scored by the lane figures only (docs/benchmark.md)."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data-root", required=True, type=Path, help="K-Lane root (train/, test/, ...)")
    parser.add_argument(
        "--pred-dir",
        required=True,
        type=Path,
        help="folder of <ts>.npz predictions, or of <ts>.json lane files, or one lane JSON keyed by frame",
    )
    parser.add_argument("--split", default="test", choices=LABELLED_SPLITS, help="split to score (default test)")
    parser.add_argument("--json", type=Path, default=None, metavar="OUT", help="write the scores to this JSON file")
    parser.add_argument("--allow-missing", action="store_true", help="score frames without a prediction as 0")
    parser.add_argument("--digits", type=int, default=1, help="decimals in the printed table (default 1)")
    parser.add_argument(
        "--name", default=None, help="row name in the printed table (default: the name of the --pred-dir folder)"
    )
    parser.add_argument("--progress", action="store_true", help="show a progress bar")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --json / --pr-curve file")
    parser.add_argument(
        "--no-lanes", action="store_true", help="skip the lane-instance figures (npz predictions: per-cell scores only)"
    )
    parser.add_argument(
        "--station-m",
        type=float,
        default=LANE_RULE["station_m"],
        metavar="M",
        help=f"lane figures: station spacing in metres (default {LANE_RULE['station_m']:g})",
    )
    parser.add_argument(
        "--pr-curve",
        type=Path,
        default=None,
        metavar="PNG",
        help="draw the lane score sweep's precision-recall curve into this PNG",
    )


def row_name(pred_dir: Path) -> str:
    """The table row's name for predictions in ``pred_dir``: the folder's own name (``pred-heuristic``)."""
    return Path(pred_dir).resolve().name or str(pred_dir)


def _print_lanes(result, name: str, digits: int) -> None:
    lanes = result.lanes
    print(
        f"\nLanes in metres ({lanes['rules']['openlane_2d']['name']} v{lanes['rules']['openlane_2d']['version']}, "
        f"stations every {lanes['rules']['openlane_2d']['station_m']:g} m):"
    )
    print(render_lanes_table(lanes, name=name, digits=digits))
    sweep = lanes.get("sweep")
    if sweep:
        print(
            f"score sweep: AP {sweep['ap']:.{digits}f}, best F1 {sweep['best_f1']:.{digits}f} at score >= "
            f"{sweep['best_threshold']:.2f}"
        )
    print(f"\n{LANES_FOOTER}")


LANES_FOOTER = (
    "Lane F1/precision/recall (percent): lanes matched one to one in metres, OpenLane's rule in 2D (a station "
    "matches within 1.5 m, a lane counts with 75 % of its stations); lateral error (m) of matched lanes near (x < 20 m) "
    "and far; lane-id accuracy of matched lanes; Chamfer AP: mean of 0.5, 1.0, 1.5 m. See docs/benchmark.md."
)


def run(args: argparse.Namespace) -> int:
    if not Path(args.data_root).is_dir():
        raise FileNotFoundError(f"{args.data_root}: data root not found")
    if not args.station_m > 0:
        raise ValueError(f"--station-m {args.station_m:g}: expected a positive spacing in metres")
    if args.json is not None:
        check_output_file(args.json, overwrite=args.overwrite, option="--json")
    if args.pr_curve is not None:
        if args.no_lanes:
            raise ValueError("--pr-curve needs the lane figures: drop --no-lanes")
        check_output_file(args.pr_curve, overwrite=args.overwrite, option="--pr-curve")
    result = evaluate(
        DatasetIndex(args.data_root),
        args.pred_dir,
        split=args.split,
        allow_missing=args.allow_missing,
        progress=args.progress,
        lanes=not args.no_lanes,
        station_m=args.station_m,
    )
    print(
        f"{result.frames} {args.split} frames"
        + (f", {len(result.missing)} without prediction (scored 0)" if result.missing else "")
    )
    name = args.name or row_name(args.pred_dir)
    if result.cells:
        print(render_table(result, name=name, digits=args.digits))
        print()
        print(render_table(result, name=f"{name} (strict)", digits=args.digits, metrics=("conf_strict", "cls_strict")))
        if "conf_by_cls" in result.total:  # with cls_logits: the class-derived scores, with and without offset
            print("\nconf_by_cls/conf_cls_idx (from the class logits):")
            print(
                render_table(
                    result, name=f"{name} (by cls)", digits=args.digits, metrics=("conf_by_cls", "conf_cls_idx")
                )
            )
            print(
                render_table(
                    result,
                    name=f"{name} (by cls, strict)",
                    digits=args.digits,
                    metrics=("conf_by_cls_strict", "conf_cls_idx_strict"),
                ).split("\n", 2)[2]
            )
        print(f"\n{COLUMN_LEGEND}\n{TABLE_FOOTER}")
    if result.lanes is not None:
        _print_lanes(result, name, args.digits)
    if args.pr_curve is not None:
        sweep = result.lanes.get("sweep")
        if sweep is None:
            print(f"no {args.pr_curve}: the predictions carry no scores, so there is no score sweep")
        else:
            from klane.vis.curves import write_pr_curve

            write_pr_curve(sweep, args.pr_curve, name=name, overwrite=args.overwrite)
            print(f"wrote {args.pr_curve}")
    if args.json is not None:
        atomic_write_text(args.json, json.dumps(result.to_json(), indent=2) + "\n", overwrite=args.overwrite)
        print(f"wrote {args.json}")
    return 0
