"""Hand-made lidar clouds (a flat road sampled on OS2-64-like rings, bright paint stripes) and a mini K-Lane tree.

Shared by tests/heuristic, tests/explain and tests/stats (imported by module name, not as a conftest).
"""

from __future__ import annotations

import numpy as np

HEIGHT_M = 1.55
ELEVATIONS_DEG = np.linspace(11.25, -11.25, 64)
AZIMUTHS_RAD = np.deg2rad(np.linspace(-40.0, 40.0, 456))  # forward sector, about 2048 columns a turn
PAINT_HALF_WIDTH_M = 0.075
LINES_Y_M = (5.25, 1.75, -1.75, -5.25)  # ids 1, 2, 3, 4: two lanes either side of the ego lane's centre


def ring_ground(rng: np.random.Generator) -> np.ndarray:
    """(N, 5) x, y, z, intensity, reflectivity of ground hits (asphalt) ahead of the car."""
    elev = np.deg2rad(ELEVATIONS_DEG[ELEVATIONS_DEG < -0.5])
    rng_m = HEIGHT_M / np.sin(-elev)  # slant range to the ground
    r = (rng_m * np.cos(elev))[:, None]  # horizontal distance, (beams, 1)
    x = (r * np.cos(AZIMUTHS_RAD)[None, :]).ravel()
    y = (r * np.sin(AZIMUTHS_RAD)[None, :]).ravel()
    n = len(x)
    z = -HEIGHT_M + rng.normal(0, 0.02, n)
    intensity = rng.uniform(1, 9, n)
    refl = rng.uniform(50, 500, n)
    return np.stack([x, y, z, intensity, refl], axis=1)


def paint(cloud: np.ndarray, lines_y=LINES_Y_M, x_range=(0.0, 50.0), value=60.0) -> np.ndarray:
    """Brighten the points on straight lane lines y = const (paint reads >= 30 in intensity)."""
    out = cloud.copy()
    on = np.zeros(len(out), bool)
    for y0 in lines_y:
        on |= (np.abs(out[:, 1] - y0) < PAINT_HALF_WIDTH_M) & (out[:, 0] >= x_range[0]) & (out[:, 0] <= x_range[1])
    out[on, 3] = value
    out[on, 4] = 20000.0
    return out


def conf_f1(label_grid: np.ndarray, pred_grid: np.ndarray) -> float:
    """Benchmark conf F1 with offset (3 x 3 tolerance, interior cells), written out here independently."""
    from scipy.ndimage import maximum_filter

    lab = label_grid != 255
    pred = pred_grid != 255
    near_pred = maximum_filter(pred.astype(np.uint8), size=3, mode="constant") > 0
    near_lab = maximum_filter(lab.astype(np.uint8), size=3, mode="constant") > 0
    inner = np.zeros_like(lab)
    inner[1:-1, 1:-1] = True
    tp = np.sum(lab & near_pred & inner)
    fn = np.sum(lab & ~near_pred & inner)
    fp = np.sum(pred & ~near_lab & inner)
    return float(2 * tp / (2 * tp + fp + fn + 1e-16))


def line_polylines(lines_y=LINES_Y_M, lanes=(1, 2, 3, 4)) -> dict[int, np.ndarray]:
    """Straight label polylines over the whole ROI length."""
    xs = np.array([0.0, 46.07])
    return {lane: np.stack([xs, np.full(2, y0)], axis=1) for lane, y0 in zip(lanes, lines_y)}


def write_mini_tree(root, rng: np.random.Generator, frames_per_seq: int = 2) -> list[tuple[str, str, str]]:
    """A small K-Lane tree: 2 sequences, frames alternating train/test, painted ring clouds (binary PCD) and labels.

    Returns:
        (seq, ts, split) of every frame written.
    """
    from klane import io as kio
    from klane import labels

    written = []
    descs = []
    label = labels.rasterize_polylines(line_polylines())
    for s, words in ((1, ["urban", "daylight"]), (2, ["highway", "night"])):
        seq = f"seq_{s}"
        for k in range(frames_per_seq):
            ts = f"{s:06d}{k * 100_000_000:09d}"
            split = "train" if k % 2 == 0 else "test"
            paths = kio.frame_paths(root, seq, ts, split)
            cloud = paint(ring_ground(rng))
            names = ("x", "y", "z", "intensity", "reflectivity")
            kio.write_pcd(
                paths["pc"],
                {n: cloud[:, i].astype(np.float32) for i, n in enumerate(names[:4])}
                | {"reflectivity": cloud[:, 4].astype(np.uint16)},
                data="binary",
            )
            kio.write_label(paths["label"], label)
            if split == "test":
                occ = "occ1" if s == 2 else "occ0"
                descs.append(kio.TestDescription(ts, 3, tuple(words[::-1]) + (occ,)))
            written.append((seq, ts, split))
        kio.write_description(root / "train" / seq / "description.txt", words)
    kio.write_test_descriptions(root / "description_frames_test.txt", descs)
    return written
