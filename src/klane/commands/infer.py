"""klane infer: lane predictions for raw point clouds, as lanes (polylines in metres) a planner can use."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from klane.atomic import atomic_write_text
from klane.config import PRECISIONS
from klane.io.lanes import frame_name
from klane.outputs import check_output_file, check_output_folder

NAME = "infer"
HELP = "predict lanes for raw .pcd clouds with a checkpoint: scored polylines in metres along each lane, as JSON"
DESCRIPTION = (
    "Predict the lanes of raw .pcd clouds. Each frame's lanes are polylines in metres (lidar frame, x forward, y left), "
    "one per connected run of a lane id, ordered along the lane, with a score (mean conf over the run's cells), in "
    "the polyline file form of docs/benchmark.md (lane files): --out writes one JSON keyed by frame (the cloud's "
    "time string of a K-Lane pc_<ts>.pcd, else the file name without .pcd), --lanes-dir one <name>.json per frame; klane evaluate --pred-dir scores either."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--ckpt", required=True, help="klane checkpoint")
    parser.add_argument("pcd", nargs="+", help="point cloud files (.pcd)")
    parser.add_argument("--out", help="write the JSON here (default: print it)")
    parser.add_argument("--lanes-dir", help="also write one <name>.json lane file per cloud into this folder")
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
        check_output_folder(args.pred_dir, [f"{frame_name(p)}.npz" for p in args.pcd], overwrite=args.overwrite,
                            option="--pred-dir")
    if args.lanes_dir:
        check_output_folder(args.lanes_dir, [f"{frame_name(p)}.json" for p in args.pcd], overwrite=args.overwrite,
                            option="--lanes-dir")
    model, _ = load_checkpoint(args.ckpt)
    predictor = NetworkPredictor(model, device=args.device, precision=args.precision)
    result = infer_clouds(predictor, args.pcd, pred_dir=args.pred_dir, overwrite=args.overwrite)
    if args.lanes_dir:
        head = {k: v for k, v in result.items() if k != "frames"}
        for stem, frame in result["frames"].items():
            atomic_write_text(Path(args.lanes_dir) / f"{stem}.json", json.dumps({**head, **frame}, indent=1) + "\n",
                              overwrite=args.overwrite)
    text = json.dumps(result, indent=1)
    if args.out:
        atomic_write_text(args.out, text + "\n", overwrite=args.overwrite)
        print(f"wrote {len(result['frames'])} frames to {args.out}")
    else:
        print(text)
    return 0
