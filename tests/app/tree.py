"""A small K-Lane tree for the app tests, written with the klane.io writers (seconds to build).

seq_1: two labelled train frames and one unlabelled frame; seq_2: two test frames. Frames have a few thousand
points on four straight lane lines, some have a BEV image pickle and a camera image, some not.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import klane.bev
import klane.io
import klane.labels

TS = {
    "train_a": "000001000000000",
    "train_b": "000001100000000",
    "unlabelled": "000001200000000",
    "test_a": "000002000000000",
    "test_b": "000002100000000",
}
SEQ = {"train_a": "seq_1", "train_b": "seq_1", "unlabelled": "seq_1", "test_a": "seq_2", "test_b": "seq_2"}
LANE_Y = {1: 5.25, 2: 1.75, 3: -1.75, 4: -5.25}
OTHER_LINE = "000099000000000,3, night, urban, occ1"
CALIB = klane.io.Calibration(fx=300.0, fy=300.0, px=240.0, py=150.0, roll=0.0, pitch=2.0, yaw=0.0, x=0.0, y=0.0, z=-0.3)


def lane_polylines(shift: float = 0.0) -> dict[int, np.ndarray]:
    return {k: np.array([[2.0, y + shift], [44.0, y + shift]]) for k, y in LANE_Y.items()}


def points(rng: np.random.Generator, shift: float = 0.0, n_road: int = 3000) -> dict[str, np.ndarray]:
    xs = [rng.uniform(1, 45, n_road)]
    ys = [rng.uniform(-11, 11, n_road)]
    inten = [rng.uniform(0, 8, n_road)]
    for y in LANE_Y.values():
        x = np.arange(2.0, 44.0, 0.25)
        xs.append(x)
        ys.append(np.full_like(x, y + shift) + rng.normal(0, 0.02, x.size))
        inten.append(np.full_like(x, 60.0))
    x = np.concatenate(xs + [np.zeros(50)])
    y = np.concatenate(ys + [np.zeros(50)])
    i = np.concatenate(inten + [np.zeros(50)])
    z = np.where(x == 0, 0.0, -1.5 + rng.normal(0, 0.02, x.size))
    return {"x": x, "y": y, "z": z, "intensity": i, "reflectivity": (i * 10).astype(np.uint16)}


def camera_image(seed: int) -> np.ndarray:
    rows = np.linspace(0, 1, 300)[:, None, None]
    img = np.concatenate([rows * 90 + 40, rows * 90 + 40, rows * 60 + 60 + seed * 10], axis=2) * np.ones((1, 480, 1))
    return img.astype(np.uint8)


def build_tree(root: Path, seed: int = 0) -> Path:
    """Write the small tree under ``root`` and return it."""
    from PIL import Image

    rng = np.random.default_rng(seed)
    root = Path(root)
    for seq, desc in (("seq_1", ["urban", "daylight"]), ("seq_2", ["highway", "night"])):
        (root / "train" / seq).mkdir(parents=True, exist_ok=True)
        klane.io.write_description(root / "train" / seq / "description.txt", desc)
        klane.io.write_calib(root / "train" / seq / "calib_seq.txt", CALIB, backup=False)
    (root / "test").mkdir(parents=True, exist_ok=True)
    for n, (name, ts) in enumerate(TS.items()):
        seq = SEQ[name]
        split = "test" if name.startswith("test") else "train"
        paths = klane.io.frame_paths(root, seq, ts, split)
        shift = 0.1 * n
        pts = points(rng, shift)
        klane.io.write_pcd(paths["pc"], pts)
        if name != "train_b":  # one frame without the BEV pickle: the app renders it from the cloud
            struct = klane.io.read_pcd(paths["pc"])
            klane.io.write_bev_image(paths["bev_image"], klane.bev.bev_image_raster(struct))
        if name in ("train_a", "test_a", "unlabelled"):
            paths["frontal_img"].parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(camera_image(n)).save(paths["frontal_img"], quality=85)
        if name in ("train_a", "train_b", "test_a"):
            lanes = lane_polylines(shift)
            klane.io.write_label(paths["label"], klane.labels.rasterize_polylines(lanes))
            klane.io.write_bev_image_label(paths["bev_image_label"], klane.labels.render_label_image(lanes))
    # test_b's label: present (a test frame is one with a label in test/), drawn with three lanes only
    paths = klane.io.frame_paths(root, "seq_2", TS["test_b"], "test")
    lanes = {k: v for k, v in lane_polylines(0.4).items() if k != 4}
    klane.io.write_label(paths["label"], klane.labels.rasterize_polylines(lanes))
    klane.io.write_bev_image_label(paths["bev_image_label"], klane.labels.render_label_image(lanes))
    text = f"{TS['test_a']},4, daylight, highway, occ0\n{OTHER_LINE}\n{TS['test_b']},3, night, highway, curve, occ2\n"
    (root / "description_frames_test.txt").write_text(text)
    return root
