"""A model's lanes as proposals to accept: per-lane polylines fitted to the predicted cells and, when the frame's
cloud is at hand, laid onto the lidar paint under them.

A network's decoded lane map (klane.io.prediction's rule) is a poor polyline as it stands: a lane comes in pieces
(it fades where paint is worn or hidden and comes back), pieces of one line carry different lane ids, a stray
blob of cells has a lane id of its own, and the cells stop where the network stops seeing (short of the lidar's
blind zone near the car, and well before the far edge). A labeller then redraws the lane instead of accepting it.
:func:`proposal_lanes` turns the map into lines a labeller can take as they are:

1. **Pieces.** Each 8-connected run of one lane id (``klane.geometry.labels.grid_runs``), one point per grid row;
   runs of fewer than ``MIN_PIECE_ROWS`` rows are specks and dropped.
2. **Lines.** Pieces join into lines, longest first: a piece joins the line whose course (its points, extended
   straight beyond its ends) it follows within ``JOIN_TOL_M`` (+ ``JOIN_TOL_SLOPE`` a metre of gap), whatever the
   lane ids; a piece that leaves the line at an angle (``FORK_SLOPE``) forks off and stays apart. A lane split in
   two becomes one line; two lines that one id covers stay two.
3. **Paint** (with a cloud). The bright ground returns (``z`` in ``PAINT_Z_M``, intensity >= ``PAINT_MIN``) within
   ``SNAP_TOL_M`` of a line, per metre of road (:func:`lay_on_paint`), replace the network's points there, and
   the points between move by the paint's median offset from them (a network a cell off). A metre whose dots
   spread across the line (a stop line, a chevron) is no line's paint.
4. **The road's course** (:class:`RoadShape`), shared by its lines: a polynomial fitted to all lines up to
   ``SHAPE_NEAR_M``, and beyond ``BEND_FROM_M`` a bend that lays the most far paint under all the lines at their
   offsets (:func:`fit_bend`; it must gain ``BEND_MIN_GAIN`` over the straight course). Lines then join where
   they run one after the other at the same offset from it, and network points that stray from a line's offset
   (``OUTLIER_M``) go.
5. **Following the paint** from each line's ends (:func:`follow_paint`: a window that widens with the distance
   from the last paint seen, gaps of at most ``MAX_GAP_M``; paint nearer another line is that line's). Beyond
   what was seen a line runs beside the road's course: on to the near edge when seen within ``NEAR_REACH_M``
   (the car stands in its lane, where the lidar sees no ground), on to the far edge when seen beyond
   ``FAR_FROM_M``.
6. **Uncertain lines left out**: seen over less than ``MIN_LINE_M``; (with a cloud) with paint under less than
   ``MIN_PAINT_SHARE`` of the metres where the lidar sees ground beside them (a kerb, a barrier, a made-up line),
   except the ego lane's line on a side that has none (:func:`_ego_lines`); the weaker of two lines closer than
   ``MIN_SEP_M`` (:func:`drop_crowded`).
7. **Lane ids by the K-Lane rule** (klane-format.md, :func:`number_lines`): each line's offset from the road's
   course at its near end, 2, 1, 0 to the left and 3, 4, 5 to the right, one id per lane width outwards, so a
   line the model missed leaves its id out. Lines beyond the third on a side are not labelled (K-Lane's rule).

Each line becomes one y per grid row between its ends, and then few vertices (``klane.app.editing.fit_lane``).
Torch-free, numpy only; the app's start route (``GET /api/frames/{ts}/start?source=model``) calls it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from klane import constants as C
from klane.app.editing import fit_lane
from klane.geometry.labels import grid_runs

MIN_PIECE_ROWS = 3  # a run of fewer grid rows is a speck, not a piece of lane
JOIN_TOL_M = 0.25  # a piece joins a line whose course it follows within this (at no gap) ...
JOIN_TOL_SLOPE = 0.01  # ... plus this per metre of gap between them
MAX_JOIN_GAP_M = 20.0
FORK_SPAN_M = 5.0
FORK_SLOPE = 0.04  # a piece that leaves a line's course by this much a metre forks off it (a diverge)
PIECE_GAP_M = 20.0  # pieces join across at most this before the road's course is known
OFFSET_JOIN_M = 0.5  # lines one after the other at offsets from the road's course this close are one line
OVERLAP_M = 2.0
END_FIT_M = 10.0  # a line's course beyond an end: the straight fit of its last metres
PAINT_Z_M = (-2.0, -1.35)  # the road under a roof-mounted lidar (klane.heuristic's ground band)
PAINT_MIN = 10.0  # intensity of paint (K-Lane: paint 10-30, asphalt about 3)
BIN_M = 1.0  # the paint's offset is measured per metre of road
SNAP_TOL_M = 0.35  # paint this close to a line is its paint
NEAREST_M = 0.12  # of that, only what lies within this of the nearest: not a line beside it
MIN_BIN_POINTS = 2
STRIPE_SPAN_M = 1.0  # paint spread this wide across a line in one metre is a transverse marking ...
STRIPE_SHARE = 0.6  # ... unless this share of it lies on the line
MIN_SHIFT_BINS = 3  # metres of paint under a line that move the network's points between them
FOLLOW_TOL_M = 0.3  # following paint beyond an end: the window ...
FOLLOW_TOL_SLOPE = 0.02  # ... widening per metre from the last paint seen
MAX_GAP_M = 12.0  # paint may stop this long (dashes, worn paint, sparse far rings) and the line goes on
NEAR_REACH_M = 14.0  # support this near: the line goes on to the near edge (under the car)
FAR_FROM_M = 15.0  # support this far: the line goes on to the far edge (lines rarely end inside the view)
MIN_LINE_M = 6.0
MIN_PAINT_SHARE = 0.1  # of a line's metres within reach of the lidar
SMOOTH_M = 2.0  # a line's points: a running median over this many metres either side
SHAPE_MIN_M = 8.0  # lines seen over this long shape the road's course
SHAPE_TRIM_M = 0.4
SHAPE_LINE_RMS_M = 0.2
SHAPE_GAIN = 1.2  # a degree 2 course must fit this much better than a straight one
SHAPE_NEAR_M = 25.0
OFFSET_SPAN_M = 15.0
BEND_FROM_M = 20.0
BEND_C2 = np.linspace(-0.006, 0.006, 49)  # 1 / (2 R): radii down to about 80 m
BEND_C3 = np.linspace(-0.0002, 0.0002, 21)
BEND_TOL_M = 0.2
BEND_PRIOR = 0.5  # score points a full-scale bend costs (of two bends that fit alike, the milder wins)
BEND_MIN_POINTS = 6
BEND_CELL_WEIGHT = 0.25  # a network's far cell against a paint dot
BEND_MIN_GAIN = 2.5  # score points (paint dots on a line) a bend must gain over the straight course
LANE_WIDTH_M = 3.3  # K-Lane-Sim and K-Lane: about 3.2 m; measured from the ego lane's lines when both are seen
LANE_WIDTH_RANGE_M = (2.5, 4.5)
EGO_REACH = 1.0  # the nearest line farther than a lane width from the car is not the ego lane's
MIN_EGO_ROWS = 6
OUTLIER_M = 0.3
OUTLIER_SPAN_M = 5.0
MIN_SEP_M = 2.0  # lines closer than this are one too many ...
MIN_SIDE_M = 5.0  # ... where both run over at least this


@dataclass
class Line:
    """A line being built: anchor points (x ascending, metres) and where they came from."""

    x: np.ndarray
    y: np.ndarray
    votes: dict[int, int] = field(default_factory=dict)  # lane id -> grid rows of the network's cells
    paint_bins: int = 0  # metres of road where paint lies under the line
    reach_bins: int = 0  # metres of the line the lidar sees ground at (paint could be seen)
    shape: object = None  # the road's course (RoadShape) the line runs beside beyond its ends, once known

    @property
    def lo(self) -> float:
        return float(self.x[0])

    @property
    def hi(self) -> float:
        return float(self.x[-1])

    def course(self, xq) -> np.ndarray:
        """y of the line at ``xq``: between the anchors piecewise linear, beyond an end the straight fit of the
        last END_FIT_M metres."""
        xq = np.asarray(xq, float)
        out = np.interp(xq, self.x, self.y)
        for beyond, near in (
            (xq < self.lo, self.x <= self.lo + END_FIT_M),
            (xq > self.hi, self.x >= self.hi - END_FIT_M),
        ):
            if beyond.any():
                if self.shape is None:
                    out[beyond] = _straight(self.x[near], self.y[near], xq[beyond])
                else:  # beside the road's course, at the offset of the line's last metres
                    off = float(np.median(self.y[near] - self.shape(self.x[near])))
                    out[beyond] = self.shape(xq[beyond]) + off
        return out


class RoadShape:
    """The road's course shared by its lines, through the car (y = 0 at x = 0; each line runs at its own offset):
    a polynomial of degree 1 or 2 fitted to the lines' points up to SHAPE_NEAR_M (where a network's cells are
    reliable), and beyond BEND_FROM_M a bend of its own, ``c2 (x - BEND_FROM_M)^2 + c3 (x - BEND_FROM_M)^3``, where
    the paint of all lines together says so (:func:`fit_bend`). Lines of one road run side by side: a line seen
    only near the car goes on beside the ones seen farther, and the sparse far paint of every line adds up."""

    def __init__(self, coef: np.ndarray, bend: tuple[float, float] = (0.0, 0.0)):
        self.coef = np.asarray(coef, float)  # a1, a2
        self.bend = bend

    def __call__(self, x) -> np.ndarray:
        x = np.asarray(x, float)
        out = x * (self.coef[0] + x * self.coef[1])
        t = np.maximum(x - BEND_FROM_M, 0.0)
        return out + t * t * (self.bend[0] + t * self.bend[1])

    def with_bend(self, bend: tuple[float, float]) -> RoadShape:
        return RoadShape(self.coef, bend)

    @classmethod
    def fit(cls, lines: list[Line]) -> RoadShape | None:
        """The near polynomial from the points of lines at least SHAPE_MIN_M long (none: None)."""
        use = [ln for ln in lines if ln.hi - ln.lo >= SHAPE_MIN_M and ln.lo < SHAPE_NEAR_M]
        if not use:
            return None
        best = None
        for degree in (1, 2):
            coef, rms = _fit_shape(use, degree)
            if best is None or rms < best[1] / SHAPE_GAIN:  # a bend must earn its keep
                best = (coef, rms)
        return cls(best[0])


def _fit_shape(use: list[Line], degree: int) -> tuple[np.ndarray, float]:
    """(a1, a2) and the RMS residual of the shared course of ``use`` (points up to SHAPE_NEAR_M) with per-line
    offsets; points off by more than SHAPE_TRIM_M from a fit, and lines that do not run beside the others (their
    RMS over SHAPE_LINE_RMS_M: a line that merges or diverges), are left out of the next."""
    near = [ln.x <= SHAPE_NEAR_M for ln in use]
    x = np.concatenate([ln.x[m] for ln, m in zip(use, near)])
    y = np.concatenate([ln.y[m] for ln, m in zip(use, near)])
    which = np.concatenate([np.full(int(m.sum()), i) for i, m in enumerate(near)])
    a = np.zeros((len(x), degree + len(use)))
    for d in range(degree):
        a[:, d] = x ** (d + 1)
    a[np.arange(len(x)), degree + which] = 1.0
    keep = np.ones(len(x), bool)
    for _ in range(3):
        sol = np.linalg.lstsq(a[keep], y[keep], rcond=None)[0]
        res = a @ sol - y
        n = np.maximum(np.bincount(which, minlength=len(use)), 1)
        line_rms = np.sqrt(np.bincount(which, res**2, minlength=len(use)) / n)
        new = (np.abs(res) <= SHAPE_TRIM_M) & (line_rms[which] <= SHAPE_LINE_RMS_M)
        if new.sum() < degree + len(use) + 2 or np.array_equal(new, keep):
            break
        keep = new
    coef = np.zeros(2)
    coef[:degree] = sol[:degree]
    return coef, float(np.sqrt(np.mean(res[keep] ** 2)))


def offset_of(line: Line, shape: RoadShape, near_m: float = OFFSET_SPAN_M) -> float:
    """A line's offset from the road's course: the median over its nearest ``near_m`` metres."""
    m = line.x <= line.lo + near_m
    return float(np.median(line.y[m] - shape(line.x[m])))


def fit_bend(shape: RoadShape, lines: list[Line], paint: np.ndarray) -> RoadShape:
    """The road's bend beyond BEND_FROM_M that lays the most paint (x > BEND_FROM_M) under the lines, each at its
    offset from the course (a grid search over c2, c3; the straight course wins a tie)."""
    far = paint[paint[:, 0] > BEND_FROM_M]
    use = [ln for ln in lines if ln.lo < BEND_FROM_M]
    if len(far) < BEND_MIN_POINTS or not use:
        return shape
    cells = [np.stack([ln.x, ln.y], 1)[ln.x > BEND_FROM_M] for ln in lines]  # the network's far points count too
    weight = np.concatenate([np.ones(len(far)), np.full(sum(len(c) for c in cells), BEND_CELL_WEIGHT)])
    far = np.concatenate([far, *cells])
    offs = np.array([offset_of(ln, shape) for ln in use])
    base = shape(far[:, 0])
    t = far[:, 0] - BEND_FROM_M
    best, best_score = (0.0, 0.0), -np.inf
    for c3 in BEND_C3:  # every c2 at once: courses (c2, point), distances to the nearest line (c2, point)
        course = base[None, :] + (t * t)[None, :] * (BEND_C2[:, None] + t[None, :] * c3)
        d = np.min(np.abs(far[None, :, 1, None] - course[:, :, None] - offs[None, None, :]), axis=2)
        score = np.sum(weight[None, :] * np.clip(1 - (d / BEND_TOL_M) ** 2, 0, None), axis=1)
        score -= BEND_PRIOR * (np.abs(BEND_C2) / BEND_C2[-1] + abs(c3) / BEND_C3[-1])
        i = int(np.argmax(score))
        if score[i] > best_score + 1e-9:
            best, best_score = (float(BEND_C2[i]), float(c3)), float(score[i])
        if c3 == 0:
            straight = float(score[np.argmin(np.abs(BEND_C2))])
    if best_score - straight < BEND_MIN_GAIN:  # a few stray dots do not bend the road
        return shape
    return shape.with_bend(best)


def _straight(x: np.ndarray, y: np.ndarray, xq: np.ndarray) -> np.ndarray:
    if len(x) < 2 or np.ptp(x) < 1.0:
        return np.full(len(xq), float(np.median(y)))
    a, b = np.polyfit(x, y, 1)
    return a * xq + b


def _merge(line: Line, x: np.ndarray, y: np.ndarray) -> None:
    """Anchors (x, y) into ``line``: where both have points in a grid row, their mean."""
    xs, ys = np.concatenate([line.x, x]), np.concatenate([line.y, y])
    keys = np.round(xs / C.CELL_X_M).astype(np.int64)
    _, inv = np.unique(keys, return_inverse=True)
    line.x = np.bincount(inv, xs) / np.bincount(inv)
    line.y = np.bincount(inv, ys) / np.bincount(inv)
    order = np.argsort(line.x)
    line.x, line.y = line.x[order], line.y[order]


def pieces_of(ids: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """(lane id, (N, 2) x, y metres) of each run of a decoded (144, 144) id grid of at least MIN_PIECE_ROWS rows."""
    return [(lane, xy) for lane, xy in grid_runs(ids) if len(xy) >= MIN_PIECE_ROWS]


def _continues(line: Line, x: np.ndarray, y: np.ndarray, max_gap: float = MAX_JOIN_GAP_M) -> float | None:
    """How far (median metres) the points (x, y) lie from ``line``'s course, when they follow it (within the
    tolerance of the gap between them, at most ``max_gap``); None when they do not."""
    gap = max(line.lo - x[-1], x[0] - line.hi, 0.0)
    if gap > max_gap:
        return None
    err = float(np.median(np.abs(line.course(x) - y)))
    if err > JOIN_TOL_M + JOIN_TOL_SLOPE * gap:
        return None
    if np.ptp(x) >= FORK_SPAN_M and line.hi - line.lo >= FORK_SPAN_M:  # a line that forks off runs at an angle
        end = line.x >= line.hi - FORK_SPAN_M if x[0] >= line.hi else line.x <= line.lo + FORK_SPAN_M
        if np.ptp(line.x[end]) >= FORK_SPAN_M / 2:
            slope = np.polyfit(x, y - line.course(x), 1)[0]
            if abs(slope) > FORK_SLOPE:
                return None
    return err


def _joins(a: Line, x: np.ndarray, y: np.ndarray, max_gap: float = MAX_JOIN_GAP_M) -> float | None:
    """``_continues`` either way: the points follow ``a``'s course, or ``a``'s anchors follow theirs."""
    other = Line(x, y)
    other.shape = a.shape
    back = _continues(other, a.x, a.y, max_gap) if len(x) >= MIN_PIECE_ROWS else None
    errs = [e for e in (_continues(a, x, y, max_gap), back) if e is not None]
    return min(errs) if errs else None


def join_pieces(pieces: list[tuple[int, np.ndarray]]) -> list[Line]:
    """Lines from pieces, longest piece first: each joins the line it continues (see the module doc), else starts
    one."""
    lines: list[Line] = []
    for lane, xy in sorted(pieces, key=lambda p: -len(p[1])):
        x, y = xy[:, 0], xy[:, 1]
        fits = [(err, i) for i, line in enumerate(lines) if (err := _joins(line, x, y, PIECE_GAP_M)) is not None]
        if not fits:
            lines.append(Line(x.copy(), y.copy(), {lane: len(x)}))
        else:
            best = lines[min(fits)[1]]
            _merge(best, x, y)
            best.votes[lane] = best.votes.get(lane, 0) + len(x)
    return lines


def _same_offset(a: Line, b: Line) -> float | None:
    """The difference of the offsets of ``a`` and ``b`` from the road's course when they run at the same offset
    (within OFFSET_JOIN_M) and hardly side by side (overlapping by at most OVERLAP_M); else None."""
    if min(a.hi, b.hi) - max(a.lo, b.lo) > OVERLAP_M:
        return None
    d = float(np.median(a.y - a.shape(a.x)) - np.median(b.y - b.shape(b.x)))
    return d if abs(d) <= OFFSET_JOIN_M else None


def join_lines(lines: list[Line]) -> list[Line]:
    """Lines that continue one another (now that their course beyond an end follows the road's) become one."""
    lines = sorted(lines, key=lambda ln: -len(ln.x))
    out: list[Line] = []
    for line in lines:
        fits = [(err, i) for i, other in enumerate(out) if (err := _joins(other, line.x, line.y)) is not None]
        if not fits and line.shape is not None:  # beside the road's course at the same offset, not side by side
            fits = [(abs(d), i) for i, other in enumerate(out) if (d := _same_offset(other, line)) is not None]
        if not fits:
            out.append(line)
            continue
        best = out[min(fits)[1]]
        _merge(best, line.x, line.y)
        for lane, n in line.votes.items():
            best.votes[lane] = best.votes.get(lane, 0) + n
    return out


def paint_points(points: np.ndarray | None) -> np.ndarray | None:
    """(M, 2) x, y of a cloud's bright ground returns inside the ROI ((N, >= 4) x, y, z, intensity); None without
    a cloud."""
    g = ground_points(points)
    if g is None:
        return None
    return g[(np.abs(g[:, 1]) < C.ROI_Y[1]) & (g[:, 3] >= PAINT_MIN), :2]


def ground_points(points: np.ndarray | None) -> np.ndarray | None:
    """The ground returns (any intensity) inside the ROI, (M, >= 4): where the lidar sees the road at all."""
    if points is None:
        return None
    p = np.asarray(points, float)
    keep = (p[:, 0] > 0) & (p[:, 0] < C.ROI_X[1]) & (p[:, 2] >= PAINT_Z_M[0]) & (p[:, 2] <= PAINT_Z_M[1])
    return p[keep]


def _bin_offset(pts: np.ndarray, centre: np.ndarray, tol: float) -> float | None:
    """The median y of the paint ``pts`` (K, 2) of one metre nearest the line (within ``tol`` of its ``centre`` and
    NEAREST_M of the nearest dot), or None: fewer than MIN_BIN_POINTS dots, or a transverse marking (bright dots
    spread over STRIPE_SPAN_M across the line, most of them off it)."""
    off = pts[:, 1] - centre
    near = np.abs(off) <= tol
    if near.sum() < MIN_BIN_POINTS:
        return None
    side = off[near][np.argmin(np.abs(off[near]))]
    hit = np.abs(off - side) <= NEAREST_M
    if hit.sum() < MIN_BIN_POINTS:
        return None
    wide = np.abs(off) <= STRIPE_SPAN_M
    if np.ptp(off[wide]) >= STRIPE_SPAN_M and hit.sum() < STRIPE_SHARE * wide.sum():
        return None
    return float(np.median(pts[hit, 1]))


def _paint_x(in_bin: np.ndarray, y: float) -> float:
    """Where along its metre the paint at offset ``y`` lies: the median x of the dots within NEAREST_M of ``y``, else
    (a steep line whose dots sit at the metre's two ends, none near their median y) the x of the dot nearest it."""
    across = np.abs(in_bin[:, 1] - y)
    at = across <= NEAREST_M
    return float(np.median(in_bin[at, 0])) if at.any() else float(in_bin[np.argmin(across), 0])


def lay_on_paint(line: Line, paint: np.ndarray) -> None:
    """Lay ``line`` onto the paint under it (module doc, step 3): where the paint's offset is measured it replaces
    the network's points, and those between move by the paint's median offset from them (a network a cell off)."""
    edges = np.arange(np.floor(line.lo), np.ceil(line.hi) + BIN_M, BIN_M)
    xs, ys = [], []
    for a in edges[:-1]:
        in_bin = paint[(paint[:, 0] >= a) & (paint[:, 0] < a + BIN_M)]
        if not len(in_bin):
            continue
        y = _bin_offset(in_bin, line.course(in_bin[:, 0]), SNAP_TOL_M)
        if y is not None:
            xs.append(_paint_x(in_bin, y))
            ys.append(y)
    line.paint_bins = len(xs)
    if xs:  # paint replaces the network's points in the metres it covers
        xs_a, ys_a = np.asarray(xs), np.asarray(ys)
        if len(xs) >= MIN_SHIFT_BINS:
            line.y = line.y + float(np.median(ys_a - line.course(xs_a)))
        keep = np.min(np.abs(line.x[:, None] - xs_a[None, :]), axis=1) > BIN_M
        line.x, line.y = line.x[keep], line.y[keep]
        _merge(line, xs_a, ys_a)


def follow_paint(line: Line, paint: np.ndarray, others: list[Line] = ()) -> None:
    """Follow the paint beyond the line's ends (module doc, step 3); paint nearer one of ``others`` is theirs."""
    for direction in (1, -1):
        _follow(line, paint, direction, others)


def _follow(line: Line, paint: np.ndarray, direction: int, others: list[Line] = ()) -> None:
    """Extend ``line`` beyond its far (``direction`` 1) or near (-1) end along the paint ahead."""
    last = line.hi if direction > 0 else line.lo
    x = last
    while 0.0 < x < C.ROI_X[1] and abs(x - last) <= MAX_GAP_M:
        a, b = (x, x + BIN_M) if direction > 0 else (x - BIN_M, x)
        x = b if direction > 0 else a
        in_bin = paint[(paint[:, 0] >= a) & (paint[:, 0] < b)]
        if not len(in_bin):
            continue
        tol = FOLLOW_TOL_M + FOLLOW_TOL_SLOPE * abs(x - last)
        y = _bin_offset(in_bin, line.course(in_bin[:, 0]), tol)
        if y is None:
            continue
        px = _paint_x(in_bin, y)
        own = abs(y - float(line.course(np.array([px]))[0]))
        if any(abs(y - float(o.course(np.array([px]))[0])) < own for o in others):
            continue
        _merge(line, np.array([px]), np.array([y]))
        line.paint_bins += 1
        last = px


def _smooth(line: Line) -> None:
    """A running median of the anchors' y over SMOOTH_M either side (a stray anchor does not bend the line)."""
    if len(line.x) < 3:
        return
    y = line.y.copy()
    for i, x in enumerate(line.x):
        near = np.abs(line.x - x) <= SMOOTH_M
        y[i] = np.median(line.y[near])
    line.y = y


def _ends(line: Line) -> tuple[float, float]:
    lo = 0.0 if line.lo <= NEAR_REACH_M else line.lo
    hi = C.ROI_X[1] if line.hi >= FAR_FROM_M else line.hi
    return lo, hi


def _rows_between(lo: float, hi: float) -> np.ndarray:
    """x of the grid row centres between lo and hi (ascending)."""
    xc = C.CELL_X_M * (np.arange(C.GRID_ROWS) + 0.5)
    return xc[(xc >= lo - 1e-9) & (xc <= hi + 1e-9)]


def _reach_share(line: Line, ground: np.ndarray | None) -> float:
    """Share of the line's metres where paint lay under it, of those at which the lidar sees ground beside it."""
    if ground is None:
        return 1.0
    edges = np.arange(np.floor(line.lo), np.ceil(line.hi), BIN_M)
    seen = 0
    for a in edges:
        g = ground[(ground[:, 0] >= a) & (ground[:, 0] < a + BIN_M)]
        if len(g) and np.any(np.abs(g[:, 1] - line.course(g[:, 0])) <= SNAP_TOL_M):
            seen += 1
    line.reach_bins = seen
    return line.paint_bins / seen if seen else 0.0


def number_lines(lines: list[Line]) -> dict[int, Line]:
    """Lane ids by the K-Lane rule (module doc, step 6): each line's offset from the road's course where it runs
    nearest the car (the course through the car, so on a bend too), left (> 0) and right of the car; on each
    side outwards, one id per lane width, so a line the model missed leaves its id out (a line a lane and a half
    from the car is the second one, not the ego lane's)."""
    if not lines:
        return {}
    offs = [
        offset_of(ln, ln.shape) if ln.shape is not None else float(np.median(ln.y[: max(3, len(ln.y) // 4)]))
        for ln in lines
    ]
    left = sorted((o, i) for i, o in enumerate(offs) if o > 0)
    right = sorted((-o, i) for i, o in enumerate(offs) if o <= 0)
    width = LANE_WIDTH_M
    if left and right and LANE_WIDTH_RANGE_M[0] <= left[0][0] + right[0][0] <= LANE_WIDTH_RANGE_M[1]:
        width = left[0][0] + right[0][0]
    out: dict[int, Line] = {}
    for side, ids in ((left, (2, 1, 0)), (right, (3, 4, 5))):
        slot, prev = -1, 0.0
        for n, (o, i) in enumerate(side):
            if n == 0:
                slot = 0 if o <= EGO_REACH * width else max(1, round(o / width - 0.5))
            else:
                slot += max(1, round((o - prev) / width))
            prev = o
            if slot < len(ids):
                out[ids[slot]] = lines[i]
    return out


def _ego_lines(kept: list[Line], unpainted: list[Line]) -> list[Line]:
    """Lines without paint under them that the labeller still wants: the ego lane's line on a side where no line is
    kept within a lane width of the car, when the network drew it over at least MIN_EGO_ROWS rows (the car's own
    lane has two lines; their paint can be worn away or hidden, and annotators draw through)."""
    out = []
    for sign in (1, -1):

        def near(ln: Line, sign: int = sign) -> float:
            o = offset_of(ln, ln.shape) if ln.shape is not None else float(np.median(ln.y))
            return sign * o if 0 < sign * o <= EGO_REACH * LANE_WIDTH_M else np.inf

        if any(np.isfinite(near(ln)) for ln in kept):
            continue
        cands = [ln for ln in unpainted if np.isfinite(near(ln)) and sum(ln.votes.values()) >= MIN_EGO_ROWS]
        if cands:
            out.append(max(cands, key=lambda ln: sum(ln.votes.values())))
    return out


def _set_shape(lines: list[Line], shape: RoadShape | None) -> None:
    for line in lines:
        line.shape = shape


def drop_outliers(line: Line) -> None:
    """Points of a line off by more than OUTLIER_M from the running median of its offset from the road's course
    (OUTLIER_SPAN_M either side) are dropped: a network's cells that stray onto a kerb or the next line."""
    if line.shape is None or len(line.x) < 5:
        return
    r = line.y - line.shape(line.x)
    local = np.array([np.median(r[np.abs(line.x - x) <= OUTLIER_SPAN_M]) for x in line.x])
    keep = np.abs(r - local) <= OUTLIER_M
    if keep.sum() >= 2:
        line.x, line.y = line.x[keep], line.y[keep]


def _strength(line: Line) -> float:
    return sum(line.votes.values()) + 2.0 * line.paint_bins


def drop_crowded(lines: list[Line]) -> list[Line]:
    """Of two lines that run closer than MIN_SEP_M (the median gap where both are, over at least MIN_SIDE_M), the
    weaker (fewer cells and paint) is left out: lanes are wider than that, so one of them is a stray."""
    out: list[Line] = []
    for line in sorted(lines, key=_strength, reverse=True):
        crowded = False
        for other in out:  # where both run, their ends drawn on (_ends)
            lo, hi = max(_ends(line)[0], _ends(other)[0]), min(_ends(line)[1], _ends(other)[1])
            if hi - lo < MIN_SIDE_M:
                continue
            x = np.linspace(lo, hi, 12)
            if float(np.median(np.abs(line.course(x) - other.course(x)))) < MIN_SEP_M:
                crowded = True
                break
        if not crowded:
            out.append(line)
    return out


def proposal_lanes(conf: np.ndarray, ids: np.ndarray, points: np.ndarray | None = None) -> dict[int, np.ndarray]:
    """Lane id -> (N, 2) x, y metres (few vertices, x ascending) of a prediction as proposals (module doc).

    Args:
        conf: (144, 144) lane probability (unused beyond the decode that gave ``ids``; kept for callers' symmetry).
        ids: (144, 144) decoded lane ids 0..5, 255 background (``klane.app.scoring.decoded``).
        points: the frame's cloud, (N, >= 4) x, y, z, intensity; None: no paint refinement.
    """
    lines = join_pieces(pieces_of(ids))
    paint, ground = paint_points(points), ground_points(points)
    have_paint = paint is not None and len(paint) > 0
    if have_paint:
        _set_shape(lines, RoadShape.fit(lines))
        for line in lines:
            lay_on_paint(line, paint)
    shape = RoadShape.fit(lines)
    if shape is not None and have_paint:
        shape = fit_bend(shape, lines, paint)
    _set_shape(lines, shape)
    for line in lines:
        drop_outliers(line)
    lines = join_lines(lines)
    if have_paint:
        for line in lines:
            follow_paint(line, paint, [o for o in lines if o is not line])
    kept, unpainted = [], []
    for line in lines:
        _smooth(line)
        if line.hi - line.lo < MIN_LINE_M:  # seen over too short a stretch to say where it runs
            continue
        if have_paint and _reach_share(line, ground) < MIN_PAINT_SHARE:
            unpainted.append(line)
            continue
        kept.append(line)
    kept = drop_crowded(kept)
    kept = drop_crowded(kept + _ego_lines(kept, unpainted))
    out = {}
    for lane, line in number_lines(kept).items():
        lo, hi = _ends(line)
        x = _rows_between(lo, hi)
        if len(x) < 2:
            continue
        y = np.clip(line.course(x), C.ROI_Y[0] + 1e-3, C.ROI_Y[1] - 1e-3)
        xy = np.stack([x, y], axis=1)
        xy[0, 0], xy[-1, 0] = max(lo, 0.0), min(hi, C.ROI_X[1])
        out[lane] = fit_lane(xy)
    return out
