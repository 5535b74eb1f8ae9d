"""``klane infer --bag``: predict every cloud of a drive and stream a bag of the clouds and their lanes.

The drive is read as ``klane import-bag`` reads it (klane.bag.reader, the same --lidar-topic and --field rules);
each cloud goes to ``predict(points) -> prediction`` ({"conf", "cls"}, klane.io.prediction) and is written, with a
MarkerArray of the prediction's lanes (klane.bag.lanes, as ``klane export-bag --lanes``), into a new bag, one
frame at a time: memory does not grow with the drive. The output is staged beside OUT and moved into place
complete. No torch here: the command passes the predictor in.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from klane.bag.cloud import cloud_points
from klane.bag.exporter import LANES_TOPIC, LIDAR_FRAME, _lane_strips
from klane.bag.importer import LIDAR_TOPIC, _require_topic
from klane.bag.reader import BagSource, stamp_ns
from klane.bag.writer import CLOUD, FORMATS, MARKERS, BagWriter, default_format
from klane.io.lanes import prediction_runs
from klane.outputs import StagedSwap, probe_writable, staging_beside


def check_drive(bag: str | os.PathLike, lidar_topic: str = LIDAR_TOPIC) -> int:
    """Open the drive and check its lidar topic (cheap: the bag's index); returns its cloud count. ValueError
    naming the bag otherwise, before a checkpoint is loaded."""
    with BagSource(bag) as source:
        _require_topic(source, lidar_topic, (CLOUD,), "lidar", "--lidar-topic")
        return source.topics[lidar_topic].count


@dataclass(frozen=True)
class InferBagResult:
    """The bag written, its format, the clouds predicted and the lanes drawn."""

    path: Path
    fmt: str
    clouds: int
    lanes: int


def infer_bag(
    bag: str | os.PathLike,
    out: str | os.PathLike,
    predict: Callable[[np.ndarray], dict],
    name: str,
    fmt: str | None = None,
    lidar_topic: str = LIDAR_TOPIC,
    lanes_topic: str = LANES_TOPIC,
    fields: Mapping[str, str] | None = None,
    progress: bool = False,
) -> InferBagResult:
    """Predict every cloud on ``lidar_topic`` of ``bag`` and write them with their lanes into a new bag ``out``.

    Raises:
        FileExistsError: ``out`` exists. ValueError: an unreadable bag or message (named), a missing topic.
    """
    from tqdm import tqdm

    out = Path(out)
    fmt = fmt or default_format(out)
    if fmt not in FORMATS:
        raise ValueError(f"--format {fmt!r}; choose from {', '.join(FORMATS)}")
    swap = StagedSwap(out.parent, staging_beside(out, "infer-bag"), "klane infer --bag")
    swap.recover()
    if os.path.lexists(out):
        raise FileExistsError(f"{out}: already exists; choose a new path (a bag is never overwritten)")
    if not out.parent.is_dir():
        raise FileNotFoundError(f"{out.parent}: folder not found")
    probe_writable(out.parent, "--out", out)
    clouds = lanes = 0
    with BagSource(bag) as source:
        _require_topic(source, lidar_topic, (CLOUD,), "lidar", "--lidar-topic")
        total = source.topics[lidar_topic].count
        with swap:
            staged = swap.start((out.name,))
            with BagWriter(staged / out.name, fmt) as writer:
                writer.topic(lidar_topic, CLOUD)
                writer.topic(lanes_topic, MARKERS)
                bar = tqdm(total=total, desc="klane infer", unit="cloud", disable=None if progress else True)
                try:
                    for topic, msgtype, log_ns, raw in source.messages([lidar_topic]):
                        msg = source.decode(raw, msgtype, topic, log_ns)
                        cloud = cloud_points(msg, lidar_topic, dict(fields or {}))
                        stamp = stamp_ns(msg)
                        strips = _lane_strips(prediction_runs(predict(cloud.points)), cloud.points)
                        writer.write(
                            lidar_topic, log_ns, writer.ouster_cloud(stamp, cloud.points, cloud.width, cloud.height)
                        )
                        writer.write(lanes_topic, log_ns, writer.lane_markers(stamp, name, strips, LIDAR_FRAME))
                        clouds += 1
                        lanes += len(strips)
                        bar.update()
                finally:
                    bar.close()
            swap.finish(replace=False)
    return InferBagResult(out, fmt, clouds, lanes)
