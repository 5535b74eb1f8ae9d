"""``klane export-bag ROOT OUT``: one sequence of a K-Lane tree as a ROS1 or ROS2 bag (no ROS needed)."""

from __future__ import annotations

import argparse

NAME = "export-bag"
HELP = "write one sequence of a K-Lane (or K-Lane-Sim) tree as a ROS1 .bag or a ROS2 bag (sqlite3, mcap)"
DESCRIPTION = (
    "Write the point clouds (PointCloud2, Ouster layout) and camera JPEGs (CompressedImage) of one sequence as a "
    "bag, stamped by the frames' time strings, on the topics klane import-bag and the published pre-processor "
    "read; for replaying synthetic drives in ROS tools. With calib_seq.txt, /tf_static places the camera in the "
    "lidar frame and a CameraInfo goes beside each image; --lanes adds each frame's lanes as a MarkerArray for "
    "RViz or Foxglove. OUT is never overwritten."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from klane.bag import CAMERA_TOPIC, LIDAR_TOPIC
    from klane.bag.exporter import EXPORT_FORMATS, LANES_TOPIC

    parser.add_argument("root", metavar="ROOT", help="K-Lane tree")
    parser.add_argument("out", metavar="OUT", help="bag to create: a .bag file (ros1) or a folder (ROS2)")
    parser.add_argument("--seq", help="sequence (N or seq_N); needed when the tree has several")
    parser.add_argument(
        "--format",
        choices=EXPORT_FORMATS,
        help="default: ros1 for OUT ending in .bag, else ros2-mcap; foxglove: one native Foxglove "
        ".mcap file (PointCloud, SceneUpdate lanes, camera; pip install 'klane[foxglove]'); rerun: "
        "a rerun .rrd recording (pip install 'klane[rerun]')",
    )
    parser.add_argument("--lidar-topic", default=LIDAR_TOPIC, help=f"default {LIDAR_TOPIC}")
    camera = parser.add_mutually_exclusive_group()
    camera.add_argument("--camera-topic", default=CAMERA_TOPIC, help=f"default {CAMERA_TOPIC}")
    camera.add_argument("--no-camera", action="store_true", help="leave the images out")
    parser.add_argument(
        "--image-format", choices=("compressed", "raw"), default="compressed", help="CompressedImage or raw Image"
    )
    parser.add_argument(
        "--lanes",
        metavar="labels|PRED_DIR",
        help="add each frame's lanes (LINE_STRIP markers coloured by lane id): 'labels', or a "
        "prediction folder of <ts>.npz or <ts>.json (klane infer --pred-dir / --lanes-dir)",
    )
    parser.add_argument("--lanes-topic", default=LANES_TOPIC, help=f"MarkerArray topic (default {LANES_TOPIC})")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from klane.bag import export_bag
    from klane.outputs import probe_writable

    probe_writable(Path(args.out).parent, "OUT", args.out)  # a read-only or full folder fails before the work
    result = export_bag(
        args.root,
        args.out,
        seq=args.seq,
        fmt=args.format,
        lidar_topic=args.lidar_topic,
        camera_topic=None if args.no_camera else args.camera_topic,
        image_format=args.image_format,
        progress=True,
        lanes=args.lanes,
        lanes_topic=args.lanes_topic,
    )
    with_lanes = f", {result.lanes} lanes on {args.lanes_topic}" if args.lanes else ""
    print(f"wrote {result.clouds} clouds{with_lanes} and {result.images} images to {result.path} ({result.fmt})")
    return 0
