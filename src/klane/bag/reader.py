"""Open a ROS1 or ROS2 bag without ROS (the ``rosbags`` package) and stream raw messages of chosen topics.

Formats: ROS1 ``.bag`` files (indexed, any chunk compression), ROS2 bag folders (``metadata.yaml`` with sqlite3 or
mcap storage) and single ``.db3`` / ``.mcap`` files. Messages are deserialised with rosbags' built-in ROS1 Noetic
or ROS2 Humble type store (sensor_msgs is the same in every distribution), so topics of custom or unknown types in
the same bag are never decoded and cannot break an import. Every failure of the bag's own bytes (a truncated or
damaged file, a message that does not decode) becomes a ValueError naming the bag.
"""

from __future__ import annotations

import logging
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Self

from rosbags.rosbag1 import Reader as Ros1Reader
from rosbags.rosbag2 import Reader as Ros2Reader
from rosbags.typesys import Stores, get_typestore

log = logging.getLogger(__name__)

_MAGIC = {b"#ROSBAG V2.0\n": ".bag", b"\x89MCAP0\r\n": ".mcap", b"SQLite format 3\x00": ".db3"}
EXPECTED_BAG = "a ROS1 .bag file, a ROS2 bag folder (metadata.yaml) or a ROS2 .mcap / .db3 file"


@dataclass(frozen=True)
class TopicInfo:
    """A topic of the bag: its message type (rosbags' name, e.g. sensor_msgs/msg/PointCloud2) and count."""

    msgtype: str
    count: int


def bag_kind(path: Path) -> str:
    """ "ros1", "ros2" (folder or .mcap/.db3 file); ValueError for anything else (names the file)."""
    if path.is_dir():
        if not (path / "metadata.yaml").is_file():
            raise ValueError(f"{path}: a folder without metadata.yaml; expected {EXPECTED_BAG}")
        odd = [p for p in sorted(path.iterdir()) if not (p.is_file() or p.is_dir())]
        if odd:  # opening a FIFO waits forever for a writer
            raise ValueError(f"{odd[0]}: not a regular file (a FIFO, socket or device) in the bag folder {path}")
        return "ros2"
    if not path.is_file():  # reading the 16 bytes of the sniff from a FIFO waits forever for a writer
        raise ValueError(f"{path}: not a regular file (a FIFO, socket or device); expected {EXPECTED_BAG}")
    with open(path, "rb") as f:
        head = f.read(16)
    suffix = next((s for magic, s in _MAGIC.items() if head.startswith(magic)), None)
    if suffix is None:
        raise ValueError(f"{path}: not a ROS bag (starts with {head[:12]!r}); expected {EXPECTED_BAG}")
    if path.suffix != suffix:
        raise ValueError(f"{path}: the file is a {suffix} bag; rename it to end in {suffix}")
    return "ros1" if suffix == ".bag" else "ros2"


