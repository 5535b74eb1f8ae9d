"""``klane import-bag``: a ROS bag's lidar clouds and camera images as a new K-Lane sequence, streaming.

What the published pre-processor node (annotation/src/pc_pre_processor) does, without ROS:
1. clouds (sensor_msgs/PointCloud2) are written as ``pc_<ts>.pcd`` in ASCII, x y z intensity reflectivity, with
   ``<ts>`` the header stamp as 6 digits of seconds and 9 of nanoseconds;
2. each cloud gets the latest camera image stamped at or before it (clouds before the first image are skipped)
   as ``frontal_img_<ts>.jpg``;
3. the pillar tensor and the labelling BEV image of every frame are written too, with description.txt,
   calib_seq.txt and sensor.txt, so the app can label the sequence at once.
Any lidar and camera: a cloud keeps its point count and organised layout, an image its size.
"""

from __future__ import annotations

import logging
import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from klane.bag.cloud import ZERO, cloud_points
from klane.bag.image import IMAGE_TYPES, image_jpeg
from klane.bag.motion import EgoMotion
from klane.bag.pairing import ImagePairer, Paired
from klane.bag.reader import BagSource, stamp_ns
from klane.bag.tree import (
    SequenceWriter,
    existing_time_strings,
    most_common,
    nominal_calibration,
    recover_import,
    target_sequence,
)
from klane.bag.writer import CLOUD
from klane.constants import PCD_FIELDS
from klane.io.pcd_header import DEFAULT_MAX_POINTS
from klane.io.sensor import SensorSpec
from klane.io.text import Calibration, parse_description

log = logging.getLogger(__name__)

LIDAR_TOPIC = "/os_cloud_node/points"
CAMERA_TOPIC = "/camera/image_color/compressed"
_LOOKBACK_NS = 2_000_000_000  # images read before --start, so the first clouds have one
_NS = 1_000_000_000
PCD_FORMATS = ("ascii", "binary", "binary_compressed")
MAX_OFFSET_S = 2**32  # --start / --end: a ROS time's seconds are a uint32


@dataclass(frozen=True)
class ImportConfig:
    """What to import and how.

    Attributes:
        conditions: description.txt words of the sequence (e.g. ("urban", "daylight")).
        lidar_topic: PointCloud2 topic.
        camera_topic: CompressedImage or Image topic; None imports the lidar alone.
        seq: sequence number (default: 1 in a new tree, the next free one with ``append``).
        every: keep every k-th cloud.
        start_s, end_s: import clouds logged in [start_s, end_s) seconds after the bag's first message.
        time_offset: whole seconds subtracted from every stamp before naming (``"start"``: the first cloud's).
        calib: calib_seq.txt values (default: a nominal calibration to refine in the app).
        fields: K-Lane field -> the cloud's field name, or "zero" (e.g. (("reflectivity", "zero"),)).
        append: add a sequence to an existing tree (never overwrites).
        pcd_format: "ascii" (the recorder's, default), "binary" or "binary_compressed" (faster, smaller).
        max_points: a cloud with more points is refused (the import fails, naming it), as klane's readers refuse
            such a .pcd; None: no limit.
        pose_topic: a tf2_msgs/TFMessage or nav_msgs/Odometry topic with the ego's poses (default: ``/tf`` when the
            bag has it); without one the ego motion is estimated from the clouds (klane.bag.motion).
        ego_motion: write the ego-motion sidecar (klane.io.poses); False skips it (and the estimation's time).
    """

    conditions: tuple[str, ...]
    lidar_topic: str = LIDAR_TOPIC
    camera_topic: str | None = CAMERA_TOPIC
    seq: int | None = None
    every: int = 1
    start_s: float | None = None
    end_s: float | None = None
    time_offset: int | str = 0
    calib: Calibration | None = None
    fields: tuple[tuple[str, str], ...] = ()
    append: bool = False
    pcd_format: str = "ascii"
    max_points: int | None = DEFAULT_MAX_POINTS
    pose_topic: str | None = None
    ego_motion: bool = True

    def __post_init__(self):
        object.__setattr__(self, "conditions", tuple(self.conditions))
        words = parse_description(",".join(self.conditions), "--conditions")
        if not words:
            raise ValueError("--conditions: expected comma-separated words such as urban,daylight")
        if self.every < 1:
            raise ValueError(f"--every {self.every}: expected a positive integer")
        for option, value in (("--start", self.start_s), ("--end", self.end_s)):
            if value is not None and not (isinstance(value, (int, float)) and 0 <= value <= MAX_OFFSET_S):
                raise ValueError(
                    f"{option} {value}: expected seconds after the bag's first message, 0 to {MAX_OFFSET_S} "
                    "(a ROS time has 32 bits of seconds)"
                )
        if self.start_s is not None and self.end_s is not None and self.end_s <= self.start_s:
            raise ValueError(f"--end {self.end_s} is not after --start {self.start_s}")
        if not (self.time_offset == "start" or (isinstance(self.time_offset, int) and self.time_offset >= 0)):
            raise ValueError(f"--time-offset {self.time_offset!r}: expected whole seconds >= 0 or 'start'")
        if self.max_points is not None and self.max_points < 1:
            raise ValueError(f"--max-points {self.max_points}: expected a positive number of points")
        if self.pcd_format not in PCD_FORMATS:
            raise ValueError(f"--pcd-format {self.pcd_format!r}; choose from {', '.join(PCD_FORMATS)}")
        for name, _ in self.fields:
            if name not in PCD_FIELDS:
                raise ValueError(f"--field {name}=...: expected one of {', '.join(PCD_FIELDS)}")


