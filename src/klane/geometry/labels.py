"""K-Lane label grids: geometry, existence columns, validation, polylines <-> label (pure numpy).

Label orientation (docs/conventions.md): the grid is 144 x 144, row i at x = 0.32 * (144 - (i + 0.5)), col j at
y = 0.16 * (72 - (j + 0.5)); row 0 is farthest ahead, col 0 leftmost. A label file is (144, 150) uint8: columns
0..143 the grid (255 background, k in 0..5 lane line k), columns 144 + k the row-wise existence of lane k
(k when ABSENT in the row, 255 when present).

The labelling image is 1152 x 576 of 4 cm pixels in the same orientation: pixel (r, c) with
r = floor((46.08 - x) / 0.04), c = floor((11.52 - y) / 0.04); a grid cell is 8 x 4 pixels.

Rasterisation rule: the published labelling tool's (annotation/src/gui_qt/mainframe.py; docs/labelling-files.md).
Each lane is drawn one pixel wide on the labelling image, consecutive vertex pixels joined by
``cv2.line(img, later, earlier, colour, thickness=1)`` (LINE_8, Bresenham: klane.geometry.raster), lanes in id order,
so where lines cross the later (higher) lane owns the pixel. Then per grid row and lane the lane's cell is the cell
holding most of its pixels (first on ties), and lanes write their cells in id order 0..5 (a higher lane overwrites
a lower one's cell). The existence columns follow the pixels: a lane is present in a row where it has a pixel,
even when a higher lane took its cell there. Our conventions where the tool is silent: vertices in metres map to
pixels by the floor rule above (the tool only saw pixels); a single vertex is one pixel (``cv2.line(p, p)``);
vertices beyond 1000 km are refused (OpenCV's clipping arithmetic needs them in range).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from klane import constants as C
from klane.geometry.raster import line_pixels

__all__ = [
    "cell_center_xy",
    "cells_to_polylines",
    "conf_of",
    "count_label_image",
    "existence_of",
    "grid_of",
    "grid_run_cells",
    "grid_runs",
    "grid_to_polylines",
    "label_from_grid",
    "label_image_lanes",
    "label_to_polylines",
    "label_to_proj",
    "label_value_problems",
    "overwritten_rows",
    "polyline_pixels",
    "proj_to_label",
    "rasterize_polylines",
    "render_label_image",
    "snap_click",
    "validate_label",
    "xy_to_cell",
    "xy_to_image_pixel",
]

_ROWS, _COLS = C.LABEL_IMAGE_ROWS, C.LABEL_IMAGE_COLS
_PX_PER_ROW = _ROWS // C.GRID_ROWS  # 8 pixel rows per grid row
_PX_PER_COL = _COLS // C.GRID_COLS  # 4 pixel cols per grid col


# ---------------------------------------------------------------- geometry
def cell_center_xy(row, col) -> tuple:
    """Centre (x_m, y_m) of label cell(s) (row, col); scalars or arrays, float64."""
    row = np.asarray(row, dtype=np.float64)
    col = np.asarray(col, dtype=np.float64)
    x = C.CELL_X_M * (C.GRID_ROWS - (row + 0.5))
    y = C.CELL_Y_M * (C.GRID_COLS / 2 - (col + 0.5))
    if x.ndim == 0:
        return float(x), float(y)
    return x, y


def _label_oriented_index(x_m, y_m, step_x_m: float, step_y_m: float) -> tuple:
    """(row, col) of a label-orientation raster (row 0 farthest, col 0 leftmost) with the given steps: ints for
    scalars, int64 arrays otherwise; possibly outside the raster."""
    x = np.asarray(x_m, dtype=np.float64)
    y = np.asarray(y_m, dtype=np.float64)
    row = np.floor((C.ROI_X[1] - x) / step_x_m).astype(np.int64)
    col = np.floor((C.ROI_Y[1] - y) / step_y_m).astype(np.int64)
    if row.ndim == 0:
        return int(row), int(col)
    return row, col


def xy_to_cell(x_m, y_m) -> tuple:
    """Label cell (row, col) containing (x_m, y_m): ints (or int64 arrays), possibly outside 0..143."""
    return _label_oriented_index(x_m, y_m, C.CELL_X_M, C.CELL_Y_M)


def xy_to_image_pixel(x_m, y_m) -> tuple:
    """Pixel (row, col) of the 1152 x 576 labelling image containing (x_m, y_m); may be outside the image."""
    return _label_oriented_index(x_m, y_m, C.LABEL_IMAGE_PIXEL_M, C.LABEL_IMAGE_PIXEL_M)


def proj_to_label(a: np.ndarray) -> np.ndarray:
    """Projection orientation -> label orientation: flip the last two axes (a view)."""
    return np.asarray(a)[..., ::-1, ::-1]


def label_to_proj(a: np.ndarray) -> np.ndarray:
    """Label orientation -> projection orientation: flip the last two axes (a view)."""
    return np.asarray(a)[..., ::-1, ::-1]


# ---------------------------------------------------------------- grids
def _check_label_shape(label: np.ndarray) -> np.ndarray:
    label = np.asarray(label)
    if label.shape != (C.GRID_ROWS, C.LABEL_COLS):
        raise ValueError(f"label has shape {label.shape}, expected ({C.GRID_ROWS}, {C.LABEL_COLS})")
    return label


def grid_of(label: np.ndarray) -> np.ndarray:
    """The (144, 144) id grid of a (144, 150) label (ids 0..5, 255 background). A (144, 144) grid passes through."""
    label = np.asarray(label)
    if label.shape == (C.GRID_ROWS, C.GRID_COLS):
        return label
    return _check_label_shape(label)[:, : C.GRID_COLS]


def conf_of(label: np.ndarray) -> np.ndarray:
    """(144, 144) uint8: 1 where the grid is a lane (not 255), else 0."""
    return (grid_of(label) != C.BACKGROUND).astype(np.uint8)


def existence_of(grid: np.ndarray) -> np.ndarray:
    """(144, 6) uint8 existence columns of a grid: k where lane k is absent in the row, 255 where present."""
    grid = grid_of(grid)
    present = np.stack([(grid == k).any(axis=1) for k in range(C.NUM_LANES)], axis=1)  # (144, 6)
    ids = np.broadcast_to(np.arange(C.NUM_LANES, dtype=np.uint8), present.shape)
    return np.where(present, np.uint8(C.BACKGROUND), ids).astype(np.uint8)


def label_from_grid(grid: np.ndarray) -> np.ndarray:
    """(144, 150) uint8 label from a (144, 144) id grid, existence columns derived from the grid.

    Raises:
        ValueError: wrong shape or ids outside {0..5, 255}.
    """
    grid = np.asarray(grid)
    if grid.shape != (C.GRID_ROWS, C.GRID_COLS):
        raise ValueError(f"grid has shape {grid.shape}, expected ({C.GRID_ROWS}, {C.GRID_COLS})")
    bad = np.setdiff1d(np.unique(grid), C.LANE_IDS)
    if len(bad):
        raise ValueError(f"grid holds ids {bad.tolist()}, expected 0..{C.NUM_LANES - 1} or {C.BACKGROUND}")
    grid = grid.astype(np.uint8)
    return np.concatenate([grid, existence_of(grid)], axis=1)


_MAX_REPORTED = 3


def _where(mask: np.ndarray) -> str:
    rows, cols = np.nonzero(mask)
    cells = ", ".join(f"({r}, {c})" for r, c in zip(rows[:_MAX_REPORTED], cols[:_MAX_REPORTED]))
    return cells + (", ..." if len(rows) > _MAX_REPORTED else "")


def label_value_problems(label: np.ndarray) -> list[str]:
    """The grid cells of a (144, 150) label that hold no lane id (0..5 or 255), as one problem, or none."""
    grid = label[:, : C.GRID_COLS]
    bad = ~np.isin(grid, C.LANE_IDS)
    if not bad.any():
        return []
    values = sorted({int(v) for v in np.unique(grid[bad])})
    message = (
        f"{int(bad.sum())} grid cell(s) hold values {values[:5]} (expected lane ids 0..{C.NUM_LANES - 1} "
        f"or {C.BACKGROUND}) at (row, col) {_where(bad)}"
    )
    return [message]


def overwritten_rows(grid: np.ndarray, k: int) -> np.ndarray:
    """(144,) bool: rows where lane k has no cell but a higher lane has one (the tool's counting lets a higher
    lane overwrite lane k's cell and still marks lane k present there)."""
    higher = (grid > k) & (grid < C.NUM_LANES)
    return ~(grid == k).any(axis=1) & higher.any(axis=1)


def validate_label(label: np.ndarray) -> list[str]:
    """The problems of a label array (docs/format.md); an empty list when it is a valid K-Lane label. The one label
    validator: klane check, the pickle readers (klane.io, as ``validate_label_array``) and the app use it.

    Checks: shape (144, 150) and dtype uint8; grid values are lane ids 0..5 or 255; each lane occupies at
    most one cell per row; existence column 144 + k holds 255 where lane k has a cell in that row and k where
    it is absent. A row where lane k has no cell but a higher lane has one may say either: the labelling tool
    marks lane k present there when a higher lane took its cell (:func:`overwritten_rows`).
    """
    label = np.asarray(label)
    if label.shape != (C.GRID_ROWS, C.LABEL_COLS):
        return [f"shape {label.shape}, expected {(C.GRID_ROWS, C.LABEL_COLS)}"]
    if label.dtype != np.uint8:
        return [f"dtype {label.dtype}, expected uint8"]
    problems = label_value_problems(label)
    grid = label[:, : C.GRID_COLS]
    for k in range(C.NUM_LANES):
        counts = (grid == k).sum(axis=1)  # (144,) cells of lane k per row
        multi = np.flatnonzero(counts > 1)
        if multi.size:
            problems.append(
                f"lane {k} has more than one cell in row(s) {multi[:_MAX_REPORTED].tolist()}"
                + (" ..." if multi.size > _MAX_REPORTED else "")
            )
        column = label[:, C.GRID_COLS + k]
        expected = np.where(counts > 0, C.BACKGROUND, k).astype(np.uint8)
        may_be_overwritten = overwritten_rows(grid, k) & (column == C.BACKGROUND)
        wrong = np.flatnonzero((column != expected) & ~may_be_overwritten)
        if wrong.size:
            r = int(wrong[0])
            state = "present" if counts[r] else "absent"
            problems.append(
                f"existence column {C.GRID_COLS + k} disagrees with the grid in {wrong.size} row(s): row {r} has "
                f"{int(column[r])}, expected {int(expected[r])} (lane {k} {state})"
            )
    return problems


# ---------------------------------------------------------------- polylines -> pixels
MAX_VERTEX_M = 1.0e6  # vertices beyond this are refused (the clipping products must stay exact in int64)


def _vertex_pixels(xy) -> tuple[np.ndarray, np.ndarray]:
    """(col, row) int64 pixels of a polyline's vertices (N, 2) x, y metres; possibly outside the image."""
    xy = np.asarray(xy, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2 or not len(xy):
        raise ValueError(f"polyline has shape {xy.shape}, expected (N, 2) x, y in metres with N >= 1")
    if not np.isfinite(xy).all():
        raise ValueError("polyline holds non-finite coordinates")
    if np.abs(xy).max() > MAX_VERTEX_M:
        raise ValueError(f"polyline has a vertex beyond {MAX_VERTEX_M:g} m: {np.abs(xy).max():g} m")
    row, col = xy_to_image_pixel(xy[:, 0], xy[:, 1])
    return np.atleast_1d(col), np.atleast_1d(row)


def _polyline_flat_pixels(xy) -> np.ndarray:
    """Flat pixel indices (row * 576 + col) one polyline paints, in drawing order (repeats kept)."""
    col, row = _vertex_pixels(xy)
    if len(col) == 1:
        col, row = np.repeat(col, 2), np.repeat(row, 2)
    # The tool calls cv2.line(img, new click, previous click): the later vertex is the first end.
    _, c, r = line_pixels(col[1:], row[1:], col[:-1], row[:-1], _COLS, _ROWS)
    return r * _COLS + c


def polyline_pixels(xy: np.ndarray) -> np.ndarray:
    """Distinct labelling-image pixels (n, 2) int64 (row, col) of one polyline drawn as the tool draws it.

    Args:
        xy: (N, 2) vertices x, y in metres (lidar frame); N >= 1.
    """
    flat = np.unique(_polyline_flat_pixels(xy))
    return np.stack([flat // _COLS, flat % _COLS], axis=1)


def _check_polylines(polylines: Mapping[int, np.ndarray]) -> None:
    for k in polylines:
        if int(k) not in range(C.NUM_LANES):
            raise ValueError(f"lane id {k!r}, expected 0..{C.NUM_LANES - 1}")


def _owned_pixels(polylines: Mapping[int, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(flat pixel, lane id) of every painted pixel, each pixel owned by the last lane drawn over it (id order)."""
    _check_polylines(polylines)
    flats, ids = [], []
    for k in sorted(int(k) for k in polylines):
        flat = _polyline_flat_pixels(polylines[k])
        flats.append(flat)
        ids.append(np.full(len(flat), k, dtype=np.uint8))
    if not flats:
        return np.zeros(0, np.int64), np.zeros(0, np.uint8)
    flat, lane = np.concatenate(flats), np.concatenate(ids)
    rev_unique, first_in_reversed = np.unique(flat[::-1], return_index=True)
    return rev_unique, lane[len(flat) - 1 - first_in_reversed]


def _count_lanes(flat: np.ndarray, lane: np.ndarray) -> np.ndarray:
    """The tool's counting (its "Finish" button) over painted pixels (flat index, owning lane): a (144, 150) label."""
    cells = C.GRID_ROWS * C.GRID_COLS
    cell = (flat // _COLS // _PX_PER_ROW) * C.GRID_COLS + (flat % _COLS) // _PX_PER_COL
    counts = np.bincount(lane.astype(np.int64) * cells + cell, minlength=C.NUM_LANES * cells)
    counts = counts.reshape(C.NUM_LANES, C.GRID_ROWS, C.GRID_COLS)
    label = np.full((C.GRID_ROWS, C.LABEL_COLS), C.BACKGROUND, dtype=np.uint8)
    for k in range(C.NUM_LANES):
        present = counts[k].any(axis=1)
        rows = np.flatnonzero(present)
        label[rows, counts[k][rows].argmax(axis=1)] = k  # argmax: the first maximum; a higher k overwrites
        label[~present, C.GRID_COLS + k] = k
    return label


def rasterize_polylines(polylines: Mapping[int, np.ndarray]) -> np.ndarray:
    """Polylines (lane id -> (N, 2) x, y in m) -> (144, 150) uint8 K-Lane label (the module docstring's rule):
    the label the tool's counting gives over :func:`render_label_image` of the same polylines."""
    return _count_lanes(*_owned_pixels(polylines))


def render_label_image(polylines: Mapping[int, np.ndarray]) -> np.ndarray:
    """bev_image_label: (1152, 576, 3) uint8 in OpenCV's BGR order, each line one 4 cm pixel wide in the tool's
    lane colour (klane.constants.TOOL_LANE_COLOURS_BGR), black elsewhere."""
    flat, lane = _owned_pixels(polylines)
    image = np.zeros((_ROWS * _COLS, 3), dtype=np.uint8)
    image[flat] = np.asarray(C.TOOL_LANE_COLOURS_BGR, dtype=np.uint8)[lane]
    return image.reshape(_ROWS, _COLS, 3)


def label_image_lanes(image: np.ndarray) -> np.ndarray:
    """(1152, 576) uint8 lane id of each pixel of a released bev_image_label (BGR tool colours), 255 elsewhere:
    what the tool's colour test (pixel == lane k's colour) finds."""
    image = np.asarray(image)
    if image.shape != (_ROWS, _COLS, 3):
        raise ValueError(f"label image has shape {image.shape}, expected {(_ROWS, _COLS, 3)}")
    code = _colour_code(image)  # one int a pixel: a colour test per lane is one comparison
    ids = np.full((_ROWS, _COLS), C.BACKGROUND, dtype=np.uint8)
    for k, colour in enumerate(C.TOOL_LANE_COLOURS_BGR):
        ids[code == _colour_code(np.array(colour))] = k
    return ids


def _colour_code(image: np.ndarray) -> np.ndarray:
    """(..., 3) uint8 colours -> (...,) int32 codes, equal exactly where the colours are equal."""
    image = np.asarray(image).astype(np.int32, copy=False)
    return (image[..., 0] << 16) | (image[..., 1] << 8) | image[..., 2]


def count_label_image(image: np.ndarray) -> np.ndarray:
    """The tool's counting over a released bev_image_label: the (144, 150) label it saves beside it."""
    ids = label_image_lanes(image).reshape(-1)
    flat = np.flatnonzero(ids != C.BACKGROUND)
    return _count_lanes(flat, ids[flat])


def snap_click(col, row) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where the tool puts a click at integer pixel (col, row): a click within 8 pixels of the border snaps.

    The tool's rules, tested in this order (get_img_point_status, set_point_in_img): top band (row < 8): row 0;
    left band (col < 8, row < 1144): col down to its cell's left edge (col // 4 * 4); right band (col >= 568,
    row < 1144): col up to its cell's right edge; bottom band (row >= 1144): row 1151; elsewhere unchanged. A
    click outside the image is refused.

    Returns:
        (col, row, inside): int64 arrays (scalars broadcast to 0-d), ``inside`` False where the click is refused.
    """
    col = np.asarray(col, dtype=np.int64)
    row = np.asarray(row, dtype=np.int64)
    off, gx, gy = C.BORDER_SNAP_PX, _PX_PER_COL, _PX_PER_ROW
    inside = (col >= 0) & (col < _COLS) & (row >= 0) & (row < _ROWS)
    top = inside & (row < off)
    left = inside & ~top & (col < off) & (row < _ROWS - off)
    right = inside & ~top & (col >= _COLS - off) & (row < _ROWS - off)
    bottom = inside & (row >= _ROWS - off)
    new_row = np.where(top, 0, np.where(bottom, (row // gy + 1) * gy - 1, row))
    new_col = np.where(left, col // gx * gx, np.where(right, (col // gx + 1) * gx - 1, col))
    return new_col, new_row, inside


def _row_centres(rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """(N, 2) float64 x, y in metres: per distinct grid row of the cells (rows, cols), the centre of that row's
    cells (mean column), ordered by x ascending (row descending)."""
    uniq, inverse = np.unique(rows, return_inverse=True)
    mean_col = np.bincount(inverse, weights=cols) / np.bincount(inverse)
    x, y = cell_center_xy(uniq[::-1], mean_col[::-1])
    return np.stack([np.atleast_1d(x), np.atleast_1d(y)], axis=1)


def grid_to_polylines(grid: np.ndarray) -> dict[int, np.ndarray]:
    """Lane id -> (N, 2) float64 x, y in metres of a (144, 144) id grid (or a (144, 150) label): one point per grid
    row holding the lane, the centre of its cells in that row, ordered by x ascending; lanes without a cell omitted.

    A valid label has one cell per lane and row, so its polylines are exactly the cell centres.
    """
    grid = grid_of(grid)
    # the lane cells, row-major (flat indices: np.nonzero of a 2D array costs 10x more)
    rows, cols = np.divmod(np.flatnonzero((grid != C.BACKGROUND) & (grid < C.NUM_LANES)), grid.shape[1])
    return cells_to_polylines(rows, cols, grid[rows, cols])


def cells_to_polylines(rows: np.ndarray, cols: np.ndarray, lanes: np.ndarray) -> dict[int, np.ndarray]:
    """``grid_to_polylines`` of the lane cells given: (row, col) of each cell in row-major order and its lane id
    0..5 (what grid_to_polylines finds in a grid)."""
    if not len(rows):
        return {}
    # (lane, row) bins, lane-major: the mean column of each lane's cells per row (bincount in cell order, no sort)
    keys = np.asarray(lanes).astype(np.int64) * C.GRID_ROWS + rows
    count = np.bincount(keys, minlength=C.NUM_LANES * C.GRID_ROWS)
    held = np.flatnonzero(count)[::-1]  # lanes and rows descending: each lane's points x ascending
    mean_col = np.bincount(keys, weights=cols, minlength=C.NUM_LANES * C.GRID_ROWS)[held] / count[held]
    x, y = cell_center_xy(held % C.GRID_ROWS, mean_col)
    xy = np.stack([x, y], axis=1)
    lane_of = held // C.GRID_ROWS
    ends = np.flatnonzero(lane_of[1:] != lane_of[:-1]) + 1
    bounds = [0, *ends.tolist(), len(held)]
    lanes = lane_of[bounds[:-1]].tolist()
    return {lanes[i]: xy[bounds[i] : bounds[i + 1]] for i in range(len(lanes) - 1, -1, -1)}


def label_to_polylines(label: np.ndarray) -> dict[int, np.ndarray]:
    """Lane id -> (N, 2) float64 cell centres (x, y in m) ordered by x ascending; lanes without a cell omitted."""
    return grid_to_polylines(grid_of(label))


def grid_run_cells(grid: np.ndarray) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """The cells of each connected run of a (144, 144) id grid: per lane id, each 8-connected group of its cells,
    split wherever the group skips a grid row. Returns [(lane id, rows, cols), ...] (int64 arrays), lanes in id
    order, groups in scipy.ndimage.label order, pieces from near to far."""
    from scipy import ndimage  # heavy (about 0.3 s); only drawing and lane instances need it

    grid = grid_of(grid)
    runs: list[tuple[int, np.ndarray, np.ndarray]] = []
    for lane in range(C.NUM_LANES):
        groups, count = ndimage.label(grid == lane, structure=np.ones((3, 3), bool))
        for g in range(1, count + 1):
            rows, cols = np.nonzero(groups == g)
            row_of_point = np.unique(rows)[::-1]  # near (high row) to far
            breaks = np.flatnonzero(np.abs(np.diff(row_of_point)) > 1) + 1
            for piece in np.split(row_of_point, breaks):
                keep = np.isin(rows, piece)
                runs.append((lane, rows[keep].astype(np.int64), cols[keep].astype(np.int64)))
    return runs


def grid_runs(grid: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """Drawable pieces of a (144, 144) id grid (0..5, 255 = none), e.g. a predicted one.

    Per lane id, each 8-connected group of its cells (one id predicted on two painted lines gives two groups) becomes
    one point per grid row (as ``grid_to_polylines``), split wherever consecutive points are not in neighbouring
    rows (``grid_run_cells``). A run of one row is a single point (draw it as a dot); longer runs are polylines.
    Joining the cells one by one draws zig-zags, and joining groups draws chords.

    Returns:
        [(lane id, (N, 2) x, y in metres, x ascending), ...]
    """
    return [(lane, _row_centres(rows, cols)) for lane, rows, cols in grid_run_cells(grid)]
