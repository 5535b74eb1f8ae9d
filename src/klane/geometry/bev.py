"""Point clouds -> the two K-Lane network inputs and the labelling view (pure numpy, no torch).

Axis conventions (written once here, pinned by one-point tests in tests/geometry/test_bev.py):

- Lidar frame: x forward, y left, z up, metres.
- Projection image (``project``): 3 x 1152 x 1152, ``row = int(x / 0.04)``, ``col = int((y + 11.52) / 0.02)``.
  Row 0 is nearest the car, col 0 the rightmost (y = -11.52). Channels: 0 z, 1 intensity, 2 reflectivity.
- Pillar grid (``pillarize``): cell ``(floor(x / 0.32), floor((y + 11.52) / 0.16))``, same orientation as the
  projection image (x_cell 0 nearest, y_cell 0 rightmost); 144 x 144 cells.
- Labelling images (``bev_image_raster``: the stored bev_image; ``render_bev_image``: the labelling tool's view):
  1152 x 576 of 4 cm pixels in *label orientation* (row 0 farthest, col 0 leftmost), computed in float32 as the
  published pre-processor does: ``row = 1151 - floor(x / 0.04)``, ``col = 575 - floor((y + 11.52) / 0.04)``.

The network inputs are computed in float64 on the inputs (ASCII PCD values parse to float64, as in the published
devkit) and cast to float32 at the end; the labelling images in float32, as the pre-processor (C++ floats) did.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from klane import constants as C
from klane.errors import UnknownNameError
from klane.geometry.raster import disc_offsets

__all__ = [
    "as_columns",
    "bev_image_raster",
    "labelling_pixels",
    "pillarize",
    "project",
    "render_bev_image",
    "render_bev_view_from_raster",
]


def as_columns(points, fields: tuple[str, ...] = C.PCD_FIELDS) -> dict[str, np.ndarray]:
    """Return the named 1-D float64 columns of a structured array or a dict of 1-D arrays.

    Args:
        points: structured array (``klane.io.read_pcd`` output) or mapping of field name -> (N,) array.
        fields: the names needed.

    Raises:
        KeyError: a needed field is missing.
        ValueError: columns are not 1-D or differ in length.
    """
    if isinstance(points, np.ndarray) and points.dtype.names is not None:
        names = points.dtype.names
    elif isinstance(points, Mapping):
        names = tuple(points.keys())
    else:
        raise TypeError(f"points: expected a structured array or a dict of 1-D arrays, got {type(points).__name__}")
    missing = [f for f in fields if f not in names]
    if missing:
        raise UnknownNameError(f"points: missing field(s) {missing}; found {list(names)}")
    cols = {}
    for f in fields:
        col = np.asarray(points[f], dtype=np.float64)
        if col.ndim != 1:
            raise ValueError(f"points: field {f!r} has shape {col.shape}, expected 1-D")
        cols[f] = col
    lengths = {len(c) for c in cols.values()}
    if len(lengths) > 1:
        raise ValueError(f"points: fields have different lengths {sorted(lengths)}")
    return cols


def _last_occurrence(flat: np.ndarray) -> np.ndarray:
    """Indices of the last element of each distinct value of ``flat`` (the last point in file order wins)."""
    n = len(flat)
    _, first_in_reversed = np.unique(flat[::-1], return_index=True)
    return n - 1 - first_in_reversed


def project(points) -> np.ndarray:
    """Project a point cloud onto the network's BEV projection image.

    Points with 0.02 < x < 46.08, -11.52 < y < 11.52, -2.0 < z < 1.5 (strict) are kept. When several fall in
    one pixel the LAST in file order wins (not numpy's unspecified repeated-index assignment order).

    Args:
        points: structured array or dict with x, y, z (m), intensity, reflectivity, (N,) each.

    Returns:
        (3, 1152, 1152) float32: channel 0 z scaled from [-2.0, 1.5], 1 intensity from [0, 128],
        2 reflectivity from [0, 32768], each clipped to [0, 1]; 0 where no point. Projection orientation.
    """
    cols = as_columns(points)
    x, y, z = cols["x"], cols["y"], cols["z"]
    z_lo, z_hi = C.PROJ_Z_RANGE
    keep = (x > C.PROJ_X_MIN_M) & (x < C.ROI_X[1]) & (y > C.ROI_Y[0]) & (y < C.ROI_Y[1]) & (z > z_lo) & (z < z_hi)
    idx = np.flatnonzero(keep)
    size = C.PROJ_SIZE
    # int() truncates toward zero; all kept values are positive so astype(int64) is the same rule.
    # The clip only guards the last float ulp below the far/left edge, whose quotient may round up to 1152.
    row = np.minimum((x[idx] / C.PROJ_X_STEP_M).astype(np.int64), size - 1)
    col = np.minimum(((y[idx] - C.ROI_Y[0]) / C.PROJ_Y_STEP_M).astype(np.int64), size - 1)
    winners = _last_occurrence(row * size + col)
    src = idx[winners]
    row, col = row[winners], col[winners]

    image = np.zeros((3, size, size), dtype=np.float32)
    image[0, row, col] = np.clip((z[src] - z_lo) / (z_hi - z_lo), 0.0, 1.0)
    image[1, row, col] = np.clip(cols["intensity"][src] / C.PROJ_INTENSITY_MAX, 0.0, 1.0)
    image[2, row, col] = np.clip(cols["reflectivity"][src] / C.PROJ_REFLECTIVITY_MAX, 0.0, 1.0)
    return image


def pillarize(points) -> tuple[np.ndarray, np.ndarray]:
    """Build the recorder's pillar tensor (bev_tensor_<ts>.pickle without the leading batch dim).

    Rules (docs/benchmark.md): keep 0 <= x <= 46.08, -11.52 <= y <= 11.52, -3.5 <= z <= 0.5 (inclusive); group
    points by the cell of their own x, y; a pillar holds its first 32 points in file order. Features per point:
    ``x - x_cell*0.32``, ``y - (y_cell*0.16 - 11.52)`` (the point's own cell), ``z - 2.0``,
    ``min(intensity, 128) / 128``, and x, y, z minus the mean of the pillar's (kept, at most 32) points.
    The index row is ``(0, floor(mean_x / 0.32), floor((mean_y + 11.52) / 0.16))``; a point exactly on the far or
    left edge gives cell index 144, kept as is (consumers clip it to 143 when scattering).

    Pillar order (our convention): ascending (x_cell, y_cell) of the points' own cell. If more than 20736 cells
    are occupied (only possible with edge cells 144) the first 20736 in that order are kept.

    Returns:
        pillars (20736, 32, 7) float32, indices (20736, 3) int32; unused rows and point slots are zeros.
    """
    cols = as_columns(points, ("x", "y", "z", "intensity"))
    x, y, z, intensity = cols["x"], cols["y"], cols["z"], cols["intensity"]
    z_lo, z_hi = C.PILLAR_Z_RANGE
    keep = (x >= C.ROI_X[0]) & (x <= C.ROI_X[1]) & (y >= C.ROI_Y[0]) & (y <= C.ROI_Y[1]) & (z >= z_lo) & (z <= z_hi)
    idx = np.flatnonzero(keep)
    x, y, z, intensity = x[idx], y[idx], z[idx], intensity[idx]
    x_cell = np.floor(x / C.PILLAR_X_STEP_M).astype(np.int64)
    y_cell = np.floor((y - C.ROI_Y[0]) / C.PILLAR_Y_STEP_M).astype(np.int64)

    # 1. Group by own cell; a stable sort keeps file order inside each cell.
    key = x_cell * (C.PILLAR_GRID + 1) + y_cell
    order = np.argsort(key, kind="stable")
    key_sorted = key[order]
    starts = np.flatnonzero(np.r_[True, key_sorted[1:] != key_sorted[:-1]]) if len(key_sorted) else np.zeros(0, int)
    group = np.cumsum(np.r_[False, key_sorted[1:] != key_sorted[:-1]]) if len(key_sorted) else np.zeros(0, int)
    slot = np.arange(len(order)) - starts[group] if len(order) else np.zeros(0, int)

    # 2. First 32 points of each cell, at most 20736 pillars.
    sel = (slot < C.POINTS_PER_PILLAR) & (group < C.NUM_PILLARS)
    pts = order[sel]
    pillar, slot = group[sel], slot[sel]
    num_pillars = int(pillar.max()) + 1 if len(pillar) else 0

    # 3. Pillar means over the kept points.
    counts = np.bincount(pillar, minlength=num_pillars).astype(np.float64)
    mean_x = np.bincount(pillar, weights=x[pts], minlength=num_pillars) / np.maximum(counts, 1)
    mean_y = np.bincount(pillar, weights=y[pts], minlength=num_pillars) / np.maximum(counts, 1)
    mean_z = np.bincount(pillar, weights=z[pts], minlength=num_pillars) / np.maximum(counts, 1)

    # 4. Seven features.
    features = np.stack(
        [
            x[pts] - x_cell[pts] * C.PILLAR_X_STEP_M,
            y[pts] - (y_cell[pts] * C.PILLAR_Y_STEP_M + C.ROI_Y[0]),
            z[pts] - C.PILLAR_Z_OFFSET,
            np.minimum(intensity[pts], C.PILLAR_INTENSITY_MAX) / C.PILLAR_INTENSITY_MAX,
            x[pts] - mean_x[pillar],
            y[pts] - mean_y[pillar],
            z[pts] - mean_z[pillar],
        ],
        axis=1,
    )  # (P_kept, 7)
    pillars = np.zeros((C.NUM_PILLARS, C.POINTS_PER_PILLAR, C.PILLAR_FEATURES), dtype=np.float32)
    pillars[pillar, slot] = features
    indices = np.zeros((C.NUM_PILLARS, 3), dtype=np.int32)
    indices[:num_pillars, 1] = np.floor(mean_x / C.PILLAR_X_STEP_M)
    indices[:num_pillars, 2] = np.floor((mean_y - C.ROI_Y[0]) / C.PILLAR_Y_STEP_M)
    return pillars, indices


def labelling_pixels(points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ROI points of the labelling images, in file order: (row, col, intensity).

    The pre-processor's rules (docs/labelling-files.md): PCL PassThrough on x, y, z in turn with
    inclusive float32 bounds 0 <= x <= 46.08, -11.52 <= y <= 11.52, -3.5 <= z <= 0.5 (NaN drops out, the (0, 0, 0)
    no-return points pass); pixel ``x_idx = floor(x / 0.04)``, ``y_idx = floor((y + 11.52) / 0.04)`` in float32,
    ``row = 1151 - x_idx``, ``col = 575 - y_idx``; a point whose pixel falls outside the image (x or y on the far
    edge) is dropped.

    Returns:
        row, col (P,) int64 and intensity (P,) float32 of the kept points, in file order.
    """
    cols = as_columns(points, ("x", "y", "z", "intensity"))
    f32 = np.float32
    x, y, z = (cols[k].astype(f32) for k in ("x", "y", "z"))
    (x_lo, x_hi), (y_lo, y_hi), (z_lo, z_hi) = (map(f32, r) for r in (C.ROI_X, C.ROI_Y, C.LABELLING_Z_RANGE))
    keep = (x >= x_lo) & (x <= x_hi) & (y >= y_lo) & (y <= y_hi) & (z >= z_lo) & (z <= z_hi)
    step = f32(C.LABEL_IMAGE_PIXEL_M)
    x_idx = np.floor((x[keep] - x_lo) / step).astype(np.int64)
    y_idx = np.floor((y[keep] - y_lo) / step).astype(np.int64)
    rows, ncols = C.LABEL_IMAGE_ROWS, C.LABEL_IMAGE_COLS
    row, col = rows - 1 - x_idx, ncols - 1 - y_idx
    inside = (row >= 0) & (row < rows) & (col >= 0) & (col < ncols)
    return row[inside], col[inside], cols["intensity"][keep][inside].astype(f32)


def bev_image_raster(points) -> np.ndarray:
    """The released bev_image: (1152, 576) float32, each pixel the RAW intensity of its LAST ROI point in file
    order, 0 where none (the pre-processor's ``bev_f``; :func:`labelling_pixels` says which points and where)."""
    row, col, intensity = labelling_pixels(points)
    ncols = C.LABEL_IMAGE_COLS
    winners = _last_occurrence(row * ncols + col)
    image = np.zeros((C.LABEL_IMAGE_ROWS, ncols), dtype=np.float32)
    image[row[winners], col[winners]] = intensity[winners]
    return image


def _view_value(intensity: np.ndarray) -> np.ndarray:
    """uint8 v = floor(256 * min(I, 100) / 100) in float32, 255 at I = 100 (the C++ cast overflows to 0 there)."""
    f32 = np.float32
    capped = np.minimum(intensity.astype(f32), f32(C.VIEW_INTENSITY_MAX))
    v = np.floor(f32(256.0) * capped / f32(C.VIEW_INTENSITY_MAX))
    return np.clip(np.nan_to_num(v, nan=0.0), 0, 255).astype(np.uint8)


def _paint_discs(image: np.ndarray, row, col, value, radius: int, channel: int) -> None:
    """Filled cv2.circle discs of ``radius`` in file order (a later disc wins a pixel): the pixel becomes black
    but for ``channel``, which takes the disc's value."""
    if not len(row):
        return
    dx, dy = disc_offsets(radius)
    r = (row[:, None] + dy[None, :]).reshape(-1)
    c = (col[:, None] + dx[None, :]).reshape(-1)
    v = np.repeat(value, len(dx))
    rows, ncols = image.shape[:2]
    inside = (r >= 0) & (r < rows) & (c >= 0) & (c < ncols)
    r, c, v = r[inside], c[inside], v[inside]
    winners = _last_occurrence(r * ncols + c)
    image[r[winners], c[winners]] = 0
    image[r[winners], c[winners], channel] = v[winners]


def _draw_view(row, col, intensity) -> np.ndarray:
    """The three passes of the pre-processor's view over points (row, col, intensity) in file order, as RGB."""
    image = np.zeros((C.LABEL_IMAGE_ROWS, C.LABEL_IMAGE_COLS, 3), dtype=np.uint8)
    value = _view_value(intensity)
    capped = np.minimum(intensity, np.float32(C.VIEW_INTENSITY_MAX))
    grey = ~(capped >= C.VIEW_RED_MIN)  # as the C++ test: NaN counts as grey (shown black, v = 0)
    red = (capped >= C.VIEW_RED_MIN) & (capped < C.VIEW_GREEN_MIN)
    green = capped >= C.VIEW_GREEN_MIN
    ncols = C.LABEL_IMAGE_COLS
    g_row, g_col, g_val = row[grey], col[grey], value[grey]
    winners = _last_occurrence(g_row * ncols + g_col)
    image[g_row[winners], g_col[winners]] = g_val[winners, None]
    _paint_discs(image, row[red], col[red], value[red], C.VIEW_RED_RADIUS, channel=0)
    _paint_discs(image, row[green], col[green], value[green], C.VIEW_GREEN_RADIUS, channel=1)
    return image


def render_bev_image(points) -> np.ndarray:
    """The labelling view the published tool shows: (1152, 576, 3) uint8 RGB, label orientation, 4 cm pixels.

    Over the ROI points of :func:`labelling_pixels`, in file order, with ``v = floor(2.56 * min(I, 100))``
    (255 at I = 100): intensity below 10 sets the pixel to grey (v, v, v); then 10 <= I < 30 draws a filled
    red disc of radius 2 (13 pixels) of red value v; then I >= 30 a filled green disc of radius 1 (5 pixels) of
    green value v. Pixel for pixel what the pre-processor's cv::circle calls draw (BGR there, RGB here). Asphalt
    is a faint grey and paint stands out as red and green dots.
    """
    return _draw_view(*labelling_pixels(points))


def render_bev_view_from_raster(raster: np.ndarray) -> np.ndarray:
    """An approximate labelling view from a released bev_image alone (when the frame has no point cloud).

    Each non-zero pixel stands for one point of its raw intensity, taken in raster order: where the cloud is
    at hand, :func:`render_bev_image` is exact (the raster keeps only the last point of a pixel, not the order).
    """
    raster = np.asarray(raster, dtype=np.float32)
    expected = (C.LABEL_IMAGE_ROWS, C.LABEL_IMAGE_COLS)
    if raster.shape != expected:
        raise ValueError(f"bev_image raster has shape {raster.shape}, expected {expected}")
    row, col = np.nonzero(raster)
    return _draw_view(row.astype(np.int64), col.astype(np.int64), raster[row, col])