@dataclass
class ImportResult:
    """What an import wrote: the sequence folder, frame count, its sensor and what was skipped, with why."""

    seq_dir: Path
    frames: int
    sensor: SensorSpec
    skipped: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    ego_motion: str = ""  # where the ego-motion sidecar's poses came from (klane.bag.motion), "" without one


@dataclass
class _Progress:
    """Counters of one import (a few numbers per distinct cloud size: bounded)."""

    bag: Path
    frames: int = 0
    skipped: Counter = field(default_factory=Counter)
    point_counts: Counter = field(default_factory=Counter)
    camera_sizes: Counter = field(default_factory=Counter)
    out_of_order: int = 0
    last_stamp: int | None = None
    offset_s: int | None = None
    motion: EgoMotion | None = None


def import_bag(bag: str | os.PathLike, out: str | os.PathLike, config: ImportConfig, progress: bool = False):
    """Import ``bag`` as a new sequence of the K-Lane tree ``out``; returns an :class:`ImportResult`.

    Raises:
        FileExistsError: ``out`` is not empty (without ``append``) or the sequence exists.
        FileNotFoundError: the bag does not exist.
        ValueError: the bag is not readable, lacks a topic, has a cloud without a needed field, a stamp that does
            not fit K-Lane's time string, ... (one line naming the bag or topic); nothing is left in ``out``.
    """
    out = Path(out)
    recover_import(out)  # what a killed import left: rerunning the same command after a kill just works
    seq, _ = target_sequence(out, config.seq, config.append)
    with BagSource(bag) as source:
        _require_topic(source, config.lidar_topic, (CLOUD,), "lidar", "--lidar-topic")
        if config.camera_topic is not None:
            _require_topic(source, config.camera_topic, IMAGE_TYPES, "camera", "--camera-topic")
        motion = EgoMotion.for_bag(source, config.pose_topic, estimate=True) if config.ego_motion else None
        existing = existing_time_strings(out)
        writer = SequenceWriter(out, seq, config.pcd_format)
        try:
            writer.begin(config.conditions)
            state = _stream(source, writer, config, existing, progress, motion)
            result = _commit(source, writer, config, state)
        except BaseException:
            writer.rollback()
            raise
    for note in result.notes:
        log.warning("%s", note)
    return result


