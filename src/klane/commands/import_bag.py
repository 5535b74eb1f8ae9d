"""``klane import-bag BAG OUT``: a ROS bag's lidar and camera as a new K-Lane sequence (no ROS needed)."""

from __future__ import annotations

import argparse

from klane.commands.check import DEFAULT_MAX_POINTS_TEXT, parse_max_points

NAME = "import-bag"
HELP = "import a ROS1 .bag or ROS2 bag (sqlite3, mcap) as a new K-Lane sequence, ready to label in the app"
DESCRIPTION = (
    "Read PointCloud2 clouds and camera images from a ROS bag and write them as train/seq_N of a K-Lane tree, as "
    "the published pre-processor node does: ASCII pc_<ts>.pcd named by the cloud's stamp, the latest image stamped "
    "at or before each cloud as frontal_img_<ts>.jpg, the pillar tensor and the labelling BEV image, description, "
    "calibration and sensor files. A non-empty OUT is refused unless --append (a new sequence; nothing is "
    "overwritten). A failed import leaves OUT as it was."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from klane.bag import CAMERA_TOPIC, LIDAR_TOPIC

    parser.add_argument("bag", metavar="BAG", help="ROS1 .bag file, ROS2 bag folder, or .mcap / .db3 file")
    parser.add_argument("out", metavar="OUT", help="K-Lane tree to create (or to add to with --append)")
    parser.add_argument("--conditions", required=True, help="description.txt words, e.g. urban,daylight")
    parser.add_argument("--lidar-topic", default=LIDAR_TOPIC, help=f"PointCloud2 topic (default {LIDAR_TOPIC})")
    camera = parser.add_mutually_exclusive_group()
    camera.add_argument("--camera-topic", default=CAMERA_TOPIC, help=f"image topic (default {CAMERA_TOPIC})")
    camera.add_argument("--no-camera", action="store_true", help="import the lidar alone")
    parser.add_argument("--seq", type=int, help="sequence number (default: 1, or the next free one with --append)")
    parser.add_argument("--append", action="store_true", help="add a new sequence to an existing tree")
    parser.add_argument("--every", type=int, default=1, metavar="K", help="keep every K-th cloud (default 1)")
    parser.add_argument("--start", type=float, metavar="S", help="first second to import (from the bag's start)")
    parser.add_argument("--end", type=float, metavar="S", help="second to stop at (from the bag's start)")
    parser.add_argument(
        "--time-offset",
        default="0",
        metavar="SECONDS|start",
        help="whole seconds subtracted from stamps before naming files ('start': the first cloud's), for stamps "
        "whose seconds need more than K-Lane's 6 digits",
    )
    parser.add_argument(
        "--pcd-format",
        choices=("ascii", "binary", "binary_compressed"),
        default="ascii",
        help="point cloud encoding (default ascii, as the published recorder; binary is about 2x faster)",
    )
    parser.add_argument(
        "--max-points",
        type=parse_max_points,
        default=None,
        metavar="N",
        help=f"refuse a cloud of more than N points, as klane's readers do (default {DEFAULT_MAX_POINTS_TEXT}); a "
        "tree of larger clouds needs klane check --max-points N too",
    )
    parser.add_argument("--calib", help="calib_seq.txt to copy, or its 10 values fx,fy,px,py,roll,pitch,yaw,x,y,z")
    motion = parser.add_mutually_exclusive_group()
    motion.add_argument(
        "--pose-topic",
        metavar="TOPIC",
        help="tf2_msgs/TFMessage or nav_msgs/Odometry topic of the ego's poses (default /tf when the bag has it; "
        "else the ego motion is estimated from the clouds), written as the sequence's ego-motion sidecar",
    )
    motion.add_argument(
        "--no-ego-motion", action="store_true", help="write no ego-motion sidecar (and skip the estimation's time)"
    )
    parser.add_argument(
        "--field",
        action="append",
        default=[],
        metavar="NAME=SOURCE",
        help="read K-Lane field NAME from the cloud's field SOURCE, or 'zero' (e.g. reflectivity=zero); repeatable",
    )


def run(args: argparse.Namespace) -> int:
    import os

    from klane.bag import ImportConfig, import_bag
    from klane.outputs import probe_writable

    if not os.path.isfile(args.out):  # (a file for OUT: import_bag names it) a read-only or full folder fails first
        probe_writable(args.out, "OUT")
    config = ImportConfig(
        conditions=tuple(w for w in args.conditions.split(",") if w.strip()),
        lidar_topic=args.lidar_topic,
        camera_topic=None if args.no_camera else args.camera_topic,
        seq=args.seq,
        every=args.every,
        start_s=args.start,
        end_s=args.end,
        time_offset=args.time_offset if args.time_offset == "start" else _int_option("--time-offset", args.time_offset),
        calib=_calibration(args.calib),
        fields=tuple(_field(item) for item in args.field),
        append=args.append,
        pcd_format=args.pcd_format,
        pose_topic=args.pose_topic,
        ego_motion=not args.no_ego_motion,
        **({} if args.max_points is None else {"max_points": args.max_points}),
    )
    result = import_bag(args.bag, args.out, config, progress=True)
    print(f"imported {result.frames} frames into {result.seq_dir} ({result.sensor.points_per_frame} points a cloud)")
    if result.ego_motion:
        print(result.ego_motion)
    return 0


def _int_option(option: str, value: str) -> int:
    try:
        return int(value)
    except ValueError:
        raise ValueError(f"{option} {value!r}: expected whole seconds or 'start'") from None


def _calibration(value: str | None):
    from pathlib import Path

    from klane.io.text import parse_calib, read_calib

    if value is None:
        return None
    if Path(value).is_file():
        return read_calib(value)
    if "," not in value:  # a file name, not 10 values: say it does not exist rather than count its values
        raise FileNotFoundError(
            f"--calib {value}: no such file (expected a calib_seq.txt file or its 10 values "
            "fx,fy,px,py,roll,pitch,yaw,x,y,z)"
        )
    return parse_calib(value, "--calib")


def _field(item: str) -> tuple[str, str]:
    name, sep, source = item.partition("=")
    if not sep or not name or not source:
        raise ValueError(f"--field {item!r}: expected NAME=SOURCE (e.g. intensity=signal or reflectivity=zero)")
    return name, source
