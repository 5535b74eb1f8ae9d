"""``klane export-bag``: one sequence of a K-Lane (or K-Lane-Sim) tree as a ROS1 or ROS2 bag.

Each frame becomes a PointCloud2 in the Ouster driver's layout (organised as the .pcd's WIDTH x HEIGHT) and, when
the frame has a camera image, a CompressedImage holding the JPEG file byte for byte (or a raw rgb8 Image), both
stamped and logged at the frame's time string, on the topics the published pre-processor reads. ``klane
import-bag`` of the result gives the sequence back with byte-identical point clouds and images.

For viewers (Foxglove, RViz): ``/tf_static`` places the camera in the lidar frame and a CameraInfo goes beside each
image (from calib_seq.txt), and ``lanes="labels"`` or a prediction folder adds a MarkerArray of the frame's lanes
at each cloud's stamp (klane.bag.lanes).
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from klane import io as kio
from klane.bag.foxglove import FOXGLOVE, require_foxglove, write_foxglove
from klane.bag.image import COMPRESSED, RAW, jpeg_size, open_image
from klane.bag.importer import CAMERA_TOPIC, LIDAR_TOPIC
from klane.bag.lanes import LaneSource, camera_info_topic, camera_pose, lane_colour, lane_heights, quaternion
from klane.bag.rerun import RERUN, require_rerun, write_rerun
from klane.bag.writer import CAMERA_INFO, CLOUD, FORMATS, MARKERS, TF, BagWriter, default_format
from klane.constants import PCD_FIELDS
from klane.errors import InputError
from klane.io.files import read_regular
from klane.io.poses import poses_path, read_poses
from klane.outputs import StagedSwap, probe_writable, staging_beside

log = logging.getLogger(__name__)

IMAGE_FORMATS = ("compressed", "raw")
LANES_TOPIC = "/klane/lanes"
EXPORT_FORMATS = (*FORMATS, FOXGLOVE, RERUN)  # native viewer files: the foxglove and rerun extras
FOXGLOVE_COMPRESS = True  # zstd chunks; the tests turn it off to read the file without zstandard
TF_STATIC = "/tf_static"
TF_TOPIC = "/tf"  # the ego's poses (the sequence's ego-motion sidecar), odom -> os_sensor
ODOM_FRAME = "odom"
LIDAR_FRAME = "os_sensor"
CAMERA_FRAME = "camera"  # the optical frame (z forward, x right, y down) the images and CameraInfo are in


@dataclass(frozen=True)
class ExportResult:
    """The bag written, its format, and how many clouds and images it holds."""

    path: Path
    fmt: str
    clouds: int
    images: int
    lanes: int = 0  # LINE_STRIP markers written (all frames)


def export_bag(
    root: str | os.PathLike,
    out: str | os.PathLike,
    seq: str | int | None = None,
    fmt: str | None = None,
    lidar_topic: str = LIDAR_TOPIC,
    camera_topic: str | None = CAMERA_TOPIC,
    image_format: str = "compressed",
    progress: bool = False,
    lanes: str | os.PathLike | None = None,
    lanes_topic: str = LANES_TOPIC,
) -> ExportResult:
    """Write sequence ``seq`` of the tree ``root`` as a bag at ``out`` (a file for ros1, a folder for ROS2).

    Args:
        seq: "seq_N" or N; may be left out when the tree has one sequence.
        fmt: "ros1", "ros2-sqlite3" or "ros2-mcap" (default: ros1 when ``out`` ends in .bag, else ros2-mcap), or
            "foxglove": one native Foxglove .mcap file (needs ``pip install 'klane[foxglove]'``), "rerun": a
            rerun .rrd recording (``pip install 'klane[rerun]'``).
        camera_topic: None leaves the images out.
        image_format: "compressed" (the JPEG files as they are) or "raw" (decoded to sensor_msgs/Image rgb8).
        lanes: "labels" or a prediction folder (<ts>.npz or <ts>.json polylines): a MarkerArray on
            ``lanes_topic`` at each cloud's stamp, namespace "labels" or the folder's name. None: no lanes.

    Raises:
        FileExistsError: ``out`` exists (never overwritten).
        ValueError: unknown sequence or format, a sequence without point clouds, an unreadable frame file.
        InputError: ``lanes`` neither "labels" nor a folder, or frames without a prediction file there.
    """
    out = Path(out)
    fmt = fmt or default_format(out)
    _check_formats(fmt, image_format)
    index = kio.DatasetIndex(root, strict=False)
    seq = _pick_sequence(index, seq)
    frames = [f for f in index.frames if f.seq == seq and f.has("pc")]
    if not frames:
        raise ValueError(f"{index.sequence_dir(seq)}: no point clouds to export")
    source = None if lanes is None else LaneSource(lanes)
    if source is not None:
        source.check(frames)
    calib = index.calibration(seq)
    poses = read_poses(poses_path(index.root, seq))  # the ego-motion sidecar, as /tf (klane.io.poses)
    swap = StagedSwap(out.parent, staging_beside(out, "export-bag"), "klane export-bag")
    swap.recover()  # a killed export's partial bag
    if os.path.lexists(out):
        raise FileExistsError(f"{out}: already exists; choose a new path (a bag is never overwritten)")
    if not out.parent.is_dir():
        raise FileNotFoundError(f"{out.parent}: folder not found")
    probe_writable(out.parent, "OUT", out)
    with swap:  # an error while writing removes the partial bag
        staged = swap.start((out.name,))
        if fmt == RERUN:
            images, markers = _write_rerun(staged / out.name, frames, camera_topic is not None, progress, source, calib)
        elif fmt == FOXGLOVE:
            images, markers = _write_foxglove(
                staged / out.name, frames, lidar_topic, camera_topic, progress, source, lanes_topic, calib
            )
        else:
            images, markers = _write_bag(
                staged / out.name,
                out,
                fmt,
                frames,
                lidar_topic,
                camera_topic,
                image_format,
                progress,
                source,
                lanes_topic,
                calib,
                poses,
            )
        swap.finish(replace=False)
    return ExportResult(out, fmt, len(frames), images, markers)


def _check_formats(fmt: str, image_format: str) -> None:
    """``fmt`` and ``image_format`` known, the writer ``fmt`` needs installed, and the pair possible, or the error
    saying which is not."""
    if fmt not in EXPORT_FORMATS:
        raise ValueError(f"--format {fmt!r}; choose from {', '.join(EXPORT_FORMATS)}")
    if image_format not in IMAGE_FORMATS:
        raise ValueError(f"--image-format {image_format!r}; choose from {', '.join(IMAGE_FORMATS)}")
    if fmt == FOXGLOVE:
        try:
            require_foxglove()
        except ImportError as exc:
            raise InputError(str(exc)) from None
    if fmt == RERUN:
        try:
            require_rerun()
        except ImportError as exc:
            raise InputError(str(exc)) from None
    if fmt in (FOXGLOVE, RERUN) and image_format != "compressed":
        raise InputError(f"--format {fmt} writes the camera JPEGs as they are; leave out --image-format raw")


def _pick_sequence(index: kio.DatasetIndex, seq: str | int | None) -> str:
    if seq is None:
        if len(index.sequences) != 1:
            raise ValueError(
                f"{index.root}: has {len(index.sequences)} sequences ({', '.join(index.sequences) or 'none'}); "
                "pick one with --seq N"
            )
        return index.sequences[0]
    name = str(seq) if str(seq).startswith("seq_") else f"seq_{seq}"
    if name not in index.sequences:
        raise ValueError(f"{index.root}: no sequence {name}; it has {', '.join(index.sequences) or 'none'}")
    return name


def _write_bag(
    path: Path,
    shown: Path,
    fmt: str,
    frames,
    lidar_topic,
    camera_topic,
    image_format: str,
    progress: bool,
    source: LaneSource | None,
    lanes_topic: str,
    calib,
    poses=None,
) -> tuple[int, int]:
    from tqdm import tqdm

    images = markers = 0
    info_topic = camera_info_topic(camera_topic) if camera_topic is not None and calib is not None else None
    with BagWriter(path, fmt, shown=shown) as bag:
        bag.topic(lidar_topic, CLOUD)
        if camera_topic is not None:
            bag.topic(camera_topic, COMPRESSED if image_format == "compressed" else RAW)
        if info_topic is not None:
            bag.topic(info_topic, CAMERA_INFO)
        if source is not None:
            bag.topic(lanes_topic, MARKERS)
        if calib is not None:
            bag.topic(TF_STATIC, TF, latched=True)
            rotation, translation = camera_pose(calib)
            first = min(_stamp(f.ts) for f in frames)
            bag.write(
                TF_STATIC,
                first,
                bag.transforms(first, [(LIDAR_FRAME, CAMERA_FRAME, translation, quaternion(rotation))]),
            )
        if poses:
            bag.topic(TF_TOPIC, TF)
        for frame in tqdm(frames, desc="klane export-bag", unit="frame", disable=None if progress else True):
            stamp = _stamp(frame.ts)
            if poses and frame.ts in poses:
                x, y, yaw = poses[frame.ts]
                quat = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
                bag.write(TF_TOPIC, stamp, bag.transforms(stamp, [(ODOM_FRAME, LIDAR_FRAME, (x, y, 0.0), quat)]))
            if camera_topic is not None and frame.has("frontal_img"):
                msg, size = _image_message(bag, stamp, frame.paths["frontal_img"], image_format)
                bag.write(camera_topic, stamp, msg)
                if info_topic is not None:
                    bag.write(
                        info_topic,
                        stamp,
                        bag.camera_info(stamp, calib.fx, calib.fy, calib.px, calib.py, *size, frame_id=CAMERA_FRAME),
                    )
                images += 1
            msg, points = _cloud_message(bag, stamp, frame.paths["pc"])
            bag.write(lidar_topic, stamp, msg)
            if source is not None:
                strips = _lane_strips(source.lanes(frame) or [], points)
                bag.write(lanes_topic, stamp, bag.lane_markers(stamp, source.name, strips, LIDAR_FRAME))
                markers += len(strips)
    return images, markers


def _strips_of(source: LaneSource | None):
    """(frame, points) -> the frame's lane strips over its cloud (None without a lane source): the viewers' writers'
    lane callback."""

    def strips_of(frame, points):
        return None if source is None else _lane_strips(source.lanes(frame) or [], points)

    return strips_of


def _write_foxglove(
    path: Path, frames, lidar_topic, camera_topic, progress: bool, source: LaneSource | None, lanes_topic: str, calib
) -> tuple[int, int]:
    info_topic = camera_info_topic(camera_topic) if camera_topic is not None and calib is not None else None
    return write_foxglove(
        path,
        frames,
        lambda f: _stamp(f.ts),
        lambda f: _read_points(f.paths["pc"])[0],
        _strips_of(source),
        lidar_topic,
        camera_topic,
        info_topic,
        lanes_topic,
        calib,
        None if calib is None else camera_pose(calib),
        LIDAR_FRAME,
        CAMERA_FRAME,
        progress,
        compress=FOXGLOVE_COMPRESS,
    )


def _write_rerun(path: Path, frames, camera: bool, progress: bool, source: LaneSource | None, calib) -> tuple[int, int]:
    return write_rerun(
        path,
        frames,
        lambda f: _stamp(f.ts),
        lambda f: _read_points(f.paths["pc"])[0],
        _strips_of(source),
        camera,
        calib,
        None if calib is None else camera_pose(calib),
        progress,
    )


def _stamp(ts: str) -> int:
    return int(ts[:6]) * 1_000_000_000 + int(ts[6:])


def _lane_strips(lanes, points: np.ndarray) -> list[tuple[int, np.ndarray, tuple]]:
    """(lane id, (N, 3) points with the road's height under them, colour) per lane."""
    xyz = np.stack([points["x"], points["y"], points["z"]], axis=1).astype(np.float64)
    strips = []
    for lane in lanes:
        xy = np.asarray(lane.points, dtype=np.float64).reshape(-1, 2)
        z = lane_heights(xyz, xy)
        strips.append((lane.id, np.column_stack([xy, z]), lane_colour(lane.id)))
    return strips


def _cloud_message(bag: BagWriter, stamp: int, path: Path):
    points, width, height = _read_points(path)
    return bag.ouster_cloud(stamp, points, width, height), points


def _read_points(path: Path):
    header = kio.read_pcd_header(path)
    points = kio.read_pcd(path)
    missing = [name for name in PCD_FIELDS if name not in points.dtype.names]
    if missing:
        raise ValueError(f"{path}: missing field(s) {', '.join(missing)}; expected {' '.join(PCD_FIELDS)}")
    width, height = (header.width, header.height) if header.width * header.height == len(points) else (len(points), 1)
    return points, width, height


def _image_message(bag: BagWriter, stamp: int, path: Path, image_format: str):
    """The image message and the picture's (width, height)."""
    data = read_regular(path)
    if image_format == "compressed":
        return bag.compressed_image(stamp, data), jpeg_size(data, str(path))
    with open_image(data, str(path)) as img:
        rgb = np.asarray(img.convert("RGB"))
    return bag.raw_image(stamp, rgb, "rgb8"), (rgb.shape[1], rgb.shape[0])
