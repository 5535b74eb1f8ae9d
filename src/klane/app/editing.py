"""Editing existing labels: lanes open as few-point polylines, and lanes the user did not touch keep their cells.

``klane.geometry.labels.label_to_polylines`` gives one cell centre per label row (up to 144 points a lane): exact
but hard to edit. :func:`editable_polylines` fits a polyline with few vertices to those centres. The K-Lane rule
rasterises a segment from its end pixels only, so no polyline is guaranteed to give back a label drawn by another
tool cell for cell; therefore a save names the lanes the user left as loaded (:func:`merge_unchanged`) and those
keep their cells (and label-image pixels) exactly.
"""

from __future__ import annotations

import itertools

import numpy as np

from klane import constants as C
from klane.geometry import labels as L

FIT_TOLERANCE_M = 0.12  # every cell centre within this of the fitted polyline (a cell is 0.16 m wide)
MAX_REFINEMENTS = 30


def _rdp_mask(xy: np.ndarray, tolerance_m: float) -> np.ndarray:
    """Ramer-Douglas-Peucker: which vertices of ``xy`` (N, 2) metres to keep at ``tolerance_m`` (endpoints always)."""
    n = len(xy)
    keep = np.zeros(n, dtype=bool)
    keep[[0, -1]] = True
    stack = [(0, n - 1)]
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        seg = xy[b] - xy[a]
        rel = xy[a + 1 : b] - xy[a]
        length = float(np.hypot(*seg))
        dist = (
            np.hypot(rel[:, 0], rel[:, 1]) if length == 0 else np.abs(seg[0] * rel[:, 1] - seg[1] * rel[:, 0]) / length
        )
        worst = int(np.argmax(dist))
        if dist[worst] > tolerance_m:
            mid = a + 1 + worst
            keep[mid] = True
            stack += [(a, mid), (mid, b)]
    return keep


def simplify(xy: np.ndarray, tolerance_m: float) -> np.ndarray:
    """The vertices of ``xy`` (N, 2) metres that Ramer-Douglas-Peucker keeps at ``tolerance_m``."""
    if len(xy) < 3 or tolerance_m <= 0:
        return xy
    return xy[_rdp_mask(xy, tolerance_m)]


def _fit(x: np.ndarray, y: np.ndarray, knots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The polyline with vertices at x[knots] closest (least squares) to the points (x, y), and its y at every x.

    Returns:
        ((K, 2) vertices in metres, (N,) the polyline's y at each x).
    """
    xs = x[knots]
    seg = np.clip(np.searchsorted(xs, x, side="right") - 1, 0, len(knots) - 2)
    t = (x - xs[seg]) / (xs[seg + 1] - xs[seg])
    basis = np.zeros((len(x), len(knots)))  # hat functions: basis[i, j] = weight of knot j at x[i]
    basis[np.arange(len(x)), seg] = 1 - t
    basis[np.arange(len(x)), seg + 1] = t
    values = np.clip(np.linalg.lstsq(basis, y, rcond=None)[0], C.ROI_Y[0] + 1e-6, C.ROI_Y[1] - 1e-6)
    return np.stack([xs, values], axis=1), basis @ values


def fit_lane(xy: np.ndarray) -> np.ndarray:
    """Few vertices close to a chain of cell centres ``xy`` (N, 2) metres, x strictly ascending.

    1. Knots where Ramer-Douglas-Peucker keeps vertices at the tolerance.
    2. Fit the polyline through the knots to all centres (least squares: their rounding to cells averages out).
    3. While a centre lies farther than the tolerance from the fit, add the worst one of each stretch as a knot.
    """
    if len(xy) < 3:
        return xy
    x, y = xy[:, 0], xy[:, 1]
    keep = _rdp_mask(xy, FIT_TOLERANCE_M)
    for _ in range(MAX_REFINEMENTS):
        vertices, at = _fit(x, y, np.flatnonzero(keep))
        err = np.abs(at - y)
        if err.max() <= FIT_TOLERANCE_M:
            return vertices
        # Add the worst interior centre of every stretch whose points or end knots miss the tolerance. The fitted
        # knots need not pass through their own centres, so the worst point may be a knot already: adding it again
        # would change nothing and the loop would stall with a bad fit (then every centre came back as a vertex).
        added = False
        for a, b in itertools.pairwise(np.flatnonzero(keep)):
            if b - a < 2 or err[a : b + 1].max() <= FIT_TOLERANCE_M:
                continue
            keep[a + 1 + int(np.argmax(err[a + 1 : b]))] = True
            added = True
        if not added:
            break
    return xy


def editable_polylines(label: np.ndarray) -> tuple[dict[int, np.ndarray], list[int]]:
    """Lane id -> (N, 2) x, y metres with few points, and the lanes whose polyline gives back exactly their cells
    (the others keep their cells through :func:`merge_unchanged` when saved untouched)."""
    grid = L.grid_of(label)
    out, exact = {}, []
    for k, chain in L.label_to_polylines(label).items():
        out[k] = fit_lane(chain)
        if np.array_equal(L.grid_of(L.rasterize_polylines({k: out[k]})) == k, grid == k):
            exact.append(k)
    return out, exact


def merge_unchanged(
    polylines: dict[int, np.ndarray], unchanged: list[int], old_label: np.ndarray, old_image: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """The label and label image to save: drawn lanes as the labelling tool draws them, ``unchanged`` lanes with
    their pixels from the current label image, lanes applied in id order (a later lane owns a crossing pixel);
    the label is the tool's counting over that image, so unchanged lanes keep the cells their pixels give.
    Without a current image, unchanged lanes keep their cells from ``old_label`` and are drawn from
    ``polylines`` (their exact pixels are unknown).

    Args:
        polylines: lane id -> (N, 2) x, y metres for every lane to draw (unchanged lanes' entries are ignored).
        unchanged: lane ids to keep as they are in ``old_label``.
        old_label: (144, 150) uint8, the label file the page loaded.
        old_image: (1152, 576, 3) uint8 label image in the released palette (BGR tool colours), or None.
    """
    if old_image is None:
        old_grid = L.grid_of(old_label)
        grid = np.full((C.GRID_ROWS, C.GRID_COLS), C.BACKGROUND, dtype=np.uint8)
        for k in sorted(set(polylines) | set(unchanged)):
            grid[(old_grid if k in unchanged else L.grid_of(L.rasterize_polylines({k: polylines[k]}))) == k] = k
        return L.label_from_grid(grid), L.render_label_image(polylines)
    drawn = L.label_image_lanes(L.render_label_image({k: v for k, v in polylines.items() if k not in unchanged}))
    kept = L.label_image_lanes(old_image)
    ids = np.full(drawn.shape, C.BACKGROUND, dtype=np.uint8)
    for k in sorted(set(polylines) | set(unchanged)):
        ids[(kept if k in unchanged else drawn) == k] = k
    image = np.zeros((*ids.shape, 3), dtype=np.uint8)
    lane = ids != C.BACKGROUND
    image[lane] = np.asarray(C.TOOL_LANE_COLOURS_BGR, dtype=np.uint8)[ids[lane]]
    return L.count_label_image(image), image
