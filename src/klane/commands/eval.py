"""klane eval: run a checkpoint (or the heuristic baseline) over a split, write predictions, the table and JSON."""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from klane.atomic import atomic_write_text
from klane.config import PRECISIONS
from klane.constants import LABELLED_SPLITS
from klane.io import DatasetIndex
from klane.outputs import check_output_folder, foreign_files, replace_folder, staging_folder

OUTPUTS = ("metrics.json", "table.md", "predictions")  # what klane eval writes in --out

NAME = "eval"
HELP = "evaluate a checkpoint on a split: prediction npz per frame, Table-1 Markdown + JSON with FPS and GFLOPs"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--ckpt", help="klane checkpoint (best.pt / last.pt / convert-official output)")
    parser.add_argument("--model", default="ckpt", choices=["ckpt", "heuristic"],
                        help="'heuristic' runs klane.heuristic.HeuristicDetector instead of a network")
    parser.add_argument("--data-root", required=True, help="K-Lane tree")
    parser.add_argument("--split", default="test", choices=LABELLED_SPLITS)
    parser.add_argument("--out", help="output folder (default: eval-<split> next to the checkpoint)")
    parser.add_argument("--batch-size", type=int, default=1)
    parser.add_argument("--device", default=None, help="cpu | cuda (default: cuda when available)")
    parser.add_argument("--workers", type=int, default=0)
    parser.add_argument("--no-fuse", action="store_true", help="evaluate the unfused model")
    parser.add_argument("--precision", default="fp32", choices=PRECISIONS,
                        help="fp32 (default: the published evaluation's numbers) or bf16 / fp16 autocast (faster on "
                        "GPUs; changes some decoded cells, see docs/gpu.md)")
    parser.add_argument("--max-frames", type=int, default=None, help="only the first N frames of the split")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the metrics, table and predictions of an earlier evaluation in --out (its old "
                        "predictions are replaced as a whole once the new ones are complete: none stays behind)")


def _predict_into(out: Path, predict_to):
    """``predict_to(folder)`` into a staging folder beside ``out/predictions``, swapped in whole once complete, so
    neither a failed run nor a shorter one leaves old and new predictions mixed (a failed first run leaves no
    empty ``out``)."""
    created = not out.exists()
    staged = staging_folder(out / "predictions")
    try:
        report = predict_to(staged)
        replace_folder(staged, out / "predictions", ("*.npz",))
    finally:
        if staged.exists():
            shutil.rmtree(staged)
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()
    return report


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
    out = Path(args.out or (f"eval-heuristic-{args.split}" if args.model == "heuristic"
                            else Path(args.ckpt).parent / f"eval-{args.split}"))  # fmt: skip
    check_output_folder(out, OUTPUTS, overwrite=args.overwrite)  # before loading and predicting
    if foreign := foreign_files(out / "predictions", ("*.npz",)):
        raise ValueError(f"{foreign[0]}: not written by klane eval; refusing to replace {out / 'predictions'}")
    model = HeuristicPredictor() if args.model == "heuristic" else load_checkpoint(args.ckpt)[0]
    report = _predict_into(out, lambda pred_dir: predict(
        model, DatasetIndex(args.data_root), args.split, pred_dir, batch_size=args.batch_size, device=args.device,
        workers=args.workers, fuse=not args.no_fuse, progress=True, max_frames=args.max_frames,
        precision=args.precision))  # fmt: skip
    atomic_write_text(out / "metrics.json", json.dumps(report.metrics, indent=2) + "\n", overwrite=args.overwrite)
    atomic_write_text(out / "table.md", report.table + "\n", overwrite=args.overwrite)
    print(report.table)
    fps = "n/a" if report.fps is None else f"{report.fps:.2f}"
    gflops = "n/a" if report.gflops is None else f"{report.gflops:.1f}"
    print(f"{report.frames} frames; FPS {fps}; GFLOPs {gflops}; wrote {out}/metrics.json, table.md, predictions/")
    return 0
