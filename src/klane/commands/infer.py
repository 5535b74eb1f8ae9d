"""klane infer: lane predictions for raw point clouds, as lanes (polylines in metres) a planner can use."""

from __future__ import annotations

import argparse
import json
import os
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
    "time string of a K-Lane pc_<ts>.pcd, else the file name without .pcd), --lanes-dir one <name>.json per frame; klane evaluate --pred-dir scores either. "
    "--bag DRIVE --out OUT instead reads a ROS1/ROS2 drive as klane import-bag does and streams a new bag of its "
    "clouds and their predicted lanes (a MarkerArray, as klane export-bag --lanes) for RViz or Foxglove."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--ckpt", help="klane checkpoint or a zoo name (sim-drives) (or --model heuristic)")
    parser.add_argument(
        "--model",
        default="ckpt",
        choices=["ckpt", "heuristic"],
        help="ckpt (default): the --ckpt network; heuristic: the classical detector, no checkpoint",
    )
    parser.add_argument("pcd", nargs="*", help="point cloud files (.pcd)")
    parser.add_argument(
        "--bag",
        help="a ROS1 .bag, ROS2 bag folder or .mcap/.db3 drive instead of .pcd files: "
        "--out is then the new bag of clouds + lanes (never overwritten)",
    )
    parser.add_argument("--lidar-topic", default="/os_cloud_node/points", help="with --bag: the clouds' topic")
    parser.add_argument(
        "--format",
        choices=("ros1", "ros2-sqlite3", "ros2-mcap"),
        help="with --bag: the output bag's format (default: ros1 for --out ending in .bag, else ros2-mcap)",
    )
    parser.add_argument("--out", help="write the JSON here (default: print it); with --bag, the bag to write")
    parser.add_argument("--lanes-dir", help="also write one <name>.json lane file per cloud into this folder")
    parser.add_argument("--pred-dir", help="also write one prediction npz per cloud into this folder")
    parser.add_argument("--device", default=None, help="cpu | cuda (default: cuda when available)")
    parser.add_argument(
        "--precision",
        default="fp32",
        choices=PRECISIONS,
        help="fp32 (default) or bf16 / fp16 autocast (faster on GPUs; see docs/gpu.md)",
    )
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out file and prediction files")


def _predictor(args):
    if args.model == "heuristic":
        from klane.predict.predictor import HeuristicPredictor

        return HeuristicPredictor()
    if not args.ckpt:
        raise ValueError("give --ckpt CKPT (or --model heuristic)")
    from klane.models import load_checkpoint
    from klane.predict.network import NetworkPredictor

    model, _ = load_checkpoint(args.ckpt)
    return NetworkPredictor(model, device=args.device, precision=args.precision)


def _run_bag(args) -> int:
    import tempfile

    from klane.bag.infer import check_drive, infer_bag
    from klane.io import FrameRecord, write_pcd

    if args.pcd or args.pred_dir or args.lanes_dir:
        raise ValueError("--bag reads the clouds from the drive: leave out the .pcd files, --pred-dir and --lanes-dir")
    if not args.out:
        raise ValueError("--bag needs --out OUT, the bag of clouds and lanes to write")
    if not Path(args.bag).exists():
        raise FileNotFoundError(f"{args.bag}: drive not found (--bag)")
    if os.path.lexists(args.out):  # before the checkpoint loads
        raise FileExistsError(f"{args.out}: already exists; choose a new path (a bag is never overwritten)")
    check_drive(args.bag, args.lidar_topic)  # a damaged drive fails before the checkpoint loads
    predictor = _predictor(args)
    with tempfile.TemporaryDirectory(prefix="klane-infer-") as tmp:
        cloud = Path(tmp) / "pc_cloud.pcd"

        def predict(points):  # the predictors read a .pcd: one scratch file, rewritten per cloud
            write_pcd(cloud, points, data="binary", overwrite=True)
            return predictor.predict(FrameRecord(seq="", ts="cloud", split="unlabelled", paths={"pc": cloud}))

        result = infer_bag(
            args.bag, args.out, predict, predictor.name, fmt=args.format, lidar_topic=args.lidar_topic, progress=True
        )
    print(f"wrote {result.clouds} clouds and {result.lanes} lanes ({predictor.name}) to {result.path} ({result.fmt})")
    return 0


def run(args: argparse.Namespace) -> int:
    if args.bag:
        return _run_bag(args)
    if not args.pcd:
        raise ValueError("give point cloud files (.pcd), or --bag DRIVE")
    from klane.predict.split import infer_clouds

    if args.out:
        check_output_file(args.out, overwrite=args.overwrite, option="--out")
    if args.pred_dir:
        check_output_folder(
            args.pred_dir, [f"{frame_name(p)}.npz" for p in args.pcd], overwrite=args.overwrite, option="--pred-dir"
        )
    if args.lanes_dir:
        check_output_folder(
            args.lanes_dir, [f"{frame_name(p)}.json" for p in args.pcd], overwrite=args.overwrite, option="--lanes-dir"
        )
    predictor = _predictor(args)
    result = infer_clouds(predictor, args.pcd, pred_dir=args.pred_dir, overwrite=args.overwrite)
    if args.lanes_dir:
        head = {k: v for k, v in result.items() if k != "frames"}
        for stem, frame in result["frames"].items():
            atomic_write_text(
                Path(args.lanes_dir) / f"{stem}.json",
                json.dumps({**head, **frame}, indent=1) + "\n",
                overwrite=args.overwrite,
            )
    text = json.dumps(result, indent=1)
    if args.out:
        atomic_write_text(args.out, text + "\n", overwrite=args.overwrite)
        print(f"wrote {len(result['frames'])} frames to {args.out}")
    else:
        print(text)
    return 0
