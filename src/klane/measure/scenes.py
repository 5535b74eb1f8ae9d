"""Scene figures of a WRITTEN K-Lane tree: occlusion levels and frames without a vehicle in the ROI (numpy only).

Everything is measured from the files a reader gets (description_frames_test.txt, the .pcd clouds, the label
grids), never from a generator's internals, so the same figures can be taken on a real K-Lane tree and on a
K-Lane-Sim tree and set side by side (docs/sim.md: real K-Lane has occ4/occ5/occ6 in 128/41/3 of about
7.7k test frames, about 2 % with occ4 or more, and urban frames without a vehicle in the ROI are rare).

- :func:`occlusion_counts` -- test frames per occlusion level, from description_frames_test.txt.
- :func:`vehicle_in_roi` -- whether one frame's cloud holds a vehicle-sized cluster on the labelled road.
- :func:`scene_stats` -- both, per tree, with the shares split by urban / highway (description.txt).
"""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path

import numpy as np

from klane import constants as C
from klane.constants import OCC_CONDITIONS
from klane.geometry.labels import cell_center_xy, grid_of
from klane.io.index import TEST_DESCRIPTIONS, DatasetIndex
from klane.io.pcd import read_pcd
from klane.io.pickles import read_label
from klane.io.text import read_description, read_test_descriptions

# What counts as "a vehicle in the ROI": non-ground points 0.35-2.35 m above a road at z ~ -1.55
# (sensor frame), laterally between the outermost labelled lines, 0-46 m ahead, forming a cluster of at least
# VEHICLE_MIN_POINTS points inside a CLUSTER_CELL_M x CLUSTER_CELL_M window (a car seen end-on at 46 m still
# gives ~40 points on an OS2-64; a pole, a sign post or a few noise points do not).
Z_RANGE = (-1.2, 0.8)
X_RANGE_M = C.ROI_X
LINE_MARGIN_M = 0.3  # keep this far inside the outermost lines (paint, kerb stones)
CLUSTER_CELL_M = 2.0  # cells of the occupancy grid; a cluster is any 2 x 2 block of cells (4 m x 4 m)
VEHICLE_MIN_POINTS = 30

# Centres of the label grid's rows (x) and columns (y), klane.geometry.labels' rule.
_ROW_X, _COL_Y = cell_center_xy(np.arange(C.GRID_ROWS), np.arange(C.GRID_COLS))


def occlusion_counts(path: str | os.PathLike) -> dict[str, int]:
    """Test frames per occlusion word (occ0..occ6, all seven keys) in a description_frames_test.txt."""
    counts = Counter(desc.occlusion for desc in read_test_descriptions(path).values())
    return {occ: counts.get(occ, 0) for occ in OCC_CONDITIONS}


def road_span(label: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per label row (GRID_ROWS, far to near) the lateral interval between the outermost labelled lines (NaN if < 2)."""
    grid = grid_of(label)
    present = grid != 255
    y = np.where(present, _COL_Y[None, :], np.nan)
    n = present.sum(axis=1)
    with np.errstate(all="ignore"):
        lo, hi = (
            np.nanmin(np.where(n[:, None] >= 2, y, np.nan), axis=1),
            np.nanmax(np.where(n[:, None] >= 2, y, np.nan), axis=1),
        )
    return lo, hi


def vehicle_in_roi(points: dict[str, np.ndarray], label: np.ndarray) -> bool:
    """Whether a frame's cloud holds a vehicle-sized cluster of points on the road between the outermost lines.

    ``points``: columns x, y, z as a reader returns them (zeros for no return); ``label``: the (144, 150) grid.
    """
    x, y, z = (np.asarray(points[k], dtype=np.float64) for k in ("x", "y", "z"))
    lo, hi = road_span(label)
    ok = np.isfinite(lo)
    if ok.sum() < 2:
        return False
    # Rows run far to near; np.interp needs increasing x.
    rx, rlo, rhi = _ROW_X[ok][::-1], lo[ok][::-1], hi[ok][::-1]
    sel = (x > X_RANGE_M[0]) & (x <= X_RANGE_M[1]) & (z > Z_RANGE[0]) & (z <= Z_RANGE[1])
    sel &= (x >= rx[0] - 1.0) & (x <= rx[-1] + 1.0)  # where lines are labelled (1 m either side)
    x, y = x[sel], y[sel]
    keep = (y > np.interp(x, rx, rlo) + LINE_MARGIN_M) & (y < np.interp(x, rx, rhi) - LINE_MARGIN_M)
    x, y = x[keep], y[keep]
    if len(x) < VEHICLE_MIN_POINTS:
        return False
    ix = np.floor(x / CLUSTER_CELL_M).astype(np.int64)
    iy = np.floor((y + 12.0) / CLUSTER_CELL_M).astype(np.int64)
    nx, ny = int(ix.max()) + 2, int(iy.max()) + 2
    grid = np.zeros((nx, ny), np.int64)
    np.add.at(grid, (ix, iy), 1)
    block = grid[:-1, :-1] + grid[1:, :-1] + grid[:-1, 1:] + grid[1:, 1:]
    return bool(block.max() >= VEHICLE_MIN_POINTS)


def scene_stats(root: str | os.PathLike, max_frames: int | None = None) -> dict:
    """Occlusion levels and vehicle-free shares of the tree at ``root``.

    Returns a dict: ``test_frames``, ``occ`` (occ0..occ6 counts), ``occ4_plus_share``, and per scene kind
    (``urban`` / ``highway``, from each sequence's description.txt) ``frames`` and ``without_vehicle`` (counts
    over labelled frames with a cloud, the first ``max_frames`` of each kind when given) and
    ``without_vehicle_share``.
    """
    index = DatasetIndex(Path(root), strict=False)
    desc = Path(root) / TEST_DESCRIPTIONS
    occ = occlusion_counts(desc) if desc.is_file() else dict.fromkeys(OCC_CONDITIONS, 0)
    test = sum(occ.values())
    out: dict = {
        "test_frames": test,
        "occ": occ,
        "occ4_plus_share": (occ["occ4"] + occ["occ5"] + occ["occ6"]) / test if test else 0.0,
    }
    kinds: dict[str, str] = {}
    per = {"urban": [0, 0], "highway": [0, 0]}
    for rec in index.frames:
        if "pc" not in rec.paths or "label" not in rec.paths or not rec.seq:
            continue
        if rec.seq not in kinds:
            words = read_description(index.sequence_dir(rec.seq) / "description.txt", strict=False)
            kinds[rec.seq] = "urban" if "urban" in words else "highway" if "highway" in words else ""
        kind = kinds[rec.seq]
        if kind not in per or (max_frames is not None and per[kind][0] >= max_frames):
            continue
        per[kind][0] += 1
        per[kind][1] += not vehicle_in_roi(read_pcd(rec.paths["pc"]), read_label(rec.paths["label"]))
    for kind, (n, without) in per.items():
        out[kind] = {"frames": n, "without_vehicle": without, "without_vehicle_share": without / n if n else 0.0}
    return out
