"""Write ROS1 and ROS2 bags (sqlite3 or mcap) with rosbags: PointCloud2, CompressedImage and Image messages, and
for viewers MarkerArray lanes, CameraInfo and /tf_static.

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
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from klane.bag.cloud import OUSTER_POINT_STEP, ouster_cloud_data
from klane.bag.image import COMPRESSED, RAW

FORMATS = ("ros1", "ros2-sqlite3", "ros2-mcap")
CLOUD = "sensor_msgs/msg/PointCloud2"
MARKERS = "visualization_msgs/msg/MarkerArray"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TF = "tf2_msgs/msg/TFMessage"
LANE_WIDTH_M = 0.15  # a LINE_STRIP's width (scale.x)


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
        if TF not in self.typestore.types:  # the ROS1 store lacks tf2_msgs
            self.typestore.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF))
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
        try:
            with self._named():
                self._writer.close()
        except BaseException:
            self._abandon()  # rosbags' close stops at the first failed write (a full disk) with its file still open
            raise

    def _abandon(self) -> None:
        """Close the file objects of a writer whose close failed (ROS1: ``bio``; ROS2: its storage's ``bio``), so
        no descriptor of the half-written bag outlives the error (it kept a removed file's disk space)."""
        for owner in (self._writer, getattr(self._writer, "storage", None)):
            bio = getattr(owner, "bio", None)
            if bio is not None and hasattr(bio, "close"):
                try:
                    bio.close()
                except OSError:
                    pass

    def topic(self, name: str, msgtype: str, latched: bool = False) -> None:
        extra = {"latching": 1} if latched and self.fmt == "ros1" else {}
        self._connections[name] = self._writer.add_connection(name, msgtype, typestore=self.typestore, **extra)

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

    # ---------------------------------------------------------------------------------------------- viewers
    def _marker(
        self,
        stamp_ns: int,
        frame_id: str,
        ns: str,
        marker_id: int,
        kind: int,
        action: int,
        points: np.ndarray,
        rgb: tuple[float, float, float],
    ):
        t = self.types
        mtype = t["visualization_msgs/msg/Marker"]
        point, colour = t["geometry_msgs/msg/Point"], t["std_msgs/msg/ColorRGBA"]
        fields = {
            "header": self.header(stamp_ns, frame_id),
            "ns": ns,
            "id": marker_id,
            "type": kind,
            "action": action,
            "pose": t["geometry_msgs/msg/Pose"](
                position=point(x=0.0, y=0.0, z=0.0),
                orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            ),
            "scale": t["geometry_msgs/msg/Vector3"](x=LANE_WIDTH_M, y=0.0, z=0.0),
            "color": colour(r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]), a=1.0),
            "lifetime": t["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
            "frame_locked": False,
            "points": [point(x=float(x), y=float(y), z=float(z)) for x, y, z in points],
            "colors": [],
            "text": "",
            "mesh_resource": "",
            "mesh_use_embedded_materials": False,
        }
        if self.fmt != "ros1":  # humble's Marker adds textures and embedded meshes
            fields.update(
                texture_resource="",
                texture=t["sensor_msgs/msg/CompressedImage"](
                    header=self.header(0, ""), format="", data=np.empty(0, np.uint8)
                ),
                uv_coordinates=[],
                mesh_file=t["visualization_msgs/msg/MeshFile"](filename="", data=np.empty(0, np.uint8)),
            )
        return mtype(**fields)

    def lane_markers(self, stamp_ns: int, ns: str, lanes: list[tuple[int, np.ndarray, tuple]], frame_id: str):
        """A MarkerArray: DELETEALL (no stale lanes from the last frame), then one LINE_STRIP per lane.

        ``lanes``: [(lane id, (N, 3) points in metres, (r, g, b) in 0..1)]; marker ids count from 0 in order.
        """
        mtype = self.types["visualization_msgs/msg/Marker"]
        markers = [
            self._marker(
                stamp_ns, frame_id, ns, 0, mtype.LINE_STRIP, mtype.DELETEALL, np.empty((0, 3)), (0.0, 0.0, 0.0)
            )
        ]
        for i, (_, points, rgb) in enumerate(lanes):
            markers.append(self._marker(stamp_ns, frame_id, ns, i, mtype.LINE_STRIP, mtype.ADD, points, rgb))
        return self.types[MARKERS](markers=markers)

    def camera_info(
        self,
        stamp_ns: int,
        fx: float,
        fy: float,
        px: float,
        py: float,
        width: int,
        height: int,
        frame_id: str = "camera",
    ):
        """A pinhole CameraInfo without distortion (plumb_bob, zeros)."""
        k = np.array([fx, 0, px, 0, fy, py, 0, 0, 1], dtype=np.float64)
        r = np.eye(3).ravel()
        p = np.array([fx, 0, px, 0, 0, fy, py, 0, 0, 0, 1, 0], dtype=np.float64)
        d = np.zeros(5)
        names = ("D", "K", "R", "P") if self.fmt == "ros1" else ("d", "k", "r", "p")
        roi = self.types["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        return self.types[CAMERA_INFO](
            header=self.header(stamp_ns, frame_id),
            height=int(height),
            width=int(width),
            distortion_model="plumb_bob",
            **dict(zip(names, (d, k, r, p))),
            binning_x=0,
            binning_y=0,
            roi=roi,
        )

    def transforms(self, stamp_ns: int, frames: list[tuple[str, str, np.ndarray, tuple]]):
        """A TFMessage: [(parent, child, translation (3,), quaternion (x, y, z, w))]."""
        t = self.types
        out = []
        for parent, child, trans, quat in frames:
            out.append(
                t["geometry_msgs/msg/TransformStamped"](
                    header=self.header(stamp_ns, parent),
                    child_frame_id=child,
                    transform=t["geometry_msgs/msg/Transform"](
                        translation=t["geometry_msgs/msg/Vector3"](
                            x=float(trans[0]), y=float(trans[1]), z=float(trans[2])
                        ),
                        rotation=t["geometry_msgs/msg/Quaternion"](x=quat[0], y=quat[1], z=quat[2], w=quat[3]),
                    ),
                )
            )
        return t[TF](transforms=out)
