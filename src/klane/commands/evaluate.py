"""`klane evaluate`: score PRED/<ts>.npz predictions on a K-Lane split with the benchmark's semantics."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from klane.atomic import atomic_write_text
from klane.constants import LABELLED_SPLITS
from klane.eval.evaluate import evaluate
from klane.eval.tables import COLUMN_LEGEND, render_table
from klane.io import DatasetIndex
from klane.outputs import check_output_file

TABLE_FOOTER = (
    "Each cell is conf F1 / cls F1 in percent, the mean over the frames of that column ('-': none). conf: lane cells "
    "found, whatever their lane id; cls: lane cells with the right lane id. Both count a prediction within one cell "
    "of a label cell, over interior cells only, as the published evaluation does; the strict table compares cell "
    "for cell over the whole grid. See docs/benchmark.md."
)

NAME = "evaluate"
HELP = "score PRED/<ts>.npz predictions on a split (paper's Table 1, JSON in percent)"
DESCRIPTION = (
    "Score predictions (PRED/<ts>.npz: conf float32 144x144 probability, cls uint8 144x144 ids 0..5/255, optional "
    "cls_logits float32 7x144x144; label orientation) against every labelled frame of a split. Prints the paper's "
    "Table 1 (conf/cls F1 per condition, percent) and optionally writes the scores as JSON."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data-root", required=True, type=Path, help="K-Lane root (train/, test/, ...)")
    parser.add_argument("--pred-dir", required=True, type=Path, help="folder of <ts>.npz predictions")
    parser.add_argument("--split", default="test", choices=LABELLED_SPLITS, help="split to score (default test)")
    parser.add_argument("--json", type=Path, default=None, metavar="OUT", help="write the scores to this JSON file")
    parser.add_argument("--allow-missing", action="store_true", help="score frames without a prediction as 0")
    parser.add_argument("--digits", type=int, default=1, help="decimals in the printed table (default 1)")
    parser.add_argument("--name", default=None,
                        help="row name in the printed table (default: the name of the --pred-dir folder)")
    parser.add_argument("--progress", action="store_true", help="show a progress bar")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --json file")


def row_name(pred_dir: Path) -> str:
    """The table row's name for predictions in ``pred_dir``: the folder's own name (``pred-heuristic``)."""
    return Path(pred_dir).resolve().name or str(pred_dir)


def run(args: argparse.Namespace) -> int:
    if not Path(args.data_root).is_dir():
        raise FileNotFoundError(f"{args.data_root}: data root not found")
    if args.json is not None:
        check_output_file(args.json, overwrite=args.overwrite, option="--json")
    result = evaluate(DatasetIndex(args.data_root), args.pred_dir, split=args.split,
                      allow_missing=args.allow_missing, progress=args.progress)
    print(f"{result.frames} {args.split} frames" + (f", {len(result.missing)} without prediction (scored 0)"
                                                   if result.missing else ""))
    name = args.name or row_name(args.pred_dir)
    print(render_table(result, name=name, digits=args.digits))
    print()
    print(render_table(result, name=f"{name} (strict)", digits=args.digits, metrics=("conf_strict", "cls_strict")))
    if "conf_by_cls" in result.total:  # predictions with cls_logits: the class-derived scores, with and without offset
        print("\nconf_by_cls/conf_cls_idx (from the class logits):")
        print(render_table(result, name=f"{name} (by cls)", digits=args.digits,
                           metrics=("conf_by_cls", "conf_cls_idx")))
        print(render_table(result, name=f"{name} (by cls, strict)", digits=args.digits,
                           metrics=("conf_by_cls_strict", "conf_cls_idx_strict")).split("\n", 2)[2])
    print(f"\n{COLUMN_LEGEND}\n{TABLE_FOOTER}")
    if args.json is not None:
        atomic_write_text(args.json, json.dumps(result.to_json(), indent=2) + "\n", overwrite=args.overwrite)
        print(f"wrote {args.json}")
    return 0