def _require_topic(source: BagSource, topic: str, types: tuple[str, ...], what: str, option: str) -> None:
    info = source.topics.get(topic)
    if info is None:
        candidates = [f"{t} ({i.msgtype})" for t, i in sorted(source.topics.items()) if i.msgtype in types]
        hint = f"{what} topics in the bag: {', '.join(candidates)}" if candidates else f"it has no {types[0]} topic"
        extra = "; or --no-camera" if what == "camera" else ""
        raise ValueError(f"{source.path}: no topic {topic!r} ({what}, {option}); {hint}{extra}")
    if info.msgtype not in types:
        raise ValueError(f"{source.path}: topic {topic} has type {info.msgtype}, expected {' or '.join(types)}")
    source.check_digest(topic)


def _stream(
    source: BagSource, writer: SequenceWriter, config: ImportConfig, existing: set, progress: bool, motion=None
):
    from tqdm import tqdm

    start_ns = None if config.start_s is None else source.start_ns + round(config.start_s * _NS)
    stop_ns = None if config.end_s is None else source.start_ns + round(config.end_s * _NS)
    read_from = None if start_ns is None else max(source.start_ns, start_ns - _LOOKBACK_NS)
    topics = [config.lidar_topic] + ([config.camera_topic] if config.camera_topic else [])
    topics += motion.topics if motion is not None else []
    pairer = ImagePairer()
    state = _Progress(source.path, motion=motion)
    clouds = 0
    total = source.topics[config.lidar_topic].count
    bar = tqdm(total=total, desc="klane import-bag", unit="cloud", disable=None if progress else True)
    try:
        for topic, msgtype, log_ns, raw in source.messages(topics, read_from, stop_ns):
            decided: list[Paired] = []
            if motion is not None and topic in motion.topics:
                motion.on_message(topic, source.decode(raw, msgtype, topic, log_ns))
                continue
            if topic == config.camera_topic:
                msg = source.decode(raw, msgtype, topic, log_ns)
                decided = pairer.add_image(stamp_ns(msg), (msgtype, msg))
            else:
                bar.update()
                if start_ns is not None and log_ns < start_ns:
                    continue
                clouds += 1
                if (clouds - 1) % config.every:
                    continue
                _check_size(source.declared_points(raw), source, config, log_ns)  # before a 1 GB cloud decodes
                msg = source.decode(raw, msgtype, topic, log_ns)
                _check_size(int(msg.width) * int(msg.height), source, config, log_ns)
                if config.camera_topic is None:
                    decided = [Paired(stamp_ns(msg), msg, None, None)]
                else:
                    decided = pairer.add_cloud(stamp_ns(msg), msg)
            for paired in decided:
                _write(paired, writer, config, existing, state)
        for paired in pairer.finish():
            _write(paired, writer, config, existing, state)
    finally:
        bar.close()
    return state


def _check_size(points: int | None, source: BagSource, config: ImportConfig, log_ns: int) -> None:
    """Refuse a cloud klane's readers would refuse (``--max-points``): from the message's header before it is
    decoded, and again (the decoded width x height) before it is converted."""
    if points is not None and config.max_points is not None and points > config.max_points:
        raise ValueError(
            f"{source.path}: {config.lidar_topic} cloud at {(log_ns - source.start_ns) / _NS:.3f} s has {points} "
            f"points, more than --max-points {config.max_points} (klane's readers refuse such a .pcd); pass "
            "--max-points N to import it"
        )


