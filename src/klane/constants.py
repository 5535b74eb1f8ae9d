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
CONDITION_GROUPS = (
    "daylight", "night", "urban", "highway", "normal", "lightcurve", "curve", "merging",
    *OCC_CONDITIONS, "occ4-6",
)  # fmt: skip


def condition_groups(conditions: Iterable[str]) -> list[str]:
    """The condition groups a test frame counts in, in CONDITION_GROUPS order (empty without a description)."""
    words = set(conditions)
    if not words:
        return []
    if not words & set(SHAPE_CONDITIONS):
        words.add("normal")
    if words & {"occ4", "occ5", "occ6"}:
        words.add("occ4-6")
    return [g for g in CONDITION_GROUPS if g in words]


# Splits of a tree and the kinds of file a frame has (klane.io.FrameRecord.paths keys).
SPLITS = ("train", "test", "unlabelled")
LABELLED_SPLITS = ("train", "test")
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
