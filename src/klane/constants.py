"""Numbers and names of the K-Lane format and benchmark (docs/format.md, docs/benchmark.md), written
once: geometry, file kinds and splits, condition words and the benchmark's condition groups, lane colours."""

from __future__ import annotations

from collections.abc import Iterable

# Region of interest, lidar frame (x forward, y left), metres.
ROI_X = (0.0, 46.08)
ROI_Y = (-11.52, 11.52)

# BEV projection image (network input): 1152 x 1152, 0.04 m (x) by 0.02 m (y) pixels.
PROJ_SIZE = 1152
PROJ_X_STEP_M = 0.04
PROJ_Y_STEP_M = 0.02
PROJ_X_MIN_M = 0.02  # strict lower x bound: drops the (0, 0, 0) no-return points
PROJ_Z_RANGE = (-2.0, 1.5)
PROJ_INTENSITY_MAX = 128.0
PROJ_REFLECTIVITY_MAX = 32768.0

# Pillar tensor.
PILLAR_GRID = 144
NUM_PILLARS = PILLAR_GRID * PILLAR_GRID  # 20736
POINTS_PER_PILLAR = 32
PILLAR_FEATURES = 7
PILLAR_X_STEP_M = 0.32
PILLAR_Y_STEP_M = 0.16
PILLAR_Z_RANGE = (-3.5, 0.5)
PILLAR_Z_OFFSET = 2.0  # the recorder subtracts 2.0 from z (half the z range), kept for compatibility
PILLAR_INTENSITY_MAX = 128.0

# Label grid (label orientation: row 0 farthest ahead, col 0 leftmost).
GRID_ROWS = 144
GRID_COLS = 144
LABEL_COLS = 150  # 144 grid columns + 6 existence columns
CELL_X_M = 0.32
CELL_Y_M = 0.16
NUM_LANES = 6
NUM_CLASSES = 7  # 6 lane ids + background (last)
BACKGROUND = 255
LANE_IDS = (*range(NUM_LANES), BACKGROUND)  # what a label or prediction cell may hold: 0..5 lane ids, 255 none

# K-Lane's front camera: (width, height) in pixels of frontal_img_<ts>.jpg.
CAMERA_SIZE = (1920, 1200)

# Height of the road in the lidar frame, metres: where lane lines are drawn on the camera image (the published
# devkit's z_fix_label; K-Lane-Sim's lidar sits 1.53-1.58 m above its road, close enough for drawing).
ROAD_Z_M = -1.5

# Labelling image: 1152 rows x 576 cols of 4 cm pixels (row 0 farthest, col 0 leftmost).
LABEL_IMAGE_ROWS = 1152
LABEL_IMAGE_COLS = 576
LABEL_IMAGE_PIXEL_M = 0.04

# Point cloud of an Ouster OS2-64 frame.
POINTS_PER_FRAME = 131072  # 64 beams x 2048 columns
PCD_FIELDS = ("x", "y", "z", "intensity", "reflectivity")

# Conditions (description_frames_test.txt, description.txt).
TIME_CONDITIONS = ("daylight", "night")
ROAD_CONDITIONS = ("urban", "highway")
SHAPE_CONDITIONS = ("lightcurve", "curve", "merging")
OCC_CONDITIONS = tuple(f"occ{i}" for i in range(7))
CONDITION_WORDS = TIME_CONDITIONS + ROAD_CONDITIONS + SHAPE_CONDITIONS + OCC_CONDITIONS
# Condition groups of the benchmark (docs/benchmark.md), in JSON order: the condition words, "normal" (a
# test frame with none of the shape words) and "occ4-6" (occ4, occ5 or occ6 pooled).
POOLED_OCCLUSIONS = ("occ4", "occ5", "occ6")
CONDITION_GROUPS = (
    "daylight",
    "night",
    "urban",
    "highway",
    "normal",
    "lightcurve",
    "curve",
    "merging",
    *OCC_CONDITIONS,
    "occ4-6",
)


def condition_groups(conditions: Iterable[str]) -> list[str]:
    """The condition groups a test frame counts in, in CONDITION_GROUPS order (empty without a description)."""
    words = set(conditions)
    if not words:
        return []
    if not words & set(SHAPE_CONDITIONS):
        words.add("normal")
    if words & set(POOLED_OCCLUSIONS):
        words.add("occ4-6")
    return [g for g in CONDITION_GROUPS if g in words]


# Splits of a tree and the kinds of file a frame has (klane.io.FrameRecord.paths keys).
SPLITS = ("train", "test", "unlabelled")
LABELLED_SPLITS = ("train", "test")
# The validation split training uses by default (data.val_split): train frames held out of training, whole
# sequences (the last HELDOUT_FRACTION of them by number, at least one), or the last stretch of frames of a tree
# with one train sequence (klane.io.split.heldout_frames). Never the test frames.
HELDOUT = "heldout"
HELDOUT_FRACTION = 0.1
FILE_KINDS = ("pc", "bev_tensor", "label", "bev_image", "bev_image_label", "frontal_img")

# Lane colours of the published visualisation, by lane id 0..5 (RGB).
LANE_COLOURS = (
    (255, 0, 0),  # 0 red: third line to the left
    (255, 128, 0),  # 1 orange
    (255, 255, 0),  # 2 yellow: ego lane's left line
    (0, 255, 0),  # 3 green: ego lane's right line
    (0, 0, 255),  # 4 blue
    (160, 32, 240),  # 5 purple
)

# ---- The published labelling pipeline (docs/labelling-files.md).
# The labelling tool's lane colours in OpenCV's BGR order, lanes 0..5 (annotation/src/gui_qt/mainframe.py): the
# colours of bev_image_label. As RGB: red, orange, yellow, green, blue, pink-violet.
TOOL_LANE_COLOURS_BGR = (
    (36, 36, 255),
    (0, 94, 255),
    (54, 241, 255),
    (22, 219, 29),
    (255, 120, 36),
    (255, 138, 201),
)
# What klane before the released form wrote into bev_image_label: RGB in the visualisation colours.
LEGACY_LABEL_IMAGE_COLOURS_RGB = LANE_COLOURS
# The pre-processor's ROI for the labelling images (PCL PassThrough, inclusive) and its view
# (annotation/src/pc_pre_processor/src/pc_pre_processor.cpp).
LABELLING_Z_RANGE = (-3.5, 0.5)
VIEW_INTENSITY_MAX = 100.0  # intensity capped here; shown value v = floor(256 * I / 100), 255 at I = 100
VIEW_RED_MIN = 10.0  # 10 <= I < 30: a red disc
VIEW_GREEN_MIN = 30.0  # I >= 30: a green disc (below 10: a grey pixel)
VIEW_RED_RADIUS = 2
VIEW_GREEN_RADIUS = 1
# The tool snaps a click within this many pixels of the image border onto the border's cell edge.
BORDER_SNAP_PX = 8
# The two forms of bev_image klane reads: the released float32 raster, and the RGB picture older klane wrote.
BEV_IMAGE_RELEASED = "released"
BEV_IMAGE_LEGACY_RGB = "klane-rgb"
LABEL_IMAGE_RELEASED = "released"
LABEL_IMAGE_LEGACY_RGB = "klane-rgb"

# The longest DDP collective timeout (--dist-timeout, train.dist_timeout_s): ~3 years, well inside what datetime's
# timedelta and torch's int64 milliseconds hold (1e14 s overflowed on every rank).
MAX_DIST_TIMEOUT_S = 1e8
