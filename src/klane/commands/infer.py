"""klane infer: lane predictions for raw point clouds, as lanes (polylines in metres) a planner can use."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from klane.atomic import atomic_write_text
from klane.config import PRECISIONS
from klane.outputs import check_output_file, check_output_folder

NAME = "infer"
HELP = "predict lanes for raw .pcd clouds with a checkpoint: polylines in metres per lane id, as JSON"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--ckpt", required=True, help="klane checkpoint")
    parser.add_argument("pcd", nargs="+", help="point cloud files (.pcd)")
    parser.add_argument("--out", help="write the JSON here (default: print it)")
    parser.add_argument("--pred-dir", help="also write one prediction npz per cloud into this folder")
    parser.add_argument("--device", default=None, help="cpu | cuda (default: cuda when available)")
    parser.add_argument("--precision", default="fp32", choices=PRECISIONS,
                        help="fp32 (default) or bf16 / fp16 autocast (faster on GPUs; see docs/gpu.md)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out file and prediction files")


def run(args: argparse.Namespace) -> int:
    from klane.models import load_checkpoint  # torch: only when the command runs
    from klane.predict.network import NetworkPredictor
    from klane.predict.split import infer_clouds

    if args.out:
        check_output_file(args.out, overwrite=args.overwrite, option="--out")
    if args.pred_dir:
        check_output_folder(args.pred_dir, [f"{Path(p).stem}.npz" for p in args.pcd], overwrite=args.overwrite,
                            option="--pred-dir")
    model, _ = load_checkpoint(args.ckpt)
    predictor = NetworkPredictor(model, device=args.device, precision=args.precision)
    result = infer_clouds(predictor, args.pcd, pred_dir=args.pred_dir, overwrite=args.overwrite)
    text = json.dumps(result, indent=1)
    if args.out:
        atomic_write_text(args.out, text + "\n", overwrite=args.overwrite)
        print(f"wrote {len(result['frames'])} frames to {args.out}")
    else:
        print(text)
    return 0