class BagSource:
    """An open bag (use as a context manager).

    Attributes:
        path: the bag.
        kind: "ros1" or "ros2".
        topics: {topic: TopicInfo}.
        start_ns, end_ns: log time of the first message and after the last one.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"{self.path}: bag not found")
        self.kind = bag_kind(self.path)
        self.typestore = get_typestore(Stores.ROS1_NOETIC if self.kind == "ros1" else Stores.ROS2_HUMBLE)
        self._reader = None

    def __enter__(self) -> Self:
        reader = Ros1Reader(self.path) if self.kind == "ros1" else Ros2Reader(self.path)
        try:
            reader.open()
            self.topics = {c.topic: TopicInfo(c.msgtype, 0) for c in reader.connections}
            for c in reader.connections:
                self.topics[c.topic] = TopicInfo(c.msgtype, self.topics[c.topic].count + int(c.msgcount or 0))
            self._connections = list(reader.connections)
            self.start_ns = int(reader.start_time) if self._connections else 0
            self.end_ns = int(reader.end_time) if self._connections else 0
        except Exception as exc:  # noqa: BLE001 - any failure of a damaged bag is bad input, reported as one line
            _close_quietly(reader)
            raise self._error(exc) from None
        self._reader = reader
        return self

    def __exit__(self, *exc) -> None:
        if self._reader is not None:
            _close_quietly(self._reader)
            self._reader = None

    def _error(self, exc: BaseException, what: str = "cannot read the bag") -> ValueError:
        detail = str(exc).strip() or type(exc).__name__
        return ValueError(f"{self.path}: {what} ({detail}); expected {EXPECTED_BAG}, complete and undamaged")

    def check_digest(self, topic: str) -> None:
        """ROS1 only: the topic's message definition must be the standard one (its MD5 sum)."""
        if self.kind != "ros1":
            return
        for c in self._connections:
            if c.topic == topic and c.digest:
                want = self.typestore.generate_msgdef(c.msgtype)[1]
                if c.digest != want:
                    raise ValueError(
                        f"{self.path}: topic {topic} has a non-standard {c.msgtype} definition (md5 {c.digest}, "
                        f"expected {want})"
                    )

    def messages(self, topics: list[str], start_ns: int | None = None, stop_ns: int | None = None) -> Iterator:
        """(topic, msgtype, log time ns, raw bytes) of ``topics`` in log-time order, within [start_ns, stop_ns)."""
        connections = [c for c in self._connections if c.topic in topics]
        if not connections:
            return
        stream = self._reader.messages(connections=connections, start=start_ns, stop=stop_ns)
        while True:
            try:
                connection, log_ns, raw = next(stream)
            except StopIteration:
                return
            except Exception as exc:  # noqa: BLE001 - a damaged chunk, a truncated file: bad input
                raise self._error(exc, "the bag is damaged or truncated") from None
            yield connection.topic, connection.msgtype, int(log_ns), raw

    def declared_points(self, raw: bytes) -> int | None:
        """width x height of a serialised PointCloud2, read from its first bytes (nothing decoded); None when the
        bytes are too short to say (decoding then fails with its own message)."""
        return declared_cloud_points(raw, self.kind)

    def decode(self, raw: bytes, msgtype: str, topic: str, log_ns: int):
        """The deserialised message (ValueError naming the bag, topic and time when it does not decode)."""
        try:
            if self.kind == "ros1":
                return self.typestore.deserialize_ros1(raw, msgtype)
            return self.typestore.deserialize_cdr(raw, msgtype)
        except Exception as exc:  # noqa: BLE001 - a malformed message is bad input
            at = (log_ns - self.start_ns) / 1e9
            raise ValueError(
                f"{self.path}: {topic} message at {at:.3f} s does not decode as {msgtype} ({exc})"
            ) from None


def declared_cloud_points(raw: bytes, kind: str) -> int | None:
    """width x height of a serialised sensor_msgs/PointCloud2: its std_msgs/Header, then ``uint32 height, width``.

    ROS1: ``uint32 seq, uint32 sec, uint32 nsec, string frame_id`` (uint32 length + bytes), little-endian. ROS2
    (CDR): a 4-byte encapsulation header (byte 1: 1 little-endian, 0 big-endian), ``int32 sec, uint32 nanosec,
    string frame_id`` (uint32 length with its NUL + bytes), then 4-byte alignment counted after the encapsulation.
    """
    try:
        if kind == "ros1":
            (name_len,) = struct.unpack_from("<I", raw, 12)
            height, width = struct.unpack_from("<II", raw, 16 + name_len)
        else:
            order = "<" if raw[1] == 1 else ">"
            (name_len,) = struct.unpack_from(f"{order}I", raw, 12)
            offset = 16 + name_len
            offset += -(offset - 4) % 4  # CDR aligns to the data's start, after the encapsulation header
            height, width = struct.unpack_from(f"{order}II", raw, offset)
    except (struct.error, IndexError):
        return None
    return int(height) * int(width)


def _close_quietly(reader) -> None:
    try:
        reader.close()
    except Exception:  # noqa: BLE001, S110 - closing a reader that failed to open
        pass


def stamp_ns(msg) -> int:
    """The header stamp of a message in nanoseconds."""
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
