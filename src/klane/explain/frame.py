"""Explain one frame of a tree: load its input the way every predictor does, capture the network's blocks and
attention (klane.explain.capture) and draw the pictures (klane.explain.pictures); pick a default query cell on an occluded
lane (a lidar shadow) or the ego lane.
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.ndimage import maximum_filter

from klane import constants as C
from klane.data.batches import frame_batch
from klane.explain.capture import Explanation, capture
from klane.explain.pictures import bev_picture, render_attention, render_features, render_input, render_lane_attention
from klane.geometry.bev import as_columns
from klane.geometry.labels import cell_center_xy, grid_of, xy_to_cell
from klane.io import read_label, read_pcd
from klane.io.prediction import class_ids, lane_ids

log = logging.getLogger(__name__)

PICTURES = ("input", "features", "attention", "lane_attention")  # what explain_frame may return, in order


def default_query(label_grid: np.ndarray, points=None, min_x_m: float = 10.0) -> tuple[int, int]:
    """A query cell: on an occluded lane when there is one, else the centre of the ego lane.

    A labelled cell counts as occluded when no lidar return lies within 2 cells of it and something above the road
    (a return more than 0.3 m over the ground band, e.g. a vehicle) lies nearer in the same direction (within
    half a degree of azimuth): a shadow, not one of the gaps between far rings. Cells nearer than ``min_x_m`` are
    ignored. Among the occluded cells the lane with the most of them wins and its middle cell is returned.

    Args:
        label_grid: (144, 144) lane ids / 255, label orientation.
        points: the frame's cloud with x, y, z (anything klane.bev.as_columns takes), or None.
        min_x_m: nearest x considered for occlusion.
    """
    grid = np.asarray(label_grid)
    if points is not None:
        occluded = occluded_cells(grid, points, min_x_m)
        if occluded.any():
            lane = int(np.bincount(grid[occluded], minlength=C.NUM_LANES).argmax())
            r, c = np.nonzero(occluded & (grid == lane))
            k = np.argsort(r)[len(r) // 2]
            return int(r[k]), int(c[k])
    mid = grid.shape[0] // 2
    left, right = np.nonzero(grid[mid] == 2)[0], np.nonzero(grid[mid] == 3)[0]
    if len(left) and len(right):
        return mid, (int(left[0]) + int(right[0])) // 2
    return mid, grid.shape[1] // 2


_OBSTACLE_Z_M = -1.2  # above the ground band (road near z = -1.5)
_AZIMUTH_BIN_DEG = 0.25


def occluded_cells(label_grid: np.ndarray, points, min_x_m: float = 10.0) -> np.ndarray:
    """(144, 144) bool: labelled cells in a lidar shadow (see ``default_query``)."""
    cols = as_columns(points, fields=("x", "y", "z"))
    x, y, z = cols["x"], cols["y"], cols["z"]
    seen = maximum_filter(_occupancy(x, y), size=5, mode="constant") > 0
    rows, colz = np.nonzero((label_grid != C.BACKGROUND) & ~seen)
    cx, cy = cell_center_xy(rows, colz)
    keep = cx >= min_x_m
    rows, colz, cx, cy = rows[keep], colz[keep], cx[keep], cy[keep]
    out = np.zeros(label_grid.shape, bool)
    obstacle = (z > _OBSTACLE_Z_M) & (x > 0.5)
    if not len(rows) or not obstacle.any():
        return out
    n_bins = int(180 / _AZIMUTH_BIN_DEG)
    nearest = np.full(n_bins + 2, np.inf)  # padded by one bin each side

    def bins(xs, ys):
        return np.clip(((np.degrees(np.arctan2(ys, xs)) + 90.0) / _AZIMUTH_BIN_DEG).astype(int), 0, n_bins - 1) + 1

    np.minimum.at(nearest, bins(x[obstacle], y[obstacle]), np.hypot(x[obstacle], y[obstacle]))
    b = bins(cx, cy)
    blocker = np.minimum(np.minimum(nearest[b - 1], nearest[b]), nearest[b + 1])
    shadow = blocker < np.hypot(cx, cy) - 0.5
    out[rows[shadow], colz[shadow]] = True
    return out


def _occupancy(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(144, 144) uint8: 1 on label cells holding at least one return of the ROI."""
    keep = (x > C.PROJ_X_MIN_M) & (x < C.ROI_X[1]) & (y > C.ROI_Y[0]) & (y < C.ROI_Y[1])
    r, c = xy_to_cell(x[keep], y[keep])
    r, c = np.asarray(r), np.asarray(c)
    inside = (r >= 0) & (r < C.GRID_ROWS) & (c >= 0) & (c < C.GRID_COLS)
    occ = np.zeros((C.GRID_ROWS, C.GRID_COLS), np.uint8)
    occ[r[inside], c[inside]] = 1
    return occ


def prediction_grid(exp: Explanation) -> np.ndarray:
    """The decoded lane ids of the captured forward (conf_cls_idx: class where conf > 0.5, else 255)."""
    return lane_ids(exp.conf, class_ids(exp.cls_logits))


def explain_frame(model, index, ts: str, query: tuple[int, int] | None = None) -> dict[str, np.ndarray]:
    """Pictures that explain the model on frame ``ts`` of a klane.io.DatasetIndex.

    Args:
        model: a klane LaneNet (put in eval mode here).
        index: the tree's DatasetIndex.
        ts: the frame's time string.
        query: label cell (row, col) for the attention maps; default ``default_query`` (occluded lane or ego lane).

    Returns:
        {"input": BEV | label | prediction, "features": block heatmaps, "attention": query attention per block
        (GFC-T backbones only), "lane_attention": lane-to-lane attention per lane-correlation block (RowRef networks
        only)}, each an (H, W, 3) uint8 RGB array.
    """
    record = index.frame(ts)
    points = read_pcd(record.paths["pc"]) if record.has("pc") else None
    label_grid = grid_of(read_label(record.paths["label"])) if record.has("label") else None
    if query is None:
        if label_grid is not None:
            query = default_query(label_grid, points)
        else:
            query = (C.GRID_ROWS // 2, C.GRID_COLS // 2)
    model.eval()
    exp = capture(model, frame_batch(model, record), query=query)
    bev_rgb = bev_picture(points)
    cls = class_ids(exp.cls_logits)  # the drawing rule is the demo's (klane.vis.panels.prediction_picture)
    images = {"input": render_input(bev_rgb, label_grid, exp.conf, cls), "features": render_features(exp)}
    if exp.query_maps:
        images["attention"] = render_attention(exp, bev_rgb, label_grid)
    if exp.lane_attention:
        images["lane_attention"] = render_lane_attention(exp)
    log.debug("explain %s: query %s, %d blocks", ts, query, len(exp.features))
    return images
