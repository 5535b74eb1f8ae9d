"""A valid mini K-Lane tree written with klane.io's own writers (a few frames, two sequences)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from klane.constants import TOOL_LANE_COLOURS_BGR
from klane.io import (
    Calibration,
    TestDescription,
    frame_paths,
    write_bev_image,
    write_bev_image_label,
    write_calib,
    write_description,
    write_label,
    write_pcd,
    write_pillars,
    write_test_descriptions,
)

# (seq, ts, split): two train frames and one test frame in seq_1, one train and one test frame in seq_2,
# and one unlabelled frame.
MINI_FRAMES = (
    ("seq_1", "000001000000001", "train"),
    ("seq_1", "000001100000002", "train"),
    ("seq_1", "000001200000003", "test"),
    ("seq_2", "000002000000001", "train"),
    ("seq_2", "000002100000002", "test"),
    ("seq_2", "000002200000003", "unlabelled"),
)
CALIB = Calibration(1000.0, 1000.0, 960.0, 600.0, 0.0, 2.0, -1.0, 0.1, 0.0, -0.2)


def mini_points(rng, n=131072):
    return {
        "x": (rng.random(n) * 40).astype(np.float32),
        "y": (rng.random(n) * 20 - 10).astype(np.float32),
        "z": (rng.random(n) - 1.5).astype(np.float32),
        "intensity": (rng.random(n) * 100).astype(np.float32),
        "reflectivity": rng.integers(0, 30000, n).astype(np.uint16),
    }


def mini_label(lane_col=60):
    label = np.full((144, 150), 255, np.uint8)
    label[:, 144:] = np.arange(6, dtype=np.uint8)
    label[10:120, lane_col] = 2
    label[10:120, 146] = 255
    return label


def mini_label_image(lane_col=60) -> np.ndarray:
    """The label image :func:`mini_label` is the labelling tool's count of (klane check compares the two)."""
    image = np.zeros((1152, 576, 3), np.uint8)
    image[80:960, lane_col * 4] = TOOL_LANE_COLOURS_BGR[2]
    return image


def make_mini_tree(
    root: Path, rng: np.random.Generator, ascii_ts: str = "000001000000001", pickles: bool = True
) -> Path:
    """Write a valid tree; the frame ``ascii_ts`` gets an ASCII point cloud, the others binary.

    ``pickles=False`` leaves out the (large) pillar tensors and BEV images, for tests of the index only.
    """
    points = mini_points(rng)
    pillars = np.zeros((20736, 32, 7), np.float32)
    indices = np.zeros((20736, 3), np.int32)
    image = mini_label_image()
    descs = []
    for seq, ts, split in MINI_FRAMES:
        paths = frame_paths(root, seq, ts, split)
        write_pcd(paths["pc"], points, data="ascii" if ts == ascii_ts else "binary")
        if pickles:
            write_pillars(paths["bev_tensor"], pillars, indices)
            write_bev_image(paths["bev_image"], np.zeros((1152, 576), np.float32))
            write_bev_image_label(paths["bev_image_label"], image)
        paths["frontal_img"].parent.mkdir(parents=True, exist_ok=True)
        Image.new("RGB", (1920, 1200)).save(paths["frontal_img"], quality=50)
        if split != "unlabelled":
            write_label(paths["label"], mini_label())
        if split == "test":
            descs.append(TestDescription(ts, 4, ("urban", "daylight", "curve", "occ1")))
    for seq in ("seq_1", "seq_2"):
        write_description(root / "train" / seq / "description.txt", ["urban", "daylight"])
        write_calib(root / "train" / seq / "calib_seq.txt", CALIB)
    write_test_descriptions(root / "description_frames_test.txt", descs)
    return root


@pytest.fixture
def mini_tree(tmp_path, rng) -> Path:
    return make_mini_tree(tmp_path / "KLane", rng)


@pytest.fixture
def mini_tree_light(tmp_path, rng) -> Path:
    return make_mini_tree(tmp_path / "KLane", rng, ascii_ts="", pickles=False)
