"""K-Lane label grids: geometry, existence columns, validation, polylines <-> label (pure numpy).

Label orientation (docs/conventions.md): the grid is 144 x 144, row i at x = 0.32 * (144 - (i + 0.5)), col j at
y = 0.16 * (72 - (j + 0.5)); row 0 is farthest ahead, col 0 leftmost. A label file is (144, 150) uint8: columns
0..143 the grid (255 background, k in 0..5 lane line k), columns 144 + k the row-wise existence of lane k
(k when ABSENT in the row, 255 when present).

The labelling image is 1152 x 576 of 4 cm pixels in the same orientation: pixel (r, c) with
r = floor((46.08 - x) / 0.04), c = floor((11.52 - y) / 0.04); a grid cell is 8 x 4 pixels.

Rasterisation rule (K-Lane): every lane line is drawn one pixel wide on the labelling image; for each grid row and
each line, the line's cell is the cell holding most of its pixels in that row (first on ties); rows without a
pixel mark the line absent. Our conventions where the spec is silent: vertices map to pixels by the floor rule
above, consecutive vertex pixels are joined by a DDA walk (n = max(|dr|, |dc|) steps, each coordinate rounded
half up), which gives an 8-connected line with no gaps; segments are clipped to the ROI before walking; when
two lines claim the same cell the higher lane id is kept.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from klane import constants as C

__all__ = [
    "cell_center_xy",
    "conf_of",
    "existence_of",
    "grid_of",
    "grid_runs",
    "grid_to_polylines",
    "label_from_grid",
    "label_to_polylines",
    "label_to_proj",
    "polyline_pixels",
    "proj_to_label",
    "rasterize_polylines",
    "render_label_image",
    "validate_label",
    "xy_to_cell",
    "xy_to_image_pixel",
]

_ROWS, _COLS = C.LABEL_IMAGE_ROWS, C.LABEL_IMAGE_COLS
_PX_PER_ROW = _ROWS // C.GRID_ROWS  # 8 pixel rows per grid row
_PX_PER_COL = _COLS // C.GRID_COLS  # 4 pixel cols per grid col
_VALID_IDS = frozenset(range(C.NUM_LANES)) | {C.BACKGROUND}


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
    bad = np.setdiff1d(np.unique(grid), sorted(_VALID_IDS))
    if len(bad):
        raise ValueError(f"grid holds ids {bad.tolist()}, expected 0..{C.NUM_LANES - 1} or {C.BACKGROUND}")
    grid = grid.astype(np.uint8)
    return np.concatenate([grid, existence_of(grid)], axis=1)


def validate_label(label: np.ndarray) -> list[str]:
    """Problems of a label array (empty list when it is a valid K-Lane label)."""
    label = np.asarray(label)
    if label.shape != (C.GRID_ROWS, C.LABEL_COLS):
        return [f"shape {label.shape}, expected ({C.GRID_ROWS}, {C.LABEL_COLS})"]
    problems = []
    if label.dtype != np.uint8:
        problems.append(f"dtype {label.dtype}, expected uint8")
        if not np.issubdtype(label.dtype, np.integer):
            return problems
    grid = label[:, : C.GRID_COLS]
    bad = np.setdiff1d(np.unique(grid), sorted(_VALID_IDS))
    if len(bad):
        problems.append(f"grid values {bad.tolist()}, expected 0..{C.NUM_LANES - 1} or {C.BACKGROUND}")
    for k in range(C.NUM_LANES):
        per_row = (grid == k).sum(axis=1)
        multi = np.flatnonzero(per_row > 1)
        if len(multi):
            problems.append(f"lane {k} has more than one cell in row(s) {multi[:10].tolist()}")
        expected = np.where(per_row > 0, C.BACKGROUND, k)
        wrong = np.flatnonzero(label[:, C.GRID_COLS + k] != expected)
        if len(wrong):
            r = int(wrong[0])
            problems.append(
                f"existence column {C.GRID_COLS + k} wrong in {len(wrong)} row(s), e.g. row {r}: "
                f"{int(label[r, C.GRID_COLS + k])}, expected {int(expected[r])}"
            )
    return problems


# ---------------------------------------------------------------- polylines -> pixels
def _clip_segments(p0: np.ndarray, p1: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Liang-Barsky clip of segments p0 -> p1 ((S, 2) each) to the box [lo, hi]: (a, b, keep)."""
    d = p1 - p0
    t0 = np.zeros(len(p0))
    t1 = np.ones(len(p0))
    keep = np.ones(len(p0), dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis in range(2):
            for p, q in ((-d[:, axis], p0[:, axis] - lo[axis]), (d[:, axis], hi[axis] - p0[:, axis])):
                parallel = p == 0
                keep &= ~(parallel & (q < 0))
                t = q / p
                t0 = np.where(~parallel & (p < 0), np.maximum(t0, t), t0)
                t1 = np.where(~parallel & (p > 0), np.minimum(t1, t), t1)
    keep &= t0 <= t1
    return p0 + t0[:, None] * d, p0 + t1[:, None] * d, keep


def _walk(r0: np.ndarray, c0: np.ndarray, r1: np.ndarray, c1: np.ndarray) -> np.ndarray:
    """8-connected DDA pixels of every segment (r0, c0) -> (r1, c1) inclusive, concatenated: (n, 2) int64."""
    n = np.maximum(np.abs(r1 - r0), np.abs(c1 - c0))  # (S,)
    seg = np.repeat(np.arange(len(n)), n + 1)
    step = np.arange(len(seg)) - np.repeat(np.cumsum(n + 1) - (n + 1), n + 1)
    t = step / np.maximum(n[seg], 1)
    r = np.floor(r0[seg] + t * (r1 - r0)[seg] + 0.5).astype(np.int64)
    c = np.floor(c0[seg] + t * (c1 - c0)[seg] + 0.5).astype(np.int64)
    return np.stack([r, c], axis=1)


def polyline_pixels(xy: np.ndarray) -> np.ndarray:
    """Distinct labelling-image pixels (n, 2) int64 (row, col) of one polyline drawn one pixel wide, ROI-clipped.

    Args:
        xy: (N, 2) vertices x, y in metres (lidar frame); N >= 1.
    """
    xy = np.asarray(xy, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"polyline has shape {xy.shape}, expected (N, 2) x, y in metres")
    if not np.isfinite(xy).all():
        raise ValueError("polyline holds non-finite coordinates")
    # Clip in metres to the ROI shrunk by a hair, so every clipped point maps into the image.
    eps = 1e-9
    lo = np.array([C.ROI_X[0] + eps, C.ROI_Y[0] + eps])
    hi = np.array([C.ROI_X[1] - eps, C.ROI_Y[1] - eps])
    if len(xy) == 1:
        xy = np.concatenate([xy, xy])  # a single vertex: a zero-length segment
    a, b, keep = _clip_segments(xy[:-1], xy[1:], lo, hi)
    if not keep.any():
        return np.zeros((0, 2), dtype=np.int64)
    a, b = a[keep], b[keep]
    r0, c0 = xy_to_image_pixel(a[:, 0], a[:, 1])
    r1, c1 = xy_to_image_pixel(b[:, 0], b[:, 1])
    px = _walk(r0, c0, r1, c1)
    flat = np.unique(np.clip(px[:, 0], 0, _ROWS - 1) * _COLS + np.clip(px[:, 1], 0, _COLS - 1))
    return np.stack([flat // _COLS, flat % _COLS], axis=1)


def _check_polylines(polylines: Mapping[int, np.ndarray]) -> None:
    for k in polylines:
        if int(k) not in range(C.NUM_LANES):
            raise ValueError(f"lane id {k!r}, expected 0..{C.NUM_LANES - 1}")


def rasterize_polylines(polylines: Mapping[int, np.ndarray]) -> np.ndarray:
    """Polylines (lane id -> (N, 2) x, y in m) -> (144, 150) uint8 K-Lane label (the module docstring's rule)."""
    _check_polylines(polylines)
    grid = np.full((C.GRID_ROWS, C.GRID_COLS), C.BACKGROUND, dtype=np.uint8)
    for k in sorted(int(k) for k in polylines):
        px = polyline_pixels(polylines[k])
        if not len(px):
            continue
        cells = (px[:, 0] // _PX_PER_ROW) * C.GRID_COLS + px[:, 1] // _PX_PER_COL
        counts = np.bincount(cells, minlength=C.GRID_ROWS * C.GRID_COLS).reshape(C.GRID_ROWS, C.GRID_COLS)
        rows = np.flatnonzero(counts.any(axis=1))
        grid[rows, counts[rows].argmax(axis=1)] = k  # argmax returns the first maximum: first on ties
    return label_from_grid(grid)


def render_label_image(polylines: Mapping[int, np.ndarray]) -> np.ndarray:
    """bev_image_label: (1152, 576, 3) uint8, each line one 4 cm pixel wide in its lane colour, black elsewhere."""
    _check_polylines(polylines)
    image = np.zeros((_ROWS, _COLS, 3), dtype=np.uint8)
    for k in sorted(int(k) for k in polylines):
        px = polyline_pixels(polylines[k])
        image[px[:, 0], px[:, 1]] = C.LANE_COLOURS[k]
    return image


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
    out = {}
    for k in range(C.NUM_LANES):
        rows, cols = np.nonzero(grid == k)
        if len(rows):
            out[k] = _row_centres(rows, cols)
    return out


def label_to_polylines(label: np.ndarray) -> dict[int, np.ndarray]:
    """Lane id -> (N, 2) float64 cell centres (x, y in m) ordered by x ascending; lanes without a cell omitted."""
    return grid_to_polylines(grid_of(label))


def grid_runs(grid: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """Drawable pieces of a (144, 144) id grid (0..5, 255 = none), e.g. a predicted one.

    Per lane id, each 8-connected group of its cells (one id predicted on two painted lines gives two groups) becomes
    one point per grid row (as ``grid_to_polylines``), split wherever consecutive points are not in neighbouring
    rows. A run of one row is a single point (draw it as a dot); longer runs are polylines. Joining the cells one by
    one draws zig-zags, and joining groups draws chords.

    Returns:
        [(lane id, (N, 2) x, y in metres, x ascending), ...]
    """
    from scipy import ndimage  # heavy (about 0.3 s); only drawing needs it

    grid = grid_of(grid)
    runs: list[tuple[int, np.ndarray]] = []
    for lane in range(C.NUM_LANES):
        groups, count = ndimage.label(grid == lane, structure=np.ones((3, 3), bool))
        for g in range(1, count + 1):
            rows, cols = np.nonzero(groups == g)
            xy = _row_centres(rows, cols)
            row_of_point = np.unique(rows)[::-1]
            breaks = np.flatnonzero(np.abs(np.diff(row_of_point)) > 1) + 1
            runs += [(lane, piece) for piece in np.split(xy, breaks)]
    return runs
