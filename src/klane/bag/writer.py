"""Write ROS1 and ROS2 bags (sqlite3 or mcap) with rosbags: PointCloud2, CompressedImage and Image messages.

``BagWriter`` is what ``klane export-bag`` writes with, and what the tests build their bags with.
"""

from __future__ import annotations

import contextlib
import errno
import os
import sqlite3
from collections.abc import Iterator
from pathlib import Path
from typing import Self

import numpy as np
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_typestore

from klane.bag.cloud import OUSTER_POINT_STEP, ouster_cloud_data
from klane.bag.image import COMPRESSED, RAW

FORMATS = ("ros1", "ros2-sqlite3", "ros2-mcap")
CLOUD = "sensor_msgs/msg/PointCloud2"


def default_format(path: str | os.PathLike) -> str:
    """ros1 for a path ending in .bag, else ros2-mcap (a ROS2 bag is a folder)."""
    return "ros1" if str(path).endswith(".bag") else "ros2-mcap"


class BagWriter:
    """A new bag at ``path`` (use as a context manager; ``path`` must not exist).

    ``topic(name, msgtype)`` registers a topic; ``write(topic, log_ns, msg)`` writes one message built with
    :meth:`cloud`, :meth:`compressed_image`, :meth:`raw_image` or the type store's classes (``self.types``).
    """

    def __init__(self, path: str | os.PathLike, fmt: str, shown: str | os.PathLike | None = None):
        """``shown``: the name errors give (default ``path``; export-bag writes in a staging folder)."""
        if fmt not in FORMATS:
            raise ValueError(f"bag format {fmt!r}; choose from {', '.join(FORMATS)}")
        self.path = Path(path)
        self.shown = str(shown if shown is not None else path)
        self.fmt = fmt
        self.typestore = get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.ROS2_HUMBLE)
        self.types = self.typestore.types
        if fmt == "ros1":
            self._writer = Ros1Writer(self.path)
        else:
            plugin = StoragePlugin.MCAP if fmt == "ros2-mcap" else StoragePlugin.SQLITE3
            self._writer = Ros2Writer(self.path, version=9, storage_plugin=plugin)
        self._connections: dict[str, object] = {}

    @contextlib.contextmanager
    def _named(self) -> Iterator[None]:
        """An OS error without a file name (rosbags writes through its own handles) or sqlite's "disk is full"
        becomes an OSError naming the bag, so a full disk reads "<bag>: No space left on device"."""
        try:
            yield
        except sqlite3.OperationalError as exc:
            if "full" not in str(exc):
                raise
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), self.shown) from None
        except OSError as exc:
            if exc.filename is not None or exc.errno is None:
                raise
            raise OSError(exc.errno, exc.strerror or os.strerror(exc.errno), self.shown) from None

    def __enter__(self) -> Self:
        with self._named():
            self._writer.open()
        return self

    def __exit__(self, *exc) -> None:
        with self._named():
            self._writer.close()

    def topic(self, name: str, msgtype: str) -> None:
        self._connections[name] = self._writer.add_connection(name, msgtype, typestore=self.typestore)

    def write(self, topic: str, log_ns: int, msg) -> None:
        connection = self._connections[topic]
        if self.fmt == "ros1":
            raw = self.typestore.serialize_ros1(msg, msg.__msgtype__)
        else:
            raw = self.typestore.serialize_cdr(msg, msg.__msgtype__)
        with self._named():
            self._writer.write(connection, int(log_ns), raw)

    def write_raw(self, topic: str, log_ns: int, raw: bytes) -> None:
        """Write already serialised bytes (tests: damaged messages)."""
        self._writer.write(self._connections[topic], int(log_ns), raw)

    # ------------------------------------------------------------------------------------------- messages
    def header(self, stamp_ns: int, frame_id: str):
        stamp = self.types["builtin_interfaces/msg/Time"](
            sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000
        )
        if self.fmt == "ros1":
            return self.types["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame_id)
        return self.types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def cloud_fields(self, fields: list[tuple[str, int, int]]) -> list:
        point_field = self.types["sensor_msgs/msg/PointField"]
        return [point_field(name=name, offset=offset, datatype=datatype, count=1) for name, offset, datatype in fields]

    def cloud(
        self,
        stamp_ns: int,
        data: bytes | np.ndarray,
        fields: list[tuple[str, int, int]],
        width: int,
        height: int,
        point_step: int,
        row_step: int | None = None,
        bigendian: bool = False,
        frame_id: str = "os_sensor",
    ):
        """A PointCloud2 with any layout: ``fields`` as (name, byte offset, PointField datatype)."""
        return self.types[CLOUD](
            header=self.header(stamp_ns, frame_id),
            height=height,
            width=width,
            fields=self.cloud_fields(fields),
            is_bigendian=bigendian,
            point_step=point_step,
            row_step=width * point_step if row_step is None else row_step,
            data=np.frombuffer(bytes(data), dtype=np.uint8),
            is_dense=True,
        )

    def ouster_cloud(self, stamp_ns: int, points: np.ndarray, width: int, height: int):
        """A PointCloud2 in the Ouster driver's layout from K-Lane points (x y z intensity reflectivity)."""
        fields, data = ouster_cloud_data(points, width, height)
        return self.cloud(stamp_ns, data, fields, width, height, OUSTER_POINT_STEP)

    def compressed_image(self, stamp_ns: int, data: bytes, fmt: str = "jpeg", frame_id: str = "camera"):
        return self.types[COMPRESSED](
            header=self.header(stamp_ns, frame_id), format=fmt, data=np.frombuffer(data, dtype=np.uint8)
        )

    def raw_image(self, stamp_ns: int, pixels: np.ndarray, encoding: str = "rgb8", frame_id: str = "camera"):
        """A sensor_msgs/Image of (H, W, C) or (H, W) pixels, rows without padding."""
        pixels = np.ascontiguousarray(pixels)
        height, width = pixels.shape[:2]
        return self.types[RAW](
            header=self.header(stamp_ns, frame_id),
            height=height,
            width=width,
            encoding=encoding,
            is_bigendian=False,
            step=pixels[0].nbytes,
            data=np.frombuffer(pixels.astype(pixels.dtype.newbyteorder("<")).tobytes(), dtype=np.uint8),
        )