def _write(paired: Paired, writer: SequenceWriter, config: ImportConfig, existing: set, state: _Progress) -> None:
    if paired.reason:
        state.skipped[paired.reason] += 1
        return
    stamp = paired.cloud_stamp_ns
    if state.last_stamp is not None and stamp < state.last_stamp:
        state.out_of_order += 1
    state.last_stamp = stamp if state.last_stamp is None else max(state.last_stamp, stamp)
    ts = _time_string(stamp, config, state)
    if ts in existing or writer.has(ts):
        state.skipped["duplicate_stamp"] += 1
        return
    try:
        cloud = cloud_points(paired.cloud, config.lidar_topic, dict(config.fields))
        jpeg = size = None
        if paired.image is not None:
            msgtype, image = paired.image
            jpeg, size = image_jpeg(image, msgtype, config.camera_topic)
    except ValueError as exc:
        raise ValueError(f"{state.bag}: {exc}") from None
    if len(cloud.points) == 0:
        state.skipped["empty_cloud"] += 1
        return
    if size is not None:
        state.camera_sizes[size] += 1
    writer.write_frame(ts, cloud, jpeg)
    if state.motion is not None:
        state.motion.on_frame(ts, stamp, paired.cloud.header.frame_id, cloud.points)
    state.point_counts[len(cloud.points)] += 1
    state.frames += 1


def _time_string(stamp: int, config: ImportConfig, state: _Progress) -> str:
    """K-Lane's 15-digit time string: seconds (6 digits, zero padded) then nanoseconds (9 digits)."""
    sec, nsec = divmod(stamp, _NS)
    if state.offset_s is None:
        state.offset_s = sec if config.time_offset == "start" else int(config.time_offset)
    rel = sec - state.offset_s
    if not 0 <= rel < 1_000_000:
        raise ValueError(
            f"{config.lidar_topic}: stamp {sec}.{nsec:09d} s minus --time-offset {state.offset_s} s does not fit "
            "the 6 digits of seconds of a K-Lane time string; pass --time-offset start (times relative to the "
            "first cloud) or --time-offset SECONDS"
        )
    return f"{rel:06d}{nsec:09d}"


def _commit(source: BagSource, writer: SequenceWriter, config: ImportConfig, state: _Progress) -> ImportResult:
    if state.frames == 0:
        reasons = ", ".join(f"{n} {why.replace('_', ' ')}" for why, n in state.skipped.items()) or "no clouds read"
        raise ValueError(f"{source.path}: no frame imported from {config.lidar_topic} ({reasons})")
    points = most_common(state.point_counts)
    camera = most_common(state.camera_sizes)
    sensor = SensorSpec(points, camera)
    motion_note = state.motion.write(writer.staging, writer.seq) if state.motion is not None else ""
    seq_dir = writer.commit(sensor, config.calib or nominal_calibration(camera))
    notes = _notes(state, points, camera, config)
    return ImportResult(seq_dir, state.frames, sensor, dict(state.skipped), notes, motion_note)


def _notes(state: _Progress, points: int, camera, config: ImportConfig) -> list[str]:
    notes = []
    skipped = state.skipped
    if skipped["before_first_image"]:
        notes.append(f"skipped {skipped['before_first_image']} cloud(s) stamped before the first camera image")
    if skipped["image_dropped"]:
        notes.append(f"skipped {skipped['image_dropped']} cloud(s) whose image was stamped too far out of order")
    if skipped["duplicate_stamp"]:
        notes.append(f"skipped {skipped['duplicate_stamp']} cloud(s) whose stamp repeats a frame's (ts is unique)")
    if skipped["empty_cloud"]:
        notes.append(f"skipped {skipped['empty_cloud']} empty cloud(s)")
    if state.out_of_order:
        notes.append(f"{state.out_of_order} cloud(s) were stamped before the cloud read before them (imported)")
    other = sum(n for count, n in state.point_counts.items() if count != points)
    if other:
        sizes = ", ".join(f"{n} x {count}" for count, n in sorted(state.point_counts.items()))
        notes.append(f"{other} frame(s) differ from the sequence's {points} points ({sizes}); klane check lists them")
    other = sum(n for size, n in state.camera_sizes.items() if size != camera)
    if other:
        notes.append(f"{other} image(s) differ from the sequence's camera size {camera[0]} x {camera[1]}")
    if config.calib is None:
        notes.append("no --calib: wrote a nominal calib_seq.txt (90 degree view); calibrate it in the app")
    if any(source == ZERO for _, source in config.fields):
        notes.append("fields filled with zeros: " + ", ".join(n for n, s in config.fields if s == ZERO))
    return notes
