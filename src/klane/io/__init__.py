"""The K-Lane dataset format: point clouds, pickles, text files and a dataset index (no torch).

Public API (docs/interfaces.md, klane.io):
- ``read_pcd``, ``write_pcd``, ``read_pcd_header``, ``check_pcd_quick``: PCL PCD v0.7
  (ascii, binary, binary_compressed); ``DEFAULT_MAX_POINTS``: the readers' size limit (``max_points=``).
- ``read_pillars``/``write_pillars``, ``read_label``/``write_label``, ``read_bev_image``/``write_bev_image``,
  ``read_bev_image_label``/``write_bev_image_label``: the pickled arrays (restricted unpickler);
  ``pillar_problems``: a pillar tensor's invalid values. ``read_bev_image`` returns a ``BevImage`` (image, form):
  the released float32 raster or the older klane RGB picture; ``label_image_form`` / ``upgrade_label_image``:
  a bev_image_label's palette (released BGR tool colours or older klane RGB) and its colour remap.
- ``read_description``/``write_description``, ``Calibration``, ``read_calib``/``write_calib``,
  ``TestDescription``, ``read_test_descriptions``/``write_test_descriptions``/``update_test_description``.
- ``frame_paths``, ``FrameRecord``, ``DatasetIndex``: where a frame's files live and an index over a tree;
  ``make_sequence_dirs``: a sequence folder with all six data folders.
- ``start_manifest``, ``read_manifest``, ``manifest_problems``: klane-manifest.json, what a writer wrote and
  whether it finished.
- ``write_prediction``, ``read_prediction``, ``check_prediction``, ``decode``, ``lane_cells``, ``lane_ids``,
  ``class_ids``, ``CONF_THRESHOLD``: prediction files and the decode rule (klane.io.prediction).
- ``Lane``, ``read_lanes``, ``write_lanes``, ``label_lanes``, ``prediction_lanes``, ``prediction_runs``: lanes as
  polylines in metres and the polyline file form (klane.io.lanes, docs/benchmark.md#lane-files).
"""

from __future__ import annotations

from klane.atomic import atomic_write_bytes, atomic_write_text
from klane.io.index import (
    FILE_KINDS,
    SEQ_DATA_FOLDERS,
    TEST_DESCRIPTIONS,
    DatasetIndex,
    FrameRecord,
    IndexProblem,
    SequencePaths,
    frame_paths,
    make_sequence_dirs,
    sequence_paths,
)
from klane.io.labels_check import validate_label_array
from klane.io.lanes import Lane, label_lanes, prediction_lanes, prediction_runs, read_lanes, write_lanes
from klane.io.manifest import MANIFEST_NAME, Manifest, manifest_problems, read_manifest, start_manifest
from klane.io.pcd import DEFAULT_MAX_POINTS, PcdHeader, check_pcd_quick, read_pcd, read_pcd_header, write_pcd
from klane.io.pickles import (
    BevImage,
    label_image_form,
    load_pickle,
    pillar_problems,
    read_bev_image,
    read_bev_image_label,
    read_label,
    read_pillars,
    upgrade_label_image,
    write_bev_image,
    write_bev_image_label,
    write_label,
    write_pillars,
)
from klane.io.prediction import (
    CONF_THRESHOLD,
    check_prediction,
    class_ids,
    decode,
    lane_cells,
    lane_ids,
    read_prediction,
    write_prediction,
)
from klane.io.text import (
    Calibration,
    TestDescription,
    read_calib,
    read_description,
    read_test_descriptions,
    update_test_description,
    write_calib,
    write_description,
    write_test_descriptions,
)

__all__ = [
    "CONF_THRESHOLD",
    "DEFAULT_MAX_POINTS",
    "FILE_KINDS",
    "MANIFEST_NAME",
    "SEQ_DATA_FOLDERS",
    "TEST_DESCRIPTIONS",
    "BevImage",
    "Calibration",
    "DatasetIndex",
    "FrameRecord",
    "IndexProblem",
    "Lane",
    "Manifest",
    "PcdHeader",
    "SequencePaths",
    "TestDescription",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_pcd_quick",
    "check_prediction",
    "class_ids",
    "decode",
    "frame_paths",
    "label_image_form",
    "label_lanes",
    "lane_cells",
    "lane_ids",
    "load_pickle",
    "make_sequence_dirs",
    "manifest_problems",
    "pillar_problems",
    "prediction_lanes",
    "prediction_runs",
    "read_bev_image",
    "read_bev_image_label",
    "read_calib",
    "read_description",
    "read_label",
    "read_lanes",
    "read_manifest",
    "read_pcd",
    "read_pcd_header",
    "read_pillars",
    "read_prediction",
    "read_test_descriptions",
    "sequence_paths",
    "start_manifest",
    "update_test_description",
    "upgrade_label_image",
    "validate_label_array",
    "write_bev_image",
    "write_bev_image_label",
    "write_calib",
    "write_description",
    "write_label",
    "write_lanes",
    "write_pcd",
    "write_pillars",
    "write_prediction",
    "write_test_descriptions",
]
