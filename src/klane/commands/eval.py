"""klane eval: run a checkpoint (or the heuristic baseline) over a split, write predictions, the table and JSON."""

from __future__ import annotations

import argparse
import json
import logging
import shutil
from pathlib import Path

from klane.atomic import atomic_write_text
from klane.config import PRECISIONS
from klane.constants import LABELLED_SPLITS
from klane.eval.tables import COLUMN_LEGEND
from klane.io import DatasetIndex
from klane.outputs import StagedSwap, check_output_folder, foreign_files, staging_inside

log = logging.getLogger(__name__)

# What klane eval writes in --out, in the order they are swapped in: metrics.json last (the commit point).
OUTPUTS = ("predictions", "table.md", "metrics.json")

NAME = "eval"
HELP = "evaluate a checkpoint on a split: prediction npz per frame, Table-1 Markdown + JSON with FPS and GFLOPs"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--ckpt", help="klane checkpoint (best.pt / last.pt / convert-official output)")
    parser.add_argument("--model", default="ckpt", choices=["ckpt", "heuristic"],
                        help="'heuristic' runs klane.heuristic.HeuristicDetector instead of a network")
    parser.add_argument("--data-root", required=True, help="K-Lane tree")
    parser.add_argument("--split", default="test", choices=LABELLED_SPLITS, help="labelled split to score (default test)")
    parser.add_argument("--out", help="output folder (default: eval-<split> next to the checkpoint; required with "
                        "--model heuristic, which has no checkpoint folder)")
    parser.add_argument("--batch-size", type=int, default=1, help="frames per forward pass (default 1, as the FPS of "
                        "the paper is measured)")
    parser.add_argument("--device", default=None, help="cpu | cuda (default: cuda when available)")
    parser.add_argument("--workers", type=int, default=0,
                        help="DataLoader worker processes that read and prepare frames (default 0: in this process)")
    parser.add_argument("--no-fuse", action="store_true", help="evaluate the unfused model")
    parser.add_argument("--precision", default="fp32", choices=PRECISIONS,
                        help="fp32 (default: the published evaluation's numbers) or bf16 / fp16 autocast (faster on "
                        "GPUs; changes some decoded cells, see docs/gpu.md)")
    parser.add_argument("--max-frames", type=int, default=None, help="only the first N frames of the split")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the metrics, table and predictions of an earlier evaluation in --out (its old "
                        "predictions are replaced as a whole once the new ones are complete: none stays behind)")


def _results_swap(out: Path) -> StagedSwap:
    """How eval writes --out: predictions, table and metrics built in ``OUT/.klane-eval-new`` and swapped in as one
    (metrics.json, the commit point, leaves first and comes back last: never beside another run's predictions)."""
    return StagedSwap(out, staging_inside(out, "eval"), "klane eval")


def _remove_legacy_leftovers(out: Path) -> None:
    """Earlier klane versions staged predictions in ``OUT/.predictions.<random>.new`` (old ones went to ``.old``),
    which a kill left behind for good: remove those that hold prediction files only."""
    for folder in [*out.glob(".predictions.*.new"), *out.glob(".predictions.*.old")]:
        inner = folder / "predictions" if folder.suffix == ".old" else folder
        if folder.is_symlink() or not folder.is_dir() or foreign_files(inner, ("*.npz",)):
            continue
        if folder.suffix == ".old" and any(p != inner for p in folder.iterdir()):
            continue
        log.warning("removing %s, left by an interrupted klane eval", folder)
        shutil.rmtree(folder)


def _refuse_foreign_predictions(out: Path) -> None:
    if foreign := foreign_files(out / "predictions", ("*.npz",)):
        raise ValueError(f"{foreign[0]}: not written by klane eval; refusing to replace {out / 'predictions'}")


def run(args: argparse.Namespace) -> int:
    from klane.engine.predict import predict  # torch: only when the command runs
    from klane.engine.predictor import HeuristicPredictor
    from klane.models import load_checkpoint

    if args.batch_size < 1:
        raise ValueError(f"--batch-size {args.batch_size}: expected >= 1")
    if args.max_frames is not None and args.max_frames < 1:
        raise ValueError(f"--max-frames {args.max_frames}: expected a positive number of frames")
    if args.workers < 0:
        raise ValueError(f"--workers {args.workers}: expected >= 0")
    if args.model != "heuristic" and not args.ckpt:
        raise ValueError("give --ckpt CKPT (or --model heuristic)")
    if args.model == "heuristic" and not args.out:  # no checkpoint folder to write beside: never the current folder
        raise ValueError("--model heuristic needs --out DIR (where its predictions, table.md and metrics.json go)")
    out = Path(args.out or Path(args.ckpt).parent / f"eval-{args.split}")
    swap = _results_swap(out)
    swap.recover()  # what a killed eval left: finished (it was swapping) or removed (it was predicting)
    if out.is_dir():
        _remove_legacy_leftovers(out)
    check_output_folder(out, OUTPUTS[::-1], overwrite=args.overwrite)  # before loading and predicting
    _refuse_foreign_predictions(out)
    model = HeuristicPredictor() if args.model == "heuristic" else load_checkpoint(args.ckpt)[0]
    with swap:  # an error before the swap removes the staging folder (and an --out it created): OUT as it was
        staged = swap.start(OUTPUTS)
        report = predict(model, DatasetIndex(args.data_root), args.split, staged / "predictions",
                         batch_size=args.batch_size, device=args.device, workers=args.workers, fuse=not args.no_fuse,
                         progress=True, max_frames=args.max_frames, precision=args.precision)  # fmt: skip
        atomic_write_text(staged / "table.md", f"{report.table}\n\n{COLUMN_LEGEND}\n")
        atomic_write_text(staged / "metrics.json", json.dumps(report.metrics, indent=2) + "\n")
        _refuse_foreign_predictions(out)  # again: the old predictions are deleted after the swap
        swap.finish()
    print(f"{report.table}\n{COLUMN_LEGEND}")
    fps = "n/a" if report.fps is None else f"{report.fps:.2f}"
    gflops = "n/a" if report.gflops is None else f"{report.gflops:.1f}"
    print(f"{report.frames} frames; FPS {fps}; GFLOPs {gflops}; wrote {out}/metrics.json, table.md, predictions/")
    return 0
