"""ROS bags in and out of K-Lane trees, without ROS (the ``rosbags`` package; no torch).

Public API:
- ``import_bag(bag, out, ImportConfig(...)) -> ImportResult``: a ROS1 .bag or ROS2 bag (sqlite3, mcap) as a new
  sequence of a K-Lane tree, as the published pre-processor node writes it (``klane import-bag``).
- ``export_bag(root, out, seq, lanes=...) -> ExportResult``: a sequence as a bag (``klane export-bag``), with the
  lanes of the labels or a prediction folder as markers, /tf_static and CameraInfo (klane.bag.lanes); or as a
  native Foxglove MCAP / rerun .rrd (klane.bag.foxglove, klane.bag.rerun: the optional extras).
- ``infer_bag(bag, out, predict, name) -> InferBagResult``: a drive's clouds and their predicted lanes streamed
  into a new bag (``klane infer --bag``; the predictor is passed in, no torch here).
- ``BagWriter``: write PointCloud2 / CompressedImage / Image messages into a new bag of any of the three formats.

Layer: beside klane.sim; uses klane.io, klane.geometry (klane.bev) and klane.constants only.
"""

from klane.bag.exporter import ExportResult, export_bag
from klane.bag.importer import CAMERA_TOPIC, LIDAR_TOPIC, ImportConfig, ImportResult, import_bag
from klane.bag.infer import InferBagResult, infer_bag
from klane.bag.writer import FORMATS, BagWriter

__all__ = [
    "CAMERA_TOPIC",
    "FORMATS",
    "LIDAR_TOPIC",
    "BagWriter",
    "ExportResult",
    "ImportConfig",
    "ImportResult",
    "InferBagResult",
    "export_bag",
    "import_bag",
    "infer_bag",
]
