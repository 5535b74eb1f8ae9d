"""``klane export-bag``: one sequence of a K-Lane (or K-Lane-Sim) tree as a ROS1 or ROS2 bag.

Each frame becomes a PointCloud2 in the Ouster driver's layout (organised as the .pcd's WIDTH x HEIGHT) and, when
the frame has a camera image, a CompressedImage holding the JPEG file byte for byte (or a raw rgb8 Image), both
stamped and logged at the frame's time string, on the topics the published pre-processor reads. ``klane
import-bag`` of the result gives the sequence back with byte-identical point clouds and images.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from klane import io as kio
from klane.bag.image import COMPRESSED, RAW, open_image
from klane.bag.importer import CAMERA_TOPIC, LIDAR_TOPIC
from klane.bag.writer import CLOUD, FORMATS, BagWriter, default_format
from klane.constants import PCD_FIELDS
from klane.io.files import read_regular
from klane.outputs import StagedSwap, probe_writable, staging_beside

log = logging.getLogger(__name__)

IMAGE_FORMATS = ("compressed", "raw")


@dataclass(frozen=True)
class ExportResult:
    """The bag written, its format, and how many clouds and images it holds."""

    path: Path
    fmt: str
    clouds: int
    images: int


def export_bag(
    root: str | os.PathLike,
    out: str | os.PathLike,
    seq: str | int | None = None,
    fmt: str | None = None,
    lidar_topic: str = LIDAR_TOPIC,
    camera_topic: str | None = CAMERA_TOPIC,
    image_format: str = "compressed",
    progress: bool = False,
) -> ExportResult:
    """Write sequence ``seq`` of the tree ``root`` as a bag at ``out`` (a file for ros1, a folder for ROS2).

    Args:
        seq: "seq_N" or N; may be left out when the tree has one sequence.
        fmt: "ros1", "ros2-sqlite3" or "ros2-mcap" (default: ros1 when ``out`` ends in .bag, else ros2-mcap).
        camera_topic: None leaves the images out.
        image_format: "compressed" (the JPEG files as they are) or "raw" (decoded to sensor_msgs/Image rgb8).

    Raises:
        FileExistsError: ``out`` exists (never overwritten).
        ValueError: unknown sequence or format, a sequence without point clouds, an unreadable frame file.
    """
    out = Path(out)
    fmt = fmt or default_format(out)
    if fmt not in FORMATS:
        raise ValueError(f"--format {fmt!r}; choose from {', '.join(FORMATS)}")
    if image_format not in IMAGE_FORMATS:
        raise ValueError(f"--image-format {image_format!r}; choose from {', '.join(IMAGE_FORMATS)}")
    index = kio.DatasetIndex(root, strict=False)
    seq = _pick_sequence(index, seq)
    frames = [f for f in index.frames if f.seq == seq and f.has("pc")]
    if not frames:
        raise ValueError(f"{index.sequence_dir(seq)}: no point clouds to export")
    swap = StagedSwap(out.parent, staging_beside(out, "export-bag"), "klane export-bag")
    swap.recover()  # a killed export's partial bag
    if os.path.lexists(out):
        raise FileExistsError(f"{out}: already exists; choose a new path (a bag is never overwritten)")
    if not out.parent.is_dir():
        raise FileNotFoundError(f"{out.parent}: folder not found")
    probe_writable(out.parent, "OUT", out)
    with swap:  # an error while writing removes the partial bag
        staged = swap.start((out.name,))
        images = _write_bag(staged / out.name, out, fmt, frames, lidar_topic, camera_topic, image_format, progress)
        swap.finish(replace=False)
    return ExportResult(out, fmt, len(frames), images)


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


def _write_bag(path: Path, shown: Path, fmt: str, frames, lidar_topic, camera_topic, image_format: str, progress: bool) -> int:
    from tqdm import tqdm

    images = 0
    with BagWriter(path, fmt, shown=shown) as bag:
        bag.topic(lidar_topic, CLOUD)
        if camera_topic is not None:
            bag.topic(camera_topic, COMPRESSED if image_format == "compressed" else RAW)
        for frame in tqdm(frames, desc="klane export-bag", unit="frame", disable=None if progress else True):
            stamp = int(frame.ts[:6]) * 1_000_000_000 + int(frame.ts[6:])
            if camera_topic is not None and frame.has("frontal_img"):
                bag.write(camera_topic, stamp, _image_message(bag, stamp, frame.paths["frontal_img"], image_format))
                images += 1
            bag.write(lidar_topic, stamp, _cloud_message(bag, stamp, frame.paths["pc"]))
    return images


def _cloud_message(bag: BagWriter, stamp: int, path: Path):
    header = kio.read_pcd_header(path)
    points = kio.read_pcd(path)
    missing = [name for name in PCD_FIELDS if name not in points.dtype.names]
    if missing:
        raise ValueError(f"{path}: missing field(s) {', '.join(missing)}; expected {' '.join(PCD_FIELDS)}")
    width, height = (header.width, header.height) if header.width * header.height == len(points) else (len(points), 1)
    return bag.ouster_cloud(stamp, points, width, height)


def _image_message(bag: BagWriter, stamp: int, path: Path, image_format: str):
    data = read_regular(path)
    if image_format == "compressed":
        return bag.compressed_image(stamp, data)
    with open_image(data, str(path)) as img:
        rgb = np.asarray(img.convert("RGB"))
    return bag.raw_image(stamp, rgb, "rgb8")
