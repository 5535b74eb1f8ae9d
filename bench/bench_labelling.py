"""Labelling a K-Lane-Sim sequence three ways, by a scripted labeller in a real browser.

    python bench/bench_labelling.py --ckpt klane-demo/run/best.pt [--frames 20] [--seed 7]
    python bench/bench_labelling.py --train-epochs 8        # trains the demo preset first (minutes on a CPU)
    python bench/bench_labelling.py --heuristic             # pre-labels with the model-free heuristic

A ``--frames``-frame sequence of K-Lane-Sim (``klane.sim.generate``, one sequence, real-size clouds, camera) has its
labels taken away; they are the ground truth. ``klane app`` serves it in its own process, as a user runs it, and
a scripted labeller drives the page in Debian's headless Chromium at 1600 x 1000 with the mouse and the keys only
(it reads the page's state the way a person looks at the screen) until every frame is labelled:
- scratch: "start from: nothing", no model;
- propagated: "start from: previous labelled frame" (the default), no model;
- pre-labelled: "start from: nothing", the model active: its lanes are proposals (dashed) to accept.

A lane is done when its cells match the ground truth's lane within the benchmark's one-cell tolerance
(klane.metrics.frame_f1, conf, offset=True) with F1 >= 0.95. The policy, the same for every way, goes through the
ground-truth lanes in id order; for a lane k that is not done:
1. renumber: a lane j on screen matches k (and not j): select j, Shift + k (swaps with a lane k on screen);
2. otherwise the cheapest of: (``--policy edit``, the default) mend the lane on screen, by moving it sideways one
   to three label cells ("," / ".") or by dragging one of its ends to the ground truth's end, when that makes it
   done; accept the model's lane k ("a", also followed by such a mend); redraw: select k, Delete (if it has
   points), click the ground truth's vertices (klane.app.editing.fit_lane: every cell centre within 0.12 m);
then every lane on screen that the ground truth lacks: select it, Delete. Then "s" saves. ``--policy redraw`` keeps
only the three fixes (renumber, redraw, delete; and accept). Selecting a lane that is already selected
costs nothing; a drag counts as one action. With proposals the labeller also prices "A" (accept all) followed by
the same policy and takes the cheaper of the two, as a person glancing at the proposals would.

Printed per way and per frame: actions (clicks + keys, from arriving on the frame to its save; the key that moves to
the next frame is not counted) and seconds (wall time of the scripted labeller: page, server and model, no human
thinking). Goals: median <= 5 actions a frame propagated; pre-labelled no worse than scratch on any frame.

``--labeller sighted`` replaces that labeller, which knows the ground truth, by one that sees what a person sees: it
reads the picture the editor shows (its pixels, never the truth): the frame's BEV labelling view, or with ``--views
accum`` the accumulated BEV (key ``b``, pressed once a session: the neighbouring frames registered by ego motion, so
far paint shows as lines). It takes the red and green dots and their brightness and
- sets aside paint that runs across the road (``_across``: a crossing's bars, a stop line);
- reads which way the road runs and bends (``road_shape``: the heading and bend along which the bright dots of the
  near range pile up in the sharpest lines), and seeds one lane per peak of the bright paint across the road,
  offsets read along that course (peaks at least 2.5 m apart, paint up to 28 m; a line whose dots are dim, a median
  below 45 of 255, is a kerb or barrier, and paint that stops before 20 m is no lane; a line whose first dash lies
  up to 20 m ahead is drawn on to the car);
- follows all lines outward together, 2 m a step (``_follow_lines``): each predicts its course ahead by the quadratic
  of its last 12 m of paint, its bend drawn to the bend that the lines with dense paint there show (changing by at
  most 0.0005 /m a metre: a clothoid), in a window that widens with the distance and with the gap since paint was
  seen, keeping to the nearest line in it (its paint within 0.25 m of the nearest dot: the whole width of a smeared
  line) and never taking paint nearer another line's course; a line stops after a 12 m gap or where it leaves the
  view's side;
- fits the road's course to all the lines' paint together (``road_course``: a cubic y = a1 x + a2 x^2 + a3 x^3, each
  line at its own distance from it measured normal to it, every 4 m of a line weighed alike, branches and cars left
  out as outliers), and draws each line that runs along it at its distance, corrected by its own paint where it
  shows, a metre at a time where it runs away from the course toward the car (``_along_course``, ``_departure``):
  so a line whose far paint is a few dots follows its neighbours, on to the view's far or side edge when its paint
  reaches past 20 m (a line that does not run along it, a branch, is carried on beside its nearest neighbour at
  least 1.5 m away where its paint fades: ``_carry_on``);
- draws lines that taper (``_tapers``: a lane that opens, merges or ends at the road's side) along their paint: bright
  paint clear of the lanes seen on a straight line at an angle to the road that meets a line within 6 m of its
  end: the outermost line there when its paint toward the car is dim, a lane of its own when it lies outward of
  every line, or the line it leaves ahead, which then runs into the next and ends there;
- looks for lines that begin beyond the near range (bright far paint clear of the lanes seen, followed back to where it
  begins, at least 15 m long, paint all along and 1.5 m from the lanes where it ends), and numbers the lanes by the
  K-Lane rule (2 and 3 the ego lane's left and right lines, then outwards by where they run side by side; lines
  that begin far away outward of those from the car).
Scratch: it clicks every lane it sees (a vertex where the curve needs one: Douglas-Peucker within 8 cm of the curve,
so a bend gets one every few metres and a straight line two). Propagated (the app moves the previous frame's lanes by
the ego motion): a lane on screen that runs along a line seen under another number is renumbered (Shift + the
number: a swap); each lane is judged (``_judge``) per 4 m stretch against its line's paint (``_offsets``: where the
line seen shows paint, the lane's offset from that paint, across the view, as the label's cells and "," / "."
measure it, so a lane that cuts a bend is caught; but where the lane lies on paint of its own within a cell and runs
within two cells of the line seen, that paint, since the accumulated view smears far paint and a lane that was right
is not dragged because the line seen runs on another smear; elsewhere from the paint under the lane; where none
shows, from the lane seen, to 0.3 m; one stretch with paint may hold other paint), and every 2 m against the line
seen, to two label cells (a propagated end that bends less than the road, a lane on a car's dots); it is kept when
within both (its excess over them, summed, under half a tolerance), an end more than 3 m along the view or 1.5 m in
any direction from the line's end (a lane cut at the view's side a frame before) is dragged there (unless the lane
runs on over paint), vertices are dragged back, each time the one whose drag leaves the lane least off, up to five
and only while cheaper than a redraw, it is moved by whole cells where it is off by a constant amount, and redrawn
otherwise; a lane it does not see is kept when it lies on paint all along, else deleted, and lanes that are missing
are drawn (a line that begins far away between two lanes less than 5 m apart runs within a lane: no lane). The saved
labels are then compared with the simulator's truth: conf F1 near (x <= 20 m) and far (x > 20 m), per way and view
(both labellers report them). With ``KLANE_SIGHTED_DUMP=DIR`` each frame the sighted labeller sees is saved to
DIR (an npz: the view's dots, the lanes on screen, the selected lane and, for scoring only, the truth), so that its
plan can be replayed and judged offline (``sighted_plan`` on the dots and lanes).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from functools import cmp_to_key
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "src"), str(ROOT)]

DONE_F1 = 0.95
POLICIES = {
    "edit": "renumber, accept the model's, move sideways (, .) or drag an end when enough, else redraw; delete extras",
    "redraw": "renumber, accept the model's, else redraw; delete extras",
}
WAYS = ("scratch", "propagated", "pre-labelled")
VIEWS = ("single", "accum")
WAIT_MS = 120_000  # generous: the machine may be loaded


# -- ground truth and the policy (plain Python: the labeller's plan before it acts) ------------------------------


@dataclass
class Truth:
    grid: np.ndarray  # (144, 144) lane ids / 255
    vertices: dict[int, np.ndarray]  # lane id -> (N, 2) x, y metres to click
    ids: list[int] = field(default_factory=list)


def truth_of(label: np.ndarray) -> Truth:
    from klane.app.editing import editable_polylines
    from klane.geometry import labels as L

    vertices, _ = editable_polylines(label)
    return Truth(L.grid_of(label), vertices, sorted(vertices))


def lane_f1(poly, k: int, truth: Truth) -> float:
    from klane.geometry import labels as L
    from klane.metrics import frame_f1

    if poly is None or len(poly) < 1:
        return 0.0
    cells = L.grid_of(L.rasterize_polylines({k: np.asarray(poly, float)})) == k
    return frame_f1((truth.grid == k).astype(np.uint8), cells.astype(np.uint8), "conf", True)


def done(poly, k: int, truth: Truth) -> bool:
    return lane_f1(poly, k, truth) >= DONE_F1


CELL_Y_M = 0.16  # "," / "." move a lane by one label cell
MAX_NUDGES = 3
MAX_VERTEX_DRAGS = 5  # the sighted labeller's: vertices of a propagated lane dragged back onto its paint
INSERT_CLEAR_M = 1.5  # a vertex put into a segment (a click on it): this far from the segment's ends at least


def fixes(poly, k: int, truth: Truth) -> list[tuple] | None:
    """The fewest edits of the lane on screen that make it done (policy "edit"): moving it sideways by whole cells
    ("," / "."), or dragging one of its ends to the ground truth's end; None when neither does."""
    if poly is None or not len(poly):
        return None
    poly = np.asarray(poly, float)
    for n in range(1, MAX_NUDGES + 1):
        for key, sign in ((",", 1.0), (".", -1.0)):  # "," moves left: y grows
            if done(poly + [0.0, sign * n * CELL_Y_M], k, truth):
                return [("key", key)] * n
    gt = truth.vertices[k]
    for end, target in (
        (int(np.argmin(poly[:, 0])), gt[np.argmin(gt[:, 0])]),
        (int(np.argmax(poly[:, 0])), gt[np.argmax(gt[:, 0])]),
    ):
        if end not in (0, len(poly) - 1):
            continue
        moved = poly.copy()
        moved[end] = target
        if done(moved, k, truth):
            return [("drag", (tuple(poly[end]), tuple(target)))]
    return None


def apply(poly, edits: list[tuple]) -> list:
    poly = np.asarray(poly, float).copy()
    for kind, what in edits:
        if kind == "key":
            poly[:, 1] += CELL_Y_M if what == "," else -CELL_Y_M
        else:
            src, dst = what
            poly[np.argmin(np.hypot(*(poly - src).T))] = dst
    return poly.tolist()


def plan(lanes: dict[int, list], selected: int, proposals: dict[int, list], truth: Truth, edit: bool) -> list[tuple]:
    """The policy's actions from a screen holding ``lanes`` (id -> metres): ("key", name), ("click", (x, y)) and
    ("drag", (from, to)). ``edit``: also mend a lane by moving it sideways or dragging an end (else redraw it)."""
    lanes, out = {k: v for k, v in lanes.items() if len(v)}, []
    sel = [selected]

    def select(k: int) -> list[tuple]:
        return [] if sel[0] == k else [("key", str(k))]

    while True:
        pending = [k for k in truth.ids if not done(lanes.get(k), k, truth)]
        if pending:
            k = pending[0]
            j = next((j for j in lanes if j != k and done(lanes[j], k, truth) and not done(lanes[j], j, truth)), None)
            if j is not None:  # renumber j -> k (a swap when k is on screen)
                out += select(j) + [("key", f"Shift+Digit{k}")]
                lanes[k], other = lanes.pop(j), lanes.get(k)
                if other is not None:
                    lanes[j] = other
                sel[0] = k
                continue
            options = []  # (actions, lane afterwards)
            if edit and (mend := fixes(lanes.get(k), k, truth)) is not None:
                options.append((select(k) + mend, apply(lanes[k], mend)))
            if k in proposals:
                if done(proposals[k], k, truth):
                    options.append((select(k) + [("key", "a")], proposals[k]))
                elif edit and (mend := fixes(proposals[k], k, truth)) is not None:
                    options.append((select(k) + [("key", "a")] + mend, apply(proposals[k], mend)))
            redraw = select(k) + ([("key", "Delete")] if lanes.get(k) else [])
            options.append((redraw + [("click", tuple(v)) for v in truth.vertices[k]], truth.vertices[k].tolist()))
            actions, lanes[k] = min(options, key=lambda o: len(o[0]))
            out += actions
            sel[0] = k
            continue
        extra = [j for j in lanes if j not in truth.ids]
        if not extra:
            break
        out += select(extra[0]) + [("key", "Delete")]
        sel[0] = extra[0]
        lanes.pop(extra[0])
    return out + [("key", "s")]


def choose(lanes, selected, proposals, truth, edit: bool) -> list[tuple]:
    """The policy's plan, or "A" and the policy's plan on the accepted proposals when that is shorter."""
    best = plan(lanes, selected, proposals, truth, edit)
    if proposals:
        accepted = [("key", "A")] + plan(dict(proposals), selected, proposals, truth, edit)
        if len(accepted) < len(best):
            best = accepted
    return best


# -- measuring the saved labels by range ----------------------------------------------------------------------

NEAR_X_M = 20.0
RANGES = ("near", "far")


def range_rows(name: str) -> np.ndarray:
    """Label rows (0 = farthest) whose centre lies near (x <= 20 m) or far (x > 20 m)."""
    from klane import constants as C

    x = C.ROI_X[1] - (np.arange(C.GRID_ROWS) + 0.5) * C.CELL_X_M
    return np.flatnonzero(x <= NEAR_X_M) if name == "near" else np.flatnonzero(x > NEAR_X_M)


def range_counts(truth_label: np.ndarray, saved_label: np.ndarray) -> dict[str, tuple[int, int, int]]:
    """(tp, fp, fn) of the saved label's conf map against the truth's, with the benchmark's one-cell tolerance, in
    each range (cells of the other range blanked in both maps)."""
    from klane.geometry import labels as L
    from klane.metrics import frame_counts

    out = {}
    for name in RANGES:
        keep = np.zeros(L.conf_of(truth_label).shape, bool)
        keep[range_rows(name)] = True
        gt, got = L.conf_of(truth_label) & keep, L.conf_of(saved_label) & keep
        out[name] = frame_counts(gt.astype(np.uint8), got.astype(np.uint8), "conf", True)
    return out


def f1_of(counts) -> float:
    tp, fp, fn = (sum(c[i] for c in counts) for i in range(3))
    return 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else 1.0


# -- the sighted labeller: lanes from the page's BEV view ------------------------------------------------------

PAINT_JS = """() => { const img = window.klane.editor.image; if (!img) return null;  // the picture the editor shows
  const c = document.createElement('canvas'); c.width = img.naturalWidth || img.width; c.height = img.naturalHeight || img.height;
  const g = c.getContext('2d'); g.drawImage(img, 0, 0); const d = g.getImageData(0, 0, c.width, c.height).data, out = [], val = [];
  for (let i = 0; i < d.length; i += 4) { const r = d[i], gr = d[i + 1], b = d[i + 2];
    if ((r > 24 || gr > 24) && !(r === gr && gr === b)) { out.push(i / 4); val.push(Math.max(r, gr)); } }
  return {w: c.width, h: c.height, idx: out, val}; }"""

SEED_BIN_M = 0.08
MIN_SEED_POINTS = 12  # paint dots (after merging each disc) in the near range for a lane to exist
MIN_LANE_GAP_M = 2.5
MAX_GAP_M = 12.0
STEP_M = 2.0
VERTEX_STEP_M = 4.0
KEEP_TOL_M = 0.15
END_TOL_M = 3.0  # an end this far from the paint's end is dragged there
SIDE_END_TOL_M = 1.5  # ... or this far from it, across and along
SEED_TOL_M = 0.15
MIN_SEED_METRES = 5  # a line's paint covers at least this many 1 m steps of the near range
SEED_METRE_DOTS = 2  # ... each with this many dots at least (a metre of paint; a single dot is a speck)
MIN_SEED_SPAN_M = 6.0
SEED_X_M = 28.0  # a lane is seeded from its paint up to this far
SIMPLIFY_M = 0.08  # half a label cell
FIT_SPAN_M = 12.0
NEAR_START_M = 12.0  # paint seen from here on: the line is drawn on to the image's near edge
ALONG_START_M = 20.0  # ... for a line seen in the near range (a highway's dashes leave gaps of 12 m)
FAR_EDGE_M = 6.0
# Brightness (the red or green value, 0-255) of the view's dots, as a person sees paint stand out: the lanes'
# paint shows as bright red dots (a median of 50-75 on K-Lane-Sim), kerbs, barriers and worn edge lines as dim
# ones (a median of 26-38).
SEED_BRIGHT = 40.0  # dots that seed a lane
PAINT_MEDIAN_BRIGHT = 45.0  # a seeded line's dots: their median
FOLLOW_TOL_M = 0.25  # the window around the fit so far that the next paint must lie in, widening past 20 m
FOLLOW_TOL_SLOPE = 0.015
NEAREST_M = 0.25  # of the paint in the window, only that within this of the nearest: not a line beside it
FOLLOW_BRIGHT = 32.0  # dots a lane is followed through


def paint_points(page) -> np.ndarray:
    """(N, 3) x, y metres and brightness (0-255, the dot's red or green value) of the paint the editor's BEV view
    shows (one point per 3 x 3 pixel block of a drawn dot, its brightest pixel)."""
    got = page.evaluate(PAINT_JS)
    if not got or not got["idx"]:
        return np.zeros((0, 3))
    return pixels_to_points(np.asarray(got["idx"]), np.asarray(got["val"]), got["w"], got["h"])


def pixels_to_points(idx: np.ndarray, val: np.ndarray, w: int, h: int) -> np.ndarray:
    """The view's coloured pixels (flat indices, brightness) -> (N, 3) x, y metres and the brightest value of each
    3 x 3 block (a disc of the view is 5 or 13 pixels)."""
    from klane import constants as C

    rows, cols = idx // w, idx % w
    keys, inverse = np.unique((rows // 3) * 10_000 + cols // 3, return_inverse=True)
    bright = np.zeros(len(keys))
    np.maximum.at(bright, inverse, val)
    rows, cols = keys // 10_000 * 3 + 1, keys % 10_000 * 3 + 1
    px = C.ROI_X[1] / h  # 0.04 m
    return np.stack([C.ROI_X[1] - (rows + 0.5) * px, C.ROI_Y[1] - (cols + 0.5) * px, bright], axis=1)


ROAD_SLOPES_COARSE = np.linspace(-0.36, 0.36, 37)  # the road's heading across the view (dy/dx), searched
ROAD_BENDS_COARSE = np.linspace(-0.016, 0.016, 33)  # its y'' / 2 (1/m): radii down to about 30 m
ROAD_FIT_X_M = (1.0, 24.0)  # the paint the road's course is read from
BEND_PRIOR_POINTS = 6.0  # the road's bend counts as this many dots at the fitted stretch's ends, at least
BEND_PRIOR_SHARE = 10.0
SLOPE_PRIOR_POINTS = 0.5
LOCAL_HALF_M = 6.0  # a vertex's y: the curve fitted to the paint within this of it
DENSE_STEP_M = 1.0  # vertices sampled this often along the line, then thinned (Douglas-Peucker, 8 cm)
GAP_TOL_SLOPE = 0.02  # the window also widens by this per metre since the line's paint was last seen
SHARED_BEND_POINTS = 20  # a line's last 12 m shows the road's bend with this many dots over 8 m
SHARED_BEND_SPAN_M = 8.0
BEND_CHANGE = 0.0005  # per metre: a road's bend changes gradually (a clothoid)


def _hist_score(r: np.ndarray, lo: float, bins: int) -> np.ndarray:
    """Per row of residuals ``r`` (K, N): how sharply they pile up in lines (sum of squared 3-bin counts)."""
    k = r.shape[0]
    idx = np.clip(((r - lo) / SEED_BIN_M).astype(np.int64), 0, bins - 1) + np.arange(k)[:, None] * bins
    hist = np.bincount(idx.ravel(), minlength=k * bins).reshape(k, bins).astype(float)
    smooth = hist + np.roll(hist, 1, axis=1) + np.roll(hist, -1, axis=1)
    return (smooth**2).sum(axis=1)


ROAD_LINES = 5  # lines of the near paint read one after the other, each along its own sharpest course
ROAD_LINE_M = 0.3  # a line's dots: this close to its peak (and on while the pile stays a fifth of the peak's)
CONSENSUS_SIDE_M = 4.0  # a line this far to the side weighs half as much as one beside the car in the reading
SHAPE_APART_M = 1.0  # the two readings of the road's course this far apart within 24 m: the lines', not the paint's


def _scores(x: np.ndarray, y: np.ndarray, slopes: np.ndarray, bends: np.ndarray) -> np.ndarray:
    """(bends, slopes): how sharply the dots (x, y) pile up in lines along each course y = y0 + a x + b x^2."""
    from klane import constants as C

    lo, bins = C.ROI_Y[0] - 8.0, int((C.ROI_Y[1] - C.ROI_Y[0] + 16.0) / SEED_BIN_M)
    return np.array([_hist_score(y[None] - slopes[:, None] * x[None] - b * x[None] ** 2, lo, bins) for b in bends])


def _sharpest(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(a, b): the course y = y0 + a x + b x^2 along which the dots pile up in the sharpest lines."""
    return _search(lambda slopes, bends: _scores(x, y, slopes, bends))


def _search(score) -> tuple[float, float]:
    """(a, b) with the highest ``score(slopes, bends)`` (an array (bends, slopes)): coarse, then fine around the
    best."""
    best = (-np.inf, 0.0, 0.0)
    slopes, bends = ROAD_SLOPES_COARSE, ROAD_BENDS_COARSE
    for _ in range(2):
        grid = score(slopes, bends)
        j, i = np.unravel_index(int(np.argmax(grid)), grid.shape)
        if grid[j, i] > best[0]:
            best = (float(grid[j, i]), float(slopes[i]), float(bends[j]))
        ds, db = slopes[1] - slopes[0], bends[1] - bends[0]
        slopes = best[1] + np.linspace(-ds, ds, 9)
        bends = best[2] + np.linspace(-db, db, 9)
    return best[1], best[2]


def _peak_line(r: np.ndarray) -> np.ndarray:
    """Mask of the dots of the densest line in residuals ``r``: those near its peak, and on while the pile of dots
    across it stays above a fifth of the peak's (a thick, smeared line is one line)."""
    lo = float(r.min())
    hist = np.bincount(((r - lo) / SEED_BIN_M).astype(np.int64)).astype(float)
    smooth = np.convolve(hist, np.ones(3), "same")
    i = int(np.argmax(smooth))
    j, k = i, i
    while j > 0 and smooth[j - 1] >= smooth[i] / 5:
        j -= 1
    while k < len(smooth) - 1 and smooth[k + 1] >= smooth[i] / 5:
        k += 1
    peak = lo + (i + 0.5) * SEED_BIN_M
    a, b = lo + j * SEED_BIN_M - ROAD_LINE_M / 2, lo + (k + 1) * SEED_BIN_M + ROAD_LINE_M / 2
    return (r >= min(a, peak - ROAD_LINE_M)) & (r <= max(b, peak + ROAD_LINE_M))


def _consensus_shape(near: np.ndarray) -> tuple[float, float]:
    """(a, b): the course y = y0 + a x + b x^2 along which every line of the ``near`` dots (x, y, ...) stays
    sharp. The lines are read one after the other (each the densest pile of dots along its own sharpest course,
    :func:`_sharpest`, with those before it set aside); a course scores each line's sharpness along it as a share
    of the line's sharpest, weighted by the metres the line covers (a thick line that merges beside the car, 15 m
    of dense paint at an angle, does not outvote the three lane lines beside it) and by its nearness to the car (the
    road the car is on: a merging line and its kerb far to the side do not outvote the car's own lane's dashed
    lines), searched coarse, then fine."""
    x, y = near[:, 0], near[:, 1]
    left = np.ones(len(near), bool)
    lines = []
    while len(lines) < ROAD_LINES and left.sum() >= MIN_SEED_POINTS:
        a, b = _sharpest(x[left], y[left])
        on = np.zeros(len(near), bool)
        on[left] = _peak_line(y[left] - a * x[left] - b * x[left] ** 2)
        lines.append(near[on, :2])
        left &= ~on
    weight = np.array([len(np.unique(np.floor(ln[:, 0]))) for ln in lines], float)  # metres
    weight /= [1.0 + abs(float(np.median(ln[:, 1]))) / CONSENSUS_SIDE_M for ln in lines]  # the car's own road first
    weight /= [_scores(ln[:, 0], ln[:, 1], ROAD_SLOPES_COARSE, ROAD_BENDS_COARSE).max() for ln in lines]
    return _search(
        lambda slopes, bends: sum(w * _scores(ln[:, 0], ln[:, 1], slopes, bends) for w, ln in zip(weight, lines))
    )


def road_shape(points: np.ndarray) -> tuple[float, float]:
    """(a, b): the course y = y0 + a x + b x^2 the lines of the near paint share, as a person sees which way the
    road runs and bends: the one along which all the bright near paint piles up in the sharpest lines
    (:func:`_sharpest`), unless the one along which every line stays sharp (:func:`_consensus_shape`) parts from
    it by more than a metre within 24 m. Then one dense line at an angle (a thick line that merges beside the car)
    led the first; a smaller difference between the two is the noise of reading them. (0, 0) without enough
    paint."""
    near = _bright(points, SEED_BRIGHT)
    near = near[(near[:, 0] >= ROAD_FIT_X_M[0]) & (near[:, 0] <= ROAD_FIT_X_M[1])]
    if len(near) < 2 * MIN_SEED_POINTS:
        return 0.0, 0.0
    first = _sharpest(near[:, 0], near[:, 1])
    other = _consensus_shape(near)
    xs = np.linspace(0.0, ROAD_FIT_X_M[1], 13)
    apart = np.abs((other[0] - first[0]) * xs + (other[1] - first[1]) * xs**2).max()
    return other if apart > SHAPE_APART_M else first


def _curve(pts: np.ndarray, shape: tuple[float, float], span: float = FIT_SPAN_M, slope_weight: float = 1.0):
    """The quadratic y(x) through ``pts`` (x, y, ...), its bend (y'' / 2) drawn toward ``shape[1]`` and its heading
    toward the road's ``shape`` (a, b) as much as a few dots would: a short or sparse stretch follows the prior, a
    long dense one its own paint."""
    a, b = shape
    x, y = pts[:, 0], pts[:, 1]
    xc = float(np.mean(x))
    u = x - xc
    half = max(span, float(np.ptp(x)), 2.0) / 2
    wb = np.sqrt(max(BEND_PRIOR_POINTS, BEND_PRIOR_SHARE * len(pts))) * half**2
    ws = np.sqrt(SLOPE_PRIOR_POINTS * slope_weight) * half
    rows = np.column_stack([np.ones_like(u), u, u**2])
    rows = np.vstack([rows, [0.0, 0.0, wb], [0.0, ws, 0.0]])
    rhs = np.concatenate([y, [wb * b, ws * (a + 2 * b * xc)]])
    c0, c1, c2 = np.linalg.lstsq(rows, rhs, rcond=None)[0]
    return lambda xv: c0 + c1 * (np.asarray(xv) - xc) + c2 * (np.asarray(xv) - xc) ** 2


def _own_bend(pts: np.ndarray) -> float | None:
    """y'' / 2 of the paint of the last 12 m of a line when it shows it (dense, 8 m long at least), else None."""
    if len(pts) < SHARED_BEND_POINTS or np.ptp(pts[:, 0]) < SHARED_BEND_SPAN_M:
        return None
    return float(np.polyfit(pts[:, 0] - pts[:, 0].mean(), pts[:, 1], 2)[0])


def _follow(
    points: np.ndarray, own: np.ndarray, shape: tuple[float, float] = (0.0, 0.0), begins: bool = False
) -> np.ndarray | None:
    """One line's vertices (:func:`_follow_lines`)."""
    return _follow_lines(points, [own], shape, begins)[0]


def _follow_lines(
    points: np.ndarray,
    owns: list[np.ndarray],
    shape: tuple[float, float] = (0.0, 0.0),
    begins: bool = False,
    paints: list | None = None,
) -> list[np.ndarray | None]:
    """The lanes' vertices: each line's paint ``owns[i]`` of its near range, followed outward through ``points``,
    all lines a step at a time together. Each step predicts a line ahead by the curve (heading and bend) of its
    last 12 m, the bend drawn toward the bend the lines with dense paint there show (lines of a road run side by
    side: where one line's far paint is a few dots, its neighbours' tell how the road bends; the road's ``shape``
    before any does), in a window that widens with the distance and with the gap since its paint was last seen,
    keeping to the nearest line in it; a line stops where it leaves the view's side or after a gap of 12 m. Drawn
    to the image's near edge (the car stands in its lane: the line goes on under it) and to the far or side edge
    when its paint goes on to within 6 m of it; a vertex where the curve needs one (Douglas-Peucker, 8 cm)."""
    from klane import constants as C

    n = len(owns)
    pts = [[o] for o in owns]
    allp = list(owns)
    last = [float(o[:, 0].max()) for o in owns]
    xs = list(last)
    alive = [True] * n
    side = C.ROI_Y[1] - 0.05
    bend_x, bend_v = [0.0], [shape[1]]  # the shared bend along the road, as the lines show it
    while any(alive):
        est = [
            (b, len(r))
            for i in range(n)
            if last[i] >= max(xs) - STEP_M - 1.0
            and (b := _own_bend(r := allp[i][allp[i][:, 0] >= last[i] - FIT_SPAN_M])) is not None
        ]
        if est:
            vals, wts = np.array([e[0] for e in est]), np.array([e[1] for e in est], float)
            o = np.argsort(vals)
            bend = float(vals[o][np.searchsorted(np.cumsum(wts[o]), wts.sum() / 2)])  # weighted median
            step = max(xs) - bend_x[-1] if len(bend_x) > 1 else STEP_M
            bend = float(np.clip(bend, bend_v[-1] - BEND_CHANGE * step, bend_v[-1] + BEND_CHANGE * step))
            bend_x.append(max(xs))
            bend_v.append(bend)
        else:
            bend = bend_v[-1]
        courses = [
            _curve(allp[i][allp[i][:, 0] >= last[i] - FIT_SPAN_M], (0.0, bend), slope_weight=0.0) if alive[i] else None
            for i in range(n)
        ]
        for i in range(n):
            if not alive[i]:
                continue
            x = xs[i] = min(xs[i] + STEP_M, C.ROI_X[1] - 0.05)
            course = courses[i]
            if abs(course(x)) > side + 0.3:  # the line runs out of the view's side
                alive[i] = False
                continue
            gap = max(0.0, x - last[i] - STEP_M)
            tol = FOLLOW_TOL_M + FOLLOW_TOL_SLOPE * max(0.0, x - NEAR_X_M) + GAP_TOL_SLOPE * gap
            band = points[(points[:, 0] > x - STEP_M) & (points[:, 0] <= x)]
            off = np.abs(band[:, 1] - course(band[:, 0]))
            mine = np.ones(len(band), bool)
            for j in range(n):  # paint nearer another line's course is that line's: lines do not merge
                if j != i and courses[j] is not None:
                    mine &= off < np.abs(band[:, 1] - courses[j](band[:, 0]))
            band, off = band[mine], off[mine]
            hit = band[(off <= tol) & (off <= off.min(initial=np.inf) + NEAREST_M)]  # the nearest line in the window
            if len(hit):
                pts[i].append(hit)
                allp[i] = np.concatenate(pts[i])
                last[i] = float(hit[:, 0].max())
            if x >= C.ROI_X[1] - 0.1 or x - last[i] > MAX_GAP_M:
                alive[i] = False

    def bend_at(x: float) -> float:
        return float(np.interp(x, bend_x, bend_v))

    if paints is not None:  # the paint each line was followed through
        paints.extend(allp)
    return [_vertices(p, bend_at, begins) for p in allp]


COURSE_MIN_POINTS = 30  # a line's paint that joins the fit of the road's course
COURSE_PARALLEL_M = 0.12  # a line whose paint lies this close (median) to its offset of the course runs along it
COURSE_LOCAL_M = 3.0  # a line's own departure from the course: the median of its paint within this
COURSE_LOCAL_POINTS = 6
COURSE_INLIER_M = 0.3


def _course_foot(params: np.ndarray, xp: np.ndarray, yp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(x of the nearest point of the course y = a1 x + a2 x^2 + a3 x^3, signed distance from it (+ left))."""
    a1, a2, a3 = params[:3]
    x = xp.copy()
    for _ in range(4):  # Newton on d/dx |p - c(x)|^2 / 2 = 0
        c, c1, c2 = a1 * x + a2 * x**2 + a3 * x**3, a1 + 2 * a2 * x + 3 * a3 * x**2, 2 * a2 + 6 * a3 * x
        x = x - ((x - xp) + (c - yp) * c1) / (1 + c1**2 + (c - yp) * c2)
    c = a1 * x + a2 * x**2 + a3 * x**3
    return x, np.sign(yp - c) * np.hypot(xp - x, yp - c)


def road_course(paints: list[np.ndarray], shape: tuple[float, float] = (0.0, 0.0), refit: bool = True) -> tuple | None:
    """The road's course across the view as the lines' paint shows it together: a cubic y = a1 x + a2 x^2 + a3 x^3
    (a clothoid's bend grows along it) from which every line keeps its own distance, measured normal to it (lines
    of a road run side by side), fitted robustly to the paint of all the lines with enough of it; with ``refit``,
    fitted again without the lines that do not run along it when three or more do (an S-shaped edge line or a
    taper with paint all along bends the cubic). (params, offsets per line (None for a line left out or not
    parallel)) or None."""
    use = [i for i, p in enumerate(paints) if len(p) >= COURSE_MIN_POINTS]
    if not use:
        return None
    xp = np.concatenate([paints[i][:, 0] for i in use])
    yp = np.concatenate([paints[i][:, 1] for i in use])
    idx = np.concatenate([np.full(len(paints[i]), n) for n, i in enumerate(use)])
    start = np.array([shape[0], shape[1], 0.0])
    d0 = [float(np.median(_course_foot(start, paints[i][:, 0], paints[i][:, 1])[1])) for i in use]
    # every 4 m of a line counts alike: the near range's dense paint does not outvote the far range's few dots
    key = idx * 100 + np.floor(xp / PAINT_BIN_M).astype(int)
    _, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
    weight = 1.0 / np.sqrt(counts[inv])
    q = _fit_course(np.concatenate([start, d0]), xp, yp, idx, weight)
    dist = _course_foot(q, xp, yp)[1]
    inl = np.abs(dist - q[3:][idx]) <= COURSE_INLIER_M  # paint of a line that branches off, a car: left out
    if inl.sum() >= COURSE_MIN_POINTS and not inl.all():
        q = _fit_course(q, xp[inl], yp[inl], idx[inl], weight[inl])
        dist = _course_foot(q, xp, yp)[1]
    else:
        inl[:] = True
    res = np.where(inl, dist - q[3:][idx], np.inf)
    offsets: list[float | None] = [None] * len(paints)
    for n, i in enumerate(use):
        mine = idx == n
        own = float(np.median(dist[mine]))
        if np.median(np.abs(res[mine])) <= COURSE_PARALLEL_M:
            offsets[i] = float(q[3 + n])
        elif _runs_along(xp[mine], dist[mine] - own, paints[i]):
            offsets[i] = own  # its own offset: its far few dots, weighed like its dense paint in the fit, pull that
    astray = [i for i in use if offsets[i] is None]
    if refit and astray and len(use) - len(astray) >= 3:
        return road_course([p[:0] if i in astray else p for i, p in enumerate(paints)], shape, refit=False)
    return q[:3], offsets


def _runs_along(x: np.ndarray, off: np.ndarray, paint: np.ndarray) -> bool:
    """Whether a line's paint (its dots ``x``, their offsets ``off`` from one distance to the course) runs along the
    course, judged by its bright dots (a few dim ones at its end are strays the follower took): their median
    within 0.12 m and every 4 m of them within 0.3 m."""
    bright = paint[:, 2] >= SEED_BRIGHT if paint.shape[1] > 2 else np.ones(len(x), bool)
    if not bright.any() or np.median(np.abs(off[bright])) > COURSE_PARALLEL_M:
        return False
    bins = np.floor(x[bright] / PAINT_BIN_M)
    meds = [float(np.median(off[bright][bins == b])) for b in np.unique(bins) if (bins == b).sum() >= 2]
    return all(abs(m) <= COURSE_INLIER_M for m in meds)


def _fit_course(q: np.ndarray, xp, yp, idx, weight, rounds: int = 20) -> np.ndarray:
    """Gauss-Newton with robust (soft L1, 0.1 m) reweighting for :func:`road_course`: q = (a1, a2, a3, offsets)."""
    lanes = len(q) - 3
    for _ in range(rounds):
        xf, dist = _course_foot(q, xp, yp)
        r = (dist - q[3:][idx]) * weight
        w = np.sqrt(1.0 / np.sqrt(1.0 + (r / 0.1) ** 2))
        c1 = q[0] + 2 * q[1] * xf + 3 * q[2] * xf**2
        jac = np.zeros((len(xp), 3 + lanes))
        norm = 1.0 / np.sqrt(1.0 + c1**2)  # d dist / d a_k = -x^k / |(1, c')| at the foot (the envelope theorem)
        jac[:, 0], jac[:, 1], jac[:, 2] = -xf * norm, -(xf**2) * norm, -(xf**3) * norm
        jac[np.arange(len(xp)), 3 + idx] = -1.0
        jac *= (weight * w)[:, None]
        scale = np.maximum(np.linalg.norm(jac, axis=0), 1e-12)
        step = np.linalg.lstsq(jac / scale, -r * w, rcond=None)[0] / scale
        q = q + step
        if np.abs(step[:3] * [46.0, 46.0**2, 46.0**3]).max() < 1e-3 and np.abs(step[3:]).max() < 1e-3:
            break
    return q


def _along_course(params: np.ndarray, offset: float, paint: np.ndarray, begins: bool) -> np.ndarray | None:
    """A line's vertices along the road's course at its distance ``offset``, corrected by where its own paint
    departs from that (the median within 3 m, held beyond it): from its paint's start (the near edge for a line
    seen near the car) on to the view's far or side edge when its paint reaches past 25 m, else to its end."""
    from klane import constants as C

    side = C.ROI_Y[1] - 0.05
    a1, a2, a3 = params
    s = np.arange(-5.0, C.ROI_X[1] + 10.0, 0.25)
    c1 = a1 + 2 * a2 * s + 3 * a3 * s**2
    norm = np.sqrt(1 + c1**2)
    lx, ly = s - offset * c1 / norm, a1 * s + a2 * s**2 + a3 * s**3 + offset / norm
    keep = np.concatenate([[True], np.diff(lx) > 0])  # an offset inside a tight bend can fold: keep it in order
    lx, ly = lx[keep], ly[keep]
    x_lo, x_hi = float(paint[:, 0].min()), float(paint[:, 0].max())
    if x_hi < NEAR_X_M:
        return None
    if x_lo <= ALONG_START_M and not begins:  # a dashed line along the road: its first dash may lie a gap ahead
        x_lo = 0.2
    x_end = C.ROI_X[1] - 0.2 if x_hi >= EXTEND_FROM_M else x_hi
    xs = np.unique(np.concatenate([np.arange(x_lo, x_end, DENSE_STEP_M), [x_end]]))
    base = np.interp(xs, lx, ly)
    cx, cr = _departure(paint[:, 0], paint[:, 1] - np.interp(paint[:, 0], lx, ly))
    if cx is None:
        return None
    dep = np.interp(xs, cx, cr)
    # beyond its paint, the departure its last 6 m show (not its last metre's: a few stray dots at a line's end)
    dep = np.where(xs > cx[-1], float(np.median(cr[cx >= cx[-1] - HOLD_M])), dep)
    if len(cx) >= 2 and xs[0] < cx[0]:  # toward the car beyond its paint: a line at an angle to the road goes on so
        first = cx <= cx[0] + TAPER_FIT_M
        slope = np.polyfit(cx[first], cr[first], 1)[0] if first.sum() >= 3 else 0.0
        if abs(slope) >= TAPER_SLOPE:
            dep = np.where(xs < cx[0], cr[0] + slope * (xs - cx[0]), dep)
    verts = np.stack([xs, base + dep], axis=1)
    verts = _cut_at_side(verts, side)
    return _simplify(verts) if verts is not None and len(verts) >= 2 else None


HOLD_M = 6.0  # a line's departure from the course beyond its paint: the median of its last this many metres
TAPER_SLOPE = 0.03  # a line whose paint departs from the road's course by this per metre runs at an angle (a taper)
TAPER_FIT_M = 6.0  # ... measured over its nearest paint this long
TAPER_GAP_M = 8.0


def _departure(x: np.ndarray, dep: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
    """(x, departure) per metre of a line's paint from its place along the road's course: the median within 3 m, of
    the paint along the course and of the paint that runs on from it toward the car (:func:`_grow`: a line that
    tapers in or out beside the car is followed along its paint, a car's dots beside it are not); (None, _) without
    paint along the course."""
    keep = _grow(x, dep, np.abs(dep) <= COURSE_INLIER_M)
    if not keep.any():
        return None, np.zeros(0)
    px, pd = x[keep], dep[keep]
    got = [
        (xv, float(np.median(pd[m])))
        for xv in np.arange(0.0, px.max() + 0.1, 1.0)  # whole metres; those without paint near drop out
        if (m := np.abs(px - xv) <= COURSE_LOCAL_M).sum() >= COURSE_LOCAL_POINTS
    ]
    if not got:
        return None, np.zeros(0)
    return np.array([g[0] for g in got]), np.array([g[1] for g in got])


def _grow(x: np.ndarray, dep: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """``keep`` grown a metre at a time toward the car by the paint within 0.3 m of the straight line through the
    kept paint of its nearest 6 m (gaps of up to 8 m bridged): a line that tapers in or out beside the car. Not
    away from the car: there a line that drifts off the road's course is a few stray dots the follower took (a
    line that leaves the road ahead is a lane of its own, :func:`_far_tracks`, or one that ends, :func:`_tapers`)."""
    keep = keep.copy()
    if not keep.any():
        return keep
    edge, gap = float(x[keep].min()), 0.0
    while gap <= TAPER_GAP_M and (x[~keep] < edge).any():
        step = ~keep & (x < edge) & (x >= edge - 1.0 - gap)
        last = keep & (x - edge <= TAPER_FIT_M)
        if last.sum() >= 3 and np.ptp(x[last]) >= 1.0:
            guess = np.polyval(np.polyfit(x[last], dep[last], 1), x)
        else:
            guess = np.full(len(x), float(np.median(dep[last])))
        ok = step & (np.abs(dep - guess) <= COURSE_INLIER_M)
        if not ok.any():
            gap += 1.0
            continue
        keep |= ok
        edge, gap = float(x[ok].min()), 0.0
    return keep


def _cut_at_side(verts: np.ndarray, side: float) -> np.ndarray | None:
    """The vertices up to where the line leaves the view's side (|y| > ``side``), ending on it; None when it leaves
    within its first two vertices; unchanged when it never does."""
    out = np.abs(verts[:, 1]) > side
    if not out.any():
        return verts
    i = int(np.argmax(out))
    if i < 2:
        return None
    (x0, y0), (x1, y1) = verts[i - 1], verts[i]
    t = (np.sign(y1) * side - y0) / (y1 - y0)
    return np.vstack([verts[:i], [x0 + t * (x1 - x0), np.sign(y1) * side]])


def _vertices(allp: np.ndarray, bend_at, begins: bool) -> np.ndarray | None:
    """A followed line's paint -> its vertices (see :func:`_follow_lines`)."""
    from klane import constants as C

    side = C.ROI_Y[1] - 0.05
    x_lo, x_hi = float(allp[:, 0].min()), float(allp[:, 0].max())
    if x_hi < NEAR_X_M:  # bright dots that stop short beside the road (a kerb, the shoulder), not a lane line
        return None
    if x_lo <= ALONG_START_M and not begins:  # a line seen in the near range: its first dash may lie a gap ahead
        x_lo = 0.2
    x_end = min(x_hi + FAR_EDGE_M, C.ROI_X[1] - 0.2)  # beyond the paint: on to an edge within 6 m
    xs = np.unique(np.concatenate([np.arange(x_lo, x_end, DENSE_STEP_M), [x_hi, x_end]]))
    verts = []
    for xv in xs:
        near = allp[np.abs(allp[:, 0] - xv) <= LOCAL_HALF_M]
        if len(near) < 4 or near[:, 0].min() > xv - 1.0 or near[:, 0].max() < xv + 1.0:  # an end: the nearest paint
            near = allp[np.argsort(np.abs(allp[:, 0] - xv))[:40]]
        verts.append((xv, float(_curve(near, (0.0, bend_at(xv)), 2 * LOCAL_HALF_M, slope_weight=0.0)(xv))))
    verts = np.asarray(verts)
    if (np.abs(verts[:, 1]) > side).any():  # cut where it leaves the view's side
        verts = _cut_at_side(verts, side)
        if verts is None:
            return None
    elif x_end < C.ROI_X[1] - 0.2:  # neither edge within reach: the line ends where its paint does
        verts = verts[verts[:, 0] <= x_hi]
    return _simplify(verts) if len(verts) >= 2 else None


def _simplify(verts: np.ndarray, tol: float = SIMPLIFY_M) -> np.ndarray:
    """Fewer vertices, the polyline within ``tol`` of the dense one (Douglas-Peucker): a person clicks a straight
    stretch once at each end."""
    if len(verts) <= 2:
        return verts
    a, b = verts[0], verts[-1]
    u, w = b - a, verts - a
    d = np.abs(u[0] * w[:, 1] - u[1] * w[:, 0]) / max(np.hypot(*u), 1e-9)
    i = int(np.argmax(d))
    if d[i] <= tol:
        return np.stack([a, b])
    return np.concatenate([_simplify(verts[: i + 1], tol)[:-1], _simplify(verts[i:], tol)])


def _bright(points: np.ndarray, least: float) -> np.ndarray:
    """The points at least this bright (all of them when the brightness is not known: (N, 2))."""
    return points if points.shape[1] < 3 else points[points[:, 2] >= least]


def _leftward(a: np.ndarray, b: np.ndarray) -> int:
    """-1 / 1: lane ``a`` lies right / left of lane ``b`` where both run (a line that begins far away beside another
    is numbered by where it is, not by its start)."""
    x = max(a[:, 0].min(), b[:, 0].min()) + 0.5
    return -1 if np.interp(x, a[:, 0], a[:, 1]) < np.interp(x, b[:, 0], b[:, 1]) else 1


def _side(track: np.ndarray, tracks: list[np.ndarray]) -> float:
    """> 0: the line lies left of the car (its near end's y; a line that begins far away: the side of the nearest
    lane beside it at its start)."""
    if track[0, 0] <= NEAR_START_M:
        return float(track[0, 1])
    x, y = track[0]
    others = [t for t in tracks if t[0, 0] <= NEAR_START_M and t[:, 0].max() >= x]
    if not others:
        return float(y)
    nearest = min(others, key=lambda t: abs(np.interp(x, t[:, 0], t[:, 1]) - y))
    return float(np.interp(x, nearest[:, 0], nearest[:, 1]))


EXTEND_FROM_M = NEAR_X_M  # a line whose paint goes on past this and then fades is drawn on along the road
EXTEND_MIN_M = 2.0
EXTEND_GAP_M = 1.5


def _normals(poly: np.ndarray) -> np.ndarray:
    """(N, 2) unit left normals of a polyline at its vertices (x forward, y left)."""
    d = np.gradient(poly, axis=0) if len(poly) > 2 else np.repeat(poly[1:] - poly[:1], len(poly), axis=0)
    d = d / np.maximum(np.hypot(*d.T), 1e-9)[:, None]
    return np.stack([-d[:, 1], d[:, 0]], axis=1)


def _densify(poly: np.ndarray, step: float = DENSE_STEP_M) -> np.ndarray:
    o = np.argsort(poly[:, 0])
    xs = np.unique(np.concatenate([np.arange(poly[o[0], 0], poly[o[-1], 0], step), [poly[o[-1], 0]]]))
    return np.stack([xs, np.interp(xs, poly[o, 0], poly[o, 1])], axis=1)


def _carry_on(tracks: list[np.ndarray]) -> list[np.ndarray]:
    """Lines whose paint fades out far away (past 25 m, short of the view's edges) drawn on beside the nearest
    line that goes on, at the same distance from it (measured along its normal): the lines of a road run side by
    side, and a person draws a lane on where its neighbours show the road going on."""
    from klane import constants as C

    side = C.ROI_Y[1] - 0.05
    out = []
    for t in tracks:
        end = t[np.argmax(t[:, 0])]
        ends_on = any(  # it ends on another line (a lane that ends ahead): it does not go on
            o is not t and o[:, 0].min() < end[0] < o[:, 0].max() and abs(_y_at(o, end[0]) - end[1]) <= TAPER_JOIN_M
            for o in tracks
        )
        if end[0] < EXTEND_FROM_M or end[0] >= C.ROI_X[1] - 1.0 or abs(end[1]) >= side - 0.05 or ends_on:
            out.append(t)
            continue
        beside = [  # lines that go on, a lane's width or more away (not one that branches off it)
            (abs(gap), o)
            for o in tracks
            if o is not t
            and o[:, 0].max() > end[0] + EXTEND_MIN_M
            and o[:, 0].min() < end[0]
            and abs(gap := np.interp(end[0], *_densify(o).T) - end[1]) >= EXTEND_GAP_M
        ]
        if not beside:
            out.append(t)
            continue
        nb = _densify(min(beside, key=lambda g: g[0])[1])
        normals = _normals(nb)
        i = int(np.argmin(np.hypot(*(nb - end).T)))
        d = float(np.dot(end - nb[i], normals[i]))  # the line's distance from its neighbour, normal to it
        ahead = nb[i + 1 :] + d * normals[i + 1 :]
        ahead = ahead[ahead[:, 0] > end[0] + 0.5]
        if len(ahead) and (np.abs(ahead[:, 1]) > side).any():
            j = int(np.argmax(np.abs(ahead[:, 1]) > side))
            ahead = ahead[:j]
        body = _densify(t)
        out.append(_simplify(np.vstack([body, ahead])) if len(ahead) else t)
    return out


ACROSS_BIN_M = 0.4  # paint that runs across the road: within this much of x ...
ACROSS_GAP_M = 0.25  # ... dots this close in y, one after the other ...
ACROSS_SPAN_M = 0.8  # ... over this much of y (a lane line over 0.4 m of x: 0.15 m at a heading of 20 degrees)


def _across(points: np.ndarray) -> np.ndarray:
    """Mask of the dots of paint that runs across the road (a crossing's bars, a stop line), as a person tells them
    from lane lines: in a 0.4 m strip of x they run on across y, dot after dot, for 0.8 m or more."""
    out = np.zeros(len(points), bool)
    for shift in (0.0, ACROSS_BIN_M / 2):  # two offset grids: a bar on a strip's edge is seen whole by one
        strip = np.floor((points[:, 0] + shift) / ACROSS_BIN_M)
        order = np.lexsort((points[:, 1], strip))
        s, y = strip[order], points[order, 1]
        new = np.concatenate([[True], (np.diff(s) != 0) | (np.diff(y) > ACROSS_GAP_M)])
        run = np.cumsum(new) - 1
        lo, hi = np.minimum.reduceat(y, np.flatnonzero(new)), np.maximum.reduceat(y, np.flatnonzero(new))
        out[order] |= (hi - lo)[run] >= ACROSS_SPAN_M
    return out


def _seed_line(near: np.ndarray, along: np.ndarray, y0: float, shape: tuple[float, float]) -> np.ndarray | None:
    """The ``near`` dots of the line at offset ``y0`` along the road's course (``along``: each dot's), or None when
    they are no painted line: scattered bright dots, or a dim red line (a kerb, a barrier, a worn edge: the lanes'
    paint shows brighter)."""
    own = near[np.abs(along - y0) <= 0.3]
    if len(own) < 2:
        return None
    own = own[np.abs(own[:, 1] - _curve(own, shape)(own[:, 0])) <= SEED_TOL_M]
    _, per_metre = np.unique(np.floor(own[:, 0]), return_counts=True)
    if (per_metre >= SEED_METRE_DOTS).sum() < MIN_SEED_METRES or np.ptp(own[:, 0]) < MIN_SEED_SPAN_M:
        return None
    if own.shape[1] > 2 and np.median(own[:, 2]) < PAINT_MEDIAN_BRIGHT:
        return None
    return own


def _seed_lines(near: np.ndarray, along: np.ndarray, shape: tuple[float, float]) -> list[np.ndarray]:
    """The near paint of each line across the road: a line at each pile of bright dots along the road's course, the
    densest first, at least 2.5 m from the others; nearer one only where the two diverge (:func:`_diverge`: a
    lane that opens beside the car, its line at an angle to its neighbour's)."""
    from klane import constants as C

    bins = np.arange(C.ROI_Y[0] - 8.0, C.ROI_Y[1] + 8.0 + SEED_BIN_M, SEED_BIN_M)
    hist, _ = np.histogram(along if near.shape[1] < 3 else along[near[:, 2] >= SEED_BRIGHT], bins)
    smooth = np.convolve(hist, np.ones(5), "same")
    seeds: list[tuple[float, np.ndarray | None]] = []  # (offset, its dots or None: no painted line, still a seed)
    for i in np.argsort(-smooth):
        if smooth[i] < MIN_SEED_POINTS:
            break
        y = bins[i] + SEED_BIN_M / 2
        close = [own for y1, own in seeds if abs(y - y1) < MIN_LANE_GAP_M]
        if not close:
            seeds.append((float(y), _seed_line(near, along, y, shape)))
        elif smooth[i] >= smooth[max(i - 1, 0)] and smooth[i] >= smooth[min(i + 1, len(smooth) - 1)]:
            own = _seed_line(near, along, y, shape)
            if own is not None and all(_diverge(own, o) for o in close if o is not None):
                seeds.append((float(y), own))
    return [own for _, own in seeds if own is not None]


def seen_lanes(points: np.ndarray) -> dict[int, np.ndarray]:
    """Lane id -> (N, 2) vertices (x, y metres) of the lanes the paint shows."""
    points = _bright(points, FOLLOW_BRIGHT)
    points = points[~_across(points)]  # a crossing's bars and stop lines run across the road: no lane's paint
    near = points[(points[:, 0] >= 1.0) & (points[:, 0] <= SEED_X_M)]
    if not len(near):
        return {}
    shape = road_shape(points)  # which way the road runs and bends: the lines' offsets are read along it
    along = near[:, 1] - shape[0] * near[:, 0] - shape[1] * near[:, 0] ** 2
    owns = _seed_lines(near, along, shape)
    paints: list[np.ndarray] = []
    tracks = _follow_lines(points, owns, shape, paints=paints)
    if course := road_course([p for p, t in zip(paints, tracks) if t is not None], shape):
        params, offsets = course
        kept = [(t, p) for t, p in zip(tracks, paints) if t is not None]
        drawn = [None if d is None else _along_course(params, d, p, False) for (_, p), d in zip(kept, offsets)]
        tracks = [t if a is None else a for (t, _), a in zip(kept, drawn)]
    tracks = [t for t in tracks if t is not None]
    tracks = _tapers(points, tracks, shape)
    tracks += _far_tracks(points, tracks, shape)
    tracks = _carry_on(tracks)
    tracks = [t for t in tracks if _smooth(t)]
    near, far = [t for t in tracks if t[0, 0] <= NEAR_START_M], [t for t in tracks if t[0, 0] > NEAR_START_M]
    # the lines from the car numbered first, those that begin far away (a lane that opens) outward of them
    left = [
        *sorted((t for t in near if _side(t, tracks) > 0), key=cmp_to_key(_leftward)),
        *sorted((t for t in far if _side(t, tracks) > 0), key=cmp_to_key(_leftward)),
    ]
    right = [
        *sorted((t for t in near if _side(t, tracks) <= 0), key=cmp_to_key(_leftward), reverse=True),
        *sorted((t for t in far if _side(t, tracks) <= 0), key=cmp_to_key(_leftward), reverse=True),
    ]
    out = {}
    for k, t in zip((2, 1, 0), left):
        out[k] = t
    for k, t in zip((3, 4, 5), right):
        out[k] = t
    return out


MAX_HEADING = 1.5  # dy/dx: a lane line in the view runs within 56 degrees of the car's heading
DIVERGE_SLOPE = 0.05  # two lines this far apart in heading (dy/dx) run at an angle


def _smooth(track: np.ndarray) -> bool:
    """Whether no stretch of ``track`` runs steeper across the view than a lane line does (a trace through scattered
    dots zigzags)."""
    d = np.diff(np.asarray(track, float), axis=0)
    return bool(np.all(np.abs(d[:, 1]) <= MAX_HEADING * np.abs(d[:, 0]) + 0.2))  # the last few cm onto a line


def _diverge(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether the dots ``a`` and ``b`` (x, y, ...) lie on two lines (each straight through its dots) at an angle
    to each other that are a lane's width apart where the farther of them ends: a lane that opens beside the car."""
    fa, fb = (np.polyfit(p[:, 0], p[:, 1], 1) for p in (a, b))
    x = max(float(a[:, 0].max()), float(b[:, 0].max()))
    return abs(fa[0] - fb[0]) >= DIVERGE_SLOPE and abs(np.polyval(fa, x) - np.polyval(fb, x)) >= MIN_LANE_GAP_M


TAPER_SLOPES = np.concatenate([np.linspace(-0.3, -0.04, 27), np.linspace(0.04, 0.3, 27)])  # a taper's heading
# across the road's course (a line along it is no taper), searched
TAPER_RUN_GAP_M = 4.0  # a taper's paint: dots with no gap longer than this
TAPER_POINTS = 20  # bright dots of a taper's paint within 0.12 m of its line
TAPER_MIN_SPAN_M = 6.0
TAPER_JOIN_M = 0.3  # a taper meets the line it joins this close
TAPER_REACH_M = 6.0  # ... this far beyond its paint at most
TAPER_MEET_M = 0.1  # ... and ends where it comes this close
TAPER_MAX = 2  # one a side


def _tapers(points: np.ndarray, tracks: list[np.ndarray], shape: tuple[float, float]) -> list[np.ndarray]:
    """The lanes with the outermost lines that taper in or out (a lane that begins or ends at the road's side: its
    line runs at an angle to the road and meets its neighbour) drawn along their paint (:func:`_taper`), one a
    side at most."""
    used = np.zeros(len(points), bool)
    for _ in range(TAPER_MAX):
        got = _taper(points, used, tracks, shape)
        if got is None:
            break
        tracks, own = got
        used |= own
    return tracks


def _densest_run(x: np.ndarray, gap: float) -> np.ndarray:
    """Mask of the stretch of ``x`` with no gap over ``gap`` that holds the most dots (the dots of one line, not
    others on its extension)."""
    o = np.argsort(x)
    run = np.concatenate([[0], np.cumsum(np.diff(x[o]) > gap)])
    out = np.zeros(len(x), bool)
    if len(x):
        out[o[run == int(np.argmax(np.bincount(run)))]] = True
    return out


def _joins(fit, xs_from: float, toward: float, tracks: list[np.ndarray]) -> list[tuple[float, np.ndarray]]:
    """(x, track) of each lane the taper ``fit`` meets (within 0.3 m) within 6 m beyond ``xs_from`` (``toward`` +1:
    away from the car, -1: toward it): where it comes within 0.1 m (or nearest)."""
    out = []
    for o in tracks:
        dense = _densify(o)
        xs = xs_from + toward * np.arange(0.0, TAPER_REACH_M, 0.25)
        xs = xs[(xs >= dense[0, 0]) & (xs <= dense[-1, 0])]
        gap = np.abs(np.polyval(fit, xs) - np.interp(xs, *dense.T))
        if len(xs) and gap.min() <= TAPER_JOIN_M:  # where it comes within half a lane line's width, or nearest
            first = int(np.argmax(gap <= TAPER_JOIN_M))
            run = np.cumsum(gap[first:] > TAPER_JOIN_M) == 0
            close = run & (gap[first:] <= TAPER_MEET_M)
            at = int(np.argmax(close)) if close.any() else int(np.argmin(np.where(run, gap[first:], np.inf)))
            out.append((float(xs[first + at]), o))
    return out


def _taper_paint(points: np.ndarray, used: np.ndarray, tracks: list[np.ndarray], shape: tuple[float, float]):
    """(fit, the dots) of the bright paint clear of the lanes seen that lies on a line at an angle to the road's
    course (searched by heading and offset), 6 m long at least with no gap over 4 m: a taper; None without one."""
    from klane import constants as C

    clear = (points[:, 2] >= SEED_BRIGHT) & ~used if points.shape[1] > 2 else ~used
    for t in tracks:
        o = np.argsort(t[:, 0])
        clear &= np.abs(points[:, 1] - np.interp(points[:, 0], t[o, 0], t[o, 1])) > FAR_CLEAR_M
    clear &= points[:, 0] >= 1.0
    cand = points[clear]
    if len(cand) < TAPER_POINTS:
        return None
    x, r0 = cand[:, 0], cand[:, 1] - shape[0] * cand[:, 0] - shape[1] * cand[:, 0] ** 2
    lo, bins = C.ROI_Y[0] - 8.0, int((C.ROI_Y[1] - C.ROI_Y[0] + 16.0) / SEED_BIN_M)
    best = (0, 0.0, 0.0)
    for slope in TAPER_SLOPES:
        idx = np.clip(((r0 - slope * x - lo) / SEED_BIN_M).astype(int), 0, bins - 1)
        hist = np.bincount(idx, minlength=bins)
        smooth = hist + np.roll(hist, 1) + np.roll(hist, -1)
        i = int(np.argmax(smooth))
        if smooth[i] > best[0]:
            best = (int(smooth[i]), slope, lo + (i + 0.5) * SEED_BIN_M)
    count, slope, r_best = best
    mine = np.abs(r0 - slope * x - r_best) <= 0.12
    mine[mine] = _densest_run(x[mine], TAPER_RUN_GAP_M)
    own = cand[mine]
    if count < TAPER_POINTS or len(own) < 3 or np.ptp(own[:, 0]) < TAPER_MIN_SPAN_M:
        return None
    if np.median(own[:, 2]) < PAINT_MEDIAN_BRIGHT:
        return None
    dots = np.zeros(len(points), bool)
    dots[np.flatnonzero(clear)[mine]] = True
    return np.polyfit(own[:, 0], own[:, 1], 2 if np.ptp(own[:, 0]) >= 2 * TAPER_MIN_SPAN_M else 1), dots


def _taper(points: np.ndarray, used: np.ndarray, tracks: list[np.ndarray], shape: tuple[float, float]):
    """One taper (:func:`_taper_paint`) that meets the outermost line on its side or its inner neighbour:
    - toward the car it meets the outermost line (a lane that ends, :func:`_lane_ends`): that line runs on along
      the taper, to where the taper meets the inner line;
    - it comes from the car's side of the view and meets a line away from the car: where that line's paint toward
      the car is dim (a kerb the follower took) the taper is that line there; where it is paint and the taper lies
      outward of it (with no line beyond it nearer than a lane's width), the taper is a lane of its own that ends
      on it. Drawn on to the view's near edge.
    (tracks, the taper's dots) or None."""
    got = _taper_paint(points, used, tracks, shape)
    if got is None:
        return None
    fit, dots = got
    xa, xb = float(points[dots, 0].min()), float(points[dots, 0].max())
    mid = (xa + xb) / 2
    ya = float(np.polyval(fit, mid))
    side = [t for t in tracks if t[:, 0].min() <= NEAR_START_M and np.sign(_y_at(t, mid)) == np.sign(ya)]
    far = _joins(fit, xb, 1.0, side)
    if len(far) != 1:
        return None
    join, t = far[0]
    if xa > NEAR_START_M:
        near = _joins(fit, xa, -1.0, side)
        if not near:
            return None
        x_in, outer = max(near, key=lambda g: g[0])  # the line it leaves toward the car
        line = _lane_ends(points, fit, x_in, outer, join, t, int(dots.sum()))
        return None if line is None else ([o for o in tracks if o is not outer] + [line], dots)
    xs = np.append(np.arange(0.2, join, DENSE_STEP_M), join)
    taper = np.stack([xs, np.polyval(fit, xs)], axis=1)
    taper[-1, 1] = _y_at(t, join)
    dense = _densify(t)
    near_t = points[(points[:, 0] >= 1.0) & (points[:, 0] < join)]
    on_t = np.abs(near_t[:, 1] - np.interp(near_t[:, 0], *dense.T)) <= SEED_TOL_M
    on_t &= np.abs(near_t[:, 1] - np.polyval(fit, near_t[:, 0])) > FAR_CLEAR_M  # where the two lines part
    out = [o for o in tracks if o is not t]
    if on_t.sum() >= MIN_SEED_POINTS and np.median(near_t[on_t, 2]) >= PAINT_MEDIAN_BRIGHT:
        # the line it meets is paint there: the taper is a lane of its own that ends on it (at the road's side: a
        # line beyond it a lane's width away at least)
        outermost = not any(0 < (_y_at(o, mid) - ya) * np.sign(ya) < MIN_LANE_GAP_M for o in side)
        return ([*out, t, _simplify(taper)], dots) if outermost else None
    if any((_y_at(o, mid) - _y_at(t, mid)) * np.sign(ya) > 0.5 for o in side):
        return None  # the line it meets is not the road's outermost
    return [*out, _simplify(np.vstack([taper, dense[dense[:, 0] > join]]))], dots  # the line there is the taper


def _y_at(track: np.ndarray, x: float) -> float:
    return float(np.interp(x, *_densify(track).T))


def _lane_ends(
    points: np.ndarray, fit, x_in: float, outer: np.ndarray, join: float, inner: np.ndarray, dots: int
) -> np.ndarray | None:
    """A lane that ends ahead: the ``outer`` line the taper leaves at ``x_in`` runs on along the taper into the
    ``inner`` line at ``join``; None when the outer line's paint goes on along the road past the taper (a line that
    branches, not one that ends) or it is the inner line itself."""
    body = _densify(outer)
    on = points[(points[:, 0] > x_in + TAPER_REACH_M) & (points[:, 0] < join)]
    on = on[np.abs(on[:, 1] - np.interp(on[:, 0], *body.T)) <= SEED_TOL_M]
    if outer is inner or len(_bright(on, SEED_BRIGHT)) * 3 > dots:
        return None
    xs = np.append(np.arange(x_in, join, DENSE_STEP_M), join)
    ys = np.polyval(fit, xs)
    ys[-1] = _y_at(inner, join)
    return _simplify(np.vstack([body[body[:, 0] < x_in], np.stack([xs, ys], axis=1)]))


FAR_SEED_X_M = (30.0, 42.0)  # where a line that begins beyond the near range is looked for
FAR_SEED_POINTS = 10
FAR_CLEAR_M = 0.45  # paint this close to a lane already seen is that lane's
FAR_LANE_GAP_M = 1.5  # a line that begins and ends this close to a lane (a car ahead) is not a lane
FAR_SPLIT_M = 2 * MIN_LANE_GAP_M  # a line between two lanes this near each other runs within a lane: no lane
FAR_MIN_SPAN_M = 15.0  # a line that begins on the road runs on for at least this long
BEGIN_GAP_M = 3.0  # a line that begins on the road: followed back until its paint stops this long


def _follow_back(points: np.ndarray, own: np.ndarray, shape: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """The paint ``own`` of a line and the paint that continues it toward the car (the curve of its nearest
    12 m, :func:`_curve`), until a gap of 3 m: where the line begins."""
    line = [own]
    x = first = float(own[:, 0].min())
    while x > NEAR_X_M - 5 and first - x <= BEGIN_GAP_M:
        x -= STEP_M / 2
        allp = np.concatenate(line)
        course = _curve(allp[allp[:, 0] <= first + FIT_SPAN_M], shape)
        near = points[(points[:, 0] >= x) & (points[:, 0] < x + STEP_M / 2)]
        hit = near[np.abs(near[:, 1] - course(near[:, 0])) <= FOLLOW_TOL_M]
        if len(hit):
            line.append(hit)
            first = float(hit[:, 0].min())
    return np.concatenate(line)


def _median_bright(points: np.ndarray, track: np.ndarray) -> float:
    """The median brightness of the dots within 0.15 m of a track (inf when the brightness is not known)."""
    if points.shape[1] < 3:
        return float("inf")
    o = np.argsort(track[:, 0])
    p = points[(points[:, 0] >= track[o[0], 0]) & (points[:, 0] <= track[o[-1], 0])]
    on = np.abs(p[:, 1] - np.interp(p[:, 0], track[o, 0], track[o, 1])) <= SEED_TOL_M
    return float(np.median(p[on, 2])) if on.any() else 0.0


def _far_tracks(
    points: np.ndarray, tracks: list[np.ndarray], shape: tuple[float, float] = (0.0, 0.0)
) -> list[np.ndarray]:
    """Lines that begin beyond the near range (a lane that opens at 20-30 m): bright paint of the far range clear of
    the lanes already seen (offsets read along the road's ``shape``), followed back toward the car while it stays
    clear of them and outward to the far edge."""
    from klane import constants as C

    def clear(p: np.ndarray) -> np.ndarray:
        ok = np.ones(len(p), bool)
        for t in tracks:
            o = np.argsort(t[:, 0])
            ok &= np.abs(p[:, 1] - np.interp(p[:, 0], t[o, 0], t[o, 1])) > FAR_CLEAR_M
        return ok

    def along(x, y):
        return y - shape[0] * x - shape[1] * x**2

    band = _bright(points, SEED_BRIGHT)
    band = band[(band[:, 0] >= FAR_SEED_X_M[0]) & (band[:, 0] <= FAR_SEED_X_M[1])]
    band = band[clear(band)]
    if len(band) < FAR_SEED_POINTS:
        return []
    r = along(band[:, 0], band[:, 1])
    bins = np.arange(C.ROI_Y[0] - 8.0, C.ROI_Y[1] + 8.0 + SEED_BIN_M, SEED_BIN_M)
    hist, _ = np.histogram(r, bins)
    smooth = np.convolve(hist, np.ones(9), "same")  # a line that bends away: its dots spread over more bins
    out: list[np.ndarray] = []
    for i in np.argsort(-smooth):
        if smooth[i] < FAR_SEED_POINTS:
            break
        y0 = bins[i] + SEED_BIN_M / 2
        if any(abs(along(36.0, np.interp(36.0, t[:, 0], t[:, 1])) - y0) < MIN_LANE_GAP_M / 2 for t in out):
            continue
        own = band[np.abs(r - y0) <= 0.4]
        if len(own) < 3 or np.ptp(own[:, 0]) < MIN_SEED_SPAN_M or len(_bright(own, PAINT_MEDIAN_BRIGHT)) < len(own) / 2:
            continue  # too short, or dim (the median dot below the paint's)
        own = own[np.abs(own[:, 1] - _curve(own, shape)(own[:, 0])) <= 0.25]
        if len(own) < 3:
            continue
        cand = points[clear(points)]
        track = _follow(cand, _follow_back(cand, own, shape), shape, begins=True)
        if _far_track_is_lane(points, track, tracks):
            out.append(track)
    return out


def _far_track_is_lane(points: np.ndarray, track: np.ndarray | None, tracks: list[np.ndarray]) -> bool:
    """A line that begins far away (:func:`_far_tracks`) is a lane: it begins beyond the near range, runs on 15 m
    at least, is paint all along (its dots' median brightness), and ends a lane's width from the lanes beside it
    without running within one lane."""
    if track is None or track[:, 0].min() <= NEAR_START_M or np.ptp(track[:, 0]) < FAR_MIN_SPAN_M:
        return False
    if _median_bright(points, track) < PAINT_MEDIAN_BRIGHT:
        return False  # dim dots all along it (a kerb that leaves the road's line): no lane's paint
    end = track[np.argmax(track[:, 0])]
    side = [np.interp(end[0], t[:, 0], t[:, 1]) - end[1] for t in tracks if t[:, 0].max() >= end[0] - 1]
    left, right = min((d for d in side if d > 0), default=np.inf), min((-d for d in side if d < 0), default=np.inf)
    return min(np.abs(side), default=np.inf) >= FAR_LANE_GAP_M and left + right >= FAR_SPLIT_M


def _deviation(screen, seen: np.ndarray) -> tuple[float, float]:
    """(mean, spread) of the lateral offset of the lane on screen from the lane seen, over the seen lane's span."""
    screen = np.asarray(screen, float)
    order = np.argsort(screen[:, 0])
    xs = seen[:, 0]
    inside = (xs >= screen[order, 0].min() - 0.5) & (xs <= screen[order, 0].max() + 0.5)
    if inside.sum() < 2:
        return float("inf"), float("inf")
    d = np.interp(xs[inside], screen[order, 0], screen[order, 1]) - seen[inside, 1]
    return float(np.mean(d)), float(np.max(np.abs(d - np.mean(d))))


PAINT_BAND_M = 0.35  # the paint a lane on screen lies on: within this of it
PAINT_BIN_M = 4.0
PAINT_BIN_POINTS = 4
BARE_TOL_M = 0.3  # a propagated lane's stretch without paint: this near the lane seen
KEEP_EXCESS = 0.5  # a lane off by less than this (summed excess over tolerance, _judge) is not worth a drag
SEEN_TOL_M = 0.32  # a propagated lane this far (two label cells) from the line seen, past its mean, is off
BARE_MAX_DEP = 2.0  # ... and is off when more than twice that off (never forgiven as a car)
OWN_PAINT_GAP_M = 0.32  # a lane on paint of its own is judged by it when this near the line seen there
SAME_LINE_M = 0.5  # a lane on screen this close (on average) to the lane seen is that line


def _paint_bins(screen, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(x centres, offsets) of the stretches of the lane on screen that hold paint: per 4 m along it, the median
    offset (lane minus paint, across the view: what a label cell and "," / "." measure; on a bend that is the
    offset normal to the lane over the cosine of its heading) of the bright dots within 0.35 m of it."""
    screen = np.asarray(screen, float)
    o = np.argsort(screen[:, 0])
    pts = _bright(points, SEED_BRIGHT)
    pts = pts[(pts[:, 0] >= screen[o, 0].min()) & (pts[:, 0] <= screen[o, 0].max())]
    d = np.interp(pts[:, 0], screen[o, 0], screen[o, 1]) - pts[:, 1]
    pts, d = pts[np.abs(d) <= PAINT_BAND_M], d[np.abs(d) <= PAINT_BAND_M]
    bins = np.floor(pts[:, 0] / PAINT_BIN_M)
    keep = [b for b in np.unique(bins) if (bins == b).sum() >= PAINT_BIN_POINTS]
    return (
        np.array([(b + 0.5) * PAINT_BIN_M for b in keep]),
        np.array([float(np.median(d[bins == b])) for b in keep]),
    )


def _paint_deviation(screen, points: np.ndarray) -> tuple[float, float]:
    """(mean, spread) of the lateral offset of the lane on screen from the paint under it, as a person judges a
    lane against the view: the median offset of the bright paint within 0.35 m of it in each 4 m along it
    (:func:`_paint_bins`), their median and the second largest departure from it (inf, inf without paint under
    three stretches)."""
    _, meds = _paint_bins(screen, points)
    if len(meds) < 3:
        return float("inf"), float("inf")
    mean = float(np.median(meds))
    return mean, float(np.sort(np.abs(meds - mean))[-2])  # one stretch may hold other paint (a car)


def _offsets(screen: np.ndarray, verts: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, ...]:
    """(x centres, offsets, tolerances) of the lane on screen from the line's paint, per 4 m: where the line seen
    has paint under it, the screen lane's offset from that paint (found even where the lane on screen has left it,
    e.g. cut a bend), else from the paint under itself (:func:`_paint_bins`), both to a label cell; where neither
    shows paint, from the lane seen (to 0.3 m); within the screen lane's span."""
    o = np.argsort(screen[:, 0])
    lo, hi = screen[o[0], 0], screen[o[-1], 0]
    sx, smed = _paint_bins(verts, points)
    inside = (sx >= lo) & (sx <= hi)
    sx, smed = sx[inside], smed[inside]
    vo = np.argsort(verts[:, 0])
    along = np.interp(sx, screen[o, 0], screen[o, 1]) - (np.interp(sx, verts[vo, 0], verts[vo, 1]) - smed)
    px, pmed = _paint_bins(screen, points)
    # a stretch where the lane on screen lies on paint of its own (within a label cell) is judged by that
    # paint: the accumulated view smears far paint by a few tenths, so the paint under the line seen may be
    # another smear of it (hysteresis: a lane that was right is not dragged because the view changed)
    mine = dict(zip(px.tolist(), pmed.tolist()))
    gap = np.abs(np.interp(sx, screen[o, 0], screen[o, 1]) - np.interp(sx, verts[vo, 0], verts[vo, 1]))
    along = np.array(
        [
            mine[x] if abs(mine.get(x, np.inf)) <= CELL_Y_M and g <= OWN_PAINT_GAP_M else a
            for x, a, g in zip(sx.tolist(), along, gap)
        ]
    )
    own = ~np.isin(px, sx)
    xs, off = np.concatenate([sx, px[own]]), np.concatenate([along, pmed[own]])
    tol = np.full(len(xs), CELL_Y_M)
    # stretches without paint: the lane seen there runs side by side with the road's other lines (judged looser:
    # a person cannot tell a cell there)
    bare = np.array([(b + 0.5) * PAINT_BIN_M for b in range(int(lo // PAINT_BIN_M), int(hi // PAINT_BIN_M) + 1)])
    span = (max(lo, verts[vo[0], 0]), min(hi, verts[vo[-1], 0]))
    bare = bare[(bare >= span[0] - PAINT_BIN_M / 2) & (bare <= span[1] + PAINT_BIN_M / 2) & ~np.isin(bare, xs)]
    bare = np.unique(np.clip(bare, *span))  # a stretch the span ends within: judged where the span ends
    if len(bare) and len(off):
        rel = np.interp(bare, screen[o, 0], screen[o, 1]) - np.interp(bare, verts[vo, 0], verts[vo, 1])
        # the paint's offset from the lane seen where both show: the bare stretches' offsets are taken from it
        bias = np.interp(xs, screen[o, 0], screen[o, 1]) - np.interp(xs, verts[vo, 0], verts[vo, 1]) - off
        xs, off = np.concatenate([xs, bare]), np.concatenate([off, rel - float(np.median(bias))])
        tol = np.concatenate([tol, np.full(len(bare), BARE_TOL_M)])
    order = np.argsort(xs)
    return xs[order], off[order], tol[order]


def _judge(moved: np.ndarray, verts: np.ndarray, points: np.ndarray) -> tuple[float, float, np.ndarray] | None:
    """(how far the lane on screen is off its line beyond tolerance, summed; its mean offset; per place judged, its x,
    offset past the mean and excess): per 4 m stretch against its paint (:func:`_offsets`, a label cell; one stretch
    with paint may hold other paint, a car; one without is judged against the line seen, to twice 0.3 m), and every
    2 m against the line seen (two label cells). 0 when it may be kept; None without paint under three stretches."""
    xs, off, tol = _offsets(moved, verts, points)
    painted = tol <= CELL_Y_M
    if painted.sum() < 3:
        return None
    mean = float(np.median(off[painted]))
    over = np.maximum(np.abs(off - mean) / tol - np.where(painted, 1.0, BARE_MAX_DEP), 0.0)
    forgiven = np.flatnonzero(painted)[np.argmax(over[painted])]
    excess = over.copy()
    excess[forgiven] = 0.0
    # and against the line seen, looser (its paint may be smeared, the trace may err a cell): a lane that runs two
    # cells off it, past their mean offset, is off, paint under it or not (a propagated end that bends less than
    # the road, other paint under it); every 2 m of the span both cover
    o, vo = np.argsort(moved[:, 0]), np.argsort(verts[:, 0])
    lo, hi = max(moved[o[0], 0], verts[vo[0], 0]), min(moved[o[-1], 0], verts[vo[-1], 0])
    sx = np.unique(np.clip(np.arange(np.floor(lo / 2) * 2 + 1, hi + 2, 2.0), lo, hi))
    rel = np.interp(sx, moved[o, 0], moved[o, 1]) - np.interp(sx, verts[vo, 0], verts[vo, 1])
    rel -= float(np.median(rel))
    xs, dev = np.concatenate([xs, sx]), np.concatenate([off - mean, rel])
    excess = np.concatenate([excess, np.maximum(np.abs(rel) / SEEN_TOL_M - 1.0, 0.0)])
    order = np.argsort(xs, kind="stable")
    return float(excess.sum()), mean, np.stack([xs[order], dev[order], excess[order]])


def _vertex_drags(screen: np.ndarray, verts: np.ndarray, points: np.ndarray) -> tuple[list[tuple], float] | None:
    """Up to five actions that put a lane on screen back on its line's paint (:func:`_offsets`) where a stretch of
    it is off (a bend the propagated lane cuts, an end carried on straight): each time the vertex whose drag across
    by the offset there leaves the least off (:func:`_judge`), or a vertex put in where that leaves less
    (:func:`_insertions`: a click on the segment and a drag, two actions). (actions, the lane's mean offset
    afterwards), or None when that does not do (or without paint under three stretches)."""
    moved, drags = screen.copy(), []
    judged = _judge(moved, verts, points)
    for _ in range(MAX_VERTEX_DRAGS + 1):
        if judged is None:
            return None
        excess, mean, places = judged
        if excess <= (0.0 if drags else KEEP_EXCESS):  # once mending, all the way
            return drags, mean
        if len(drags) >= MAX_VERTEX_DRAGS:
            return None
        best = _best_step(moved, verts, points, places, excess, mean, MAX_VERTEX_DRAGS - len(drags))
        if best is None or best[0][0] >= excess:
            return None  # no drag brings it nearer
        judged, v, trial, on = best
        dst = (float(trial[v, 0]), float(trial[v, 1]))
        if on is not None:  # a click on the segment puts the vertex in there, a drag moves it
            drags += [("click", on), ("drag", (on, dst))]
        elif drags and drags[-1][1][1] == tuple(moved[v]):  # the vertex just dragged, again: one drag to here
            drags[-1] = ("drag", (drags[-1][1][0], dst))
        else:
            drags.append(("drag", (tuple(moved[v]), dst)))
        moved = trial
    return None


def _best_step(moved, verts, points, places, excess: float, mean: float, room: int) -> tuple | None:
    """The step of :func:`_vertex_drags` that takes the lane's ``excess`` down the most per action: (the lane's
    judgement after it (:func:`_judge`), vertex, the lane after, where the segment is clicked or None for a drag of
    a vertex it has) or None. A vertex is
    dragged across by the offset where the lane is off near it (``places``: x, offset past the mean, excess); with
    ``room`` for two actions, a vertex may be put in instead (:func:`_insertions`: a click and a drag)."""
    xs, dev, over = places
    bad = xs[over > 0]
    trials = []
    for v in range(len(moved)):
        if np.abs(bad - moved[v, 0]).min() > PAINT_BIN_M:
            continue  # no stretch that is off near this vertex
        trial = moved.copy()
        trial[v, 1] -= float(np.interp(moved[v, 0], xs, dev))
        trials.append((v, trial, None))
    if room >= 2:
        trials += [(v, trial, on) for trial, v, on in _insertions(moved, xs, dev, mean)]
    best, best_gain = None, 0.0
    for v, trial, on in trials:
        after = _judge(trial, verts, points)
        gain = -np.inf if after is None else (excess - after[0]) / (1 if on is None else 2)
        if gain > best_gain:
            best, best_gain = (after, v, trial, on), gain
    return best


def _insertions(moved: np.ndarray, xs: np.ndarray, dev: np.ndarray, mean: float):
    """(the lane with a vertex put in, its index, where on the segment it is clicked) per place judged (``xs``, its
    offset ``dev`` past the lane's ``mean``) inside a segment, :data:`INSERT_CLEAR_M` from both its ends (a click
    there grabs no vertex), as a click on the segment and a drag do in the editor: the vertex moved across by the
    offset there past the mean (the lane's shape) or by all of it (onto the paint: the segment's ends on it)."""
    for x in np.unique(xs):
        i = int(np.searchsorted(moved[:, 0], x))
        if not 0 < i < len(moved) or not (moved[i - 1, 0] < x < moved[i, 0]):
            continue  # outside the lane, or its vertices not in order along x
        if min(x - moved[i - 1, 0], moved[i, 0] - x) < INSERT_CLEAR_M:
            continue
        on = (float(x), float(np.interp(x, moved[i - 1 : i + 1, 0], moved[i - 1 : i + 1, 1])))
        d = float(np.interp(x, xs, dev))
        for shift in (d, d + mean):
            yield np.insert(moved, i, [on[0], on[1] - shift], axis=0), i, on


def _painted_beyond(screen: np.ndarray, x_seen: float, far_end: bool, points: np.ndarray) -> bool:
    """The lane on screen runs on past where the line seen ends (``far_end``: beyond it, else before it) over
    bright paint: at least 2 dots within 0.35 m of it per 4 m of the stretch."""
    o = np.argsort(screen[:, 0])
    lo, hi = (x_seen, screen[o[-1], 0]) if far_end else (screen[o[0], 0], x_seen)
    if hi - lo <= 0:
        return False
    pts = _bright(points, SEED_BRIGHT)
    pts = pts[(pts[:, 0] >= lo) & (pts[:, 0] <= hi)]
    on = np.abs(np.interp(pts[:, 0], screen[o, 0], screen[o, 1]) - pts[:, 1]) <= PAINT_BAND_M
    return int(on.sum()) >= 2 * max(1.0, (hi - lo) / PAINT_BIN_M)


def _mend(
    screen: np.ndarray, verts: np.ndarray, points: np.ndarray | None, others: tuple[np.ndarray, ...] = ()
) -> list[tuple] | None:
    """The edits that make the lane on screen the lane seen (``verts``): [] keep it, drags (an end to where the line
    ends; with the view's ``points``, vertices back onto the paint or put in, up to five actions, when cheaper than
    a redraw) and then "," / "."; None when it must be redrawn. With ``points`` the lane is judged against the
    paint under it: a lane on paint all along is kept even where the line seen runs elsewhere (the trace is what
    errs), unless it runs along another line seen (``others``: its paint is that line's)."""
    elsewhere = points is not None and abs(_deviation(screen, verts)[0]) > SAME_LINE_M
    if elsewhere and (
        any(abs(_deviation(screen, o)[0]) <= SAME_LINE_M for o in others) or not _on_paint(screen, points)
    ):
        return None  # on another line's paint, or on none: not the lane seen under this id
    ends = [int(np.argmin(screen[:, 0])), int(np.argmax(screen[:, 0]))]
    targets = [verts[np.argmin(verts[:, 0])], verts[np.argmax(verts[:, 0])]]
    # an end at the view's side (a bend) is as far off as it is from the seen end, not only along x
    off = [
        abs(screen[e, 0] - t[0]) > END_TOL_M or np.hypot(*(screen[e] - t)) > SIDE_END_TOL_M
        for e, t in zip(ends, targets)
    ]
    if points is not None:  # an end beyond the line seen, with paint under it: the trace stopped short
        off = [o and not _painted_beyond(screen, t[0], e == ends[1], points) for o, t, e in zip(off, targets, ends)]
    if any(o and e not in (0, len(screen) - 1) for e, o in zip(ends, off)):
        return None  # an end that is not an end of the polyline: redraw
    drags = [("drag", (tuple(screen[e]), tuple(t))) for e, t, o in zip(ends, targets, off) if o]
    if points is None:
        mean, spread = _deviation(screen, verts)
        if spread > KEEP_TOL_M:
            return None
    else:
        moved = screen.copy()
        for _, (src, dst) in drags:
            moved[np.argmin(np.hypot(*(moved - src).T))] = dst
        fixed = _vertex_drags(moved, np.asarray(verts, float), points)
        if fixed is None:
            return None
        drags += fixed[0]
        mean = fixed[1]
    redraw = 1 + len(verts)  # Delete and a click per vertex: the mend is taken when cheaper
    if abs(mean) <= KEEP_TOL_M:
        return drags if len(drags) < redraw else None
    n = round(-mean / CELL_Y_M)
    if 1 <= abs(n) <= MAX_NUDGES and abs(mean + n * CELL_Y_M) <= KEEP_TOL_M and abs(n) + len(drags) < redraw:
        return drags + [("key", "," if n > 0 else ".")] * abs(n)  # the shape first, then the whole lane across
    return None


def _on_paint(screen, points: np.ndarray | None) -> bool:
    """The lane on screen lies on paint all along it (within a label cell, :func:`_paint_deviation`)."""
    if points is None:
        return False
    mean, spread = _paint_deviation(screen, points)
    return abs(mean) <= KEEP_TOL_M and spread <= CELL_Y_M


def _matches(lanes: dict[int, list], seen: dict[int, np.ndarray]) -> dict[int, int]:
    """Lane on screen -> the lane seen that it runs along (mean offset within 0.5 m), one to one, nearest first."""
    pairs = []
    for k, screen in lanes.items():
        if len(screen) < 2:
            continue
        for j, verts in seen.items():
            mean, _ = _deviation(screen, verts)
            if abs(mean) <= SAME_LINE_M:
                pairs.append((abs(mean), k != j, k, j))  # a tie: the lane under its own number
    out: dict[int, int] = {}
    for _, _, k, j in sorted(pairs):
        if k not in out and j not in out.values():
            out[k] = j
    return out


def sighted_plan(
    lanes: dict[int, list], selected: int, seen: dict[int, np.ndarray], points: np.ndarray | None = None
) -> list[tuple]:
    """Actions from what the page shows: renumber, keep, move by cells, redraw or delete the lanes on screen; draw
    those missing. A lane on screen that runs along a line seen under another number is renumbered (Shift + the
    number: the app swaps it with the lane there), not redrawn. With the view's ``points``, a lane on screen is
    judged against the paint under it (else against the lane seen), and one the labeller does not see this frame
    but that lies on paint all along is left alone (a line whose paint the frame shows too faintly to follow)."""
    out, sel = [], [selected]
    lanes = {k: v for k, v in lanes.items() if len(v)}

    def select(k: int) -> list[tuple]:
        if sel[0] == k:
            return []
        sel[0] = k
        return [("key", str(k))]

    match = _matches(lanes, seen)
    for j in sorted(seen):  # renumber: the lane on screen along line j takes number j (a swap)
        k = next((k for k, m in match.items() if m == j), None)
        if k is None or k == j:
            continue
        out += select(k) + [("key", f"Shift+Digit{j}")]
        sel[0] = j
        lanes[j], other = lanes.pop(k), lanes.get(j)
        if other is not None:
            lanes[k] = other
        match = _matches(lanes, seen)
    for k, verts in sorted(seen.items()):
        screen = lanes.get(k)
        if screen is not None and len(screen) >= 2:
            others = tuple(v for j, v in seen.items() if j != k)
            mend = _mend(np.asarray(screen, float), verts, points, others)
            if mend is not None:
                out += (select(k) + mend) if mend else []
                continue
        out += select(k) + ([("key", "Delete")] if screen is not None and len(screen) else [])
        out += [("click", (float(x), float(y))) for x, y in verts]
    for j in sorted(lanes):
        if j not in seen and not _on_paint(lanes[j], points):
            out += select(j) + [("key", "Delete")]
    return out + [("key", "s")]


# -- the tree ---------------------------------------------------------------------------------------------------


def make_sequence(out: Path, frames: int, seed: int) -> tuple[Path, list[str], dict[str, np.ndarray]]:
    """A one-sequence K-Lane-Sim tree with its labels taken away; returns (root, ts in order, ts -> label)."""
    import klane.io
    from klane.sim import generate, presets

    presets.SMALL_SEQUENCE_FRAMES = frames  # "small" cuts sequences of 6 frames; one sequence of them all here
    root = generate(out / "KLane", frames=frames, seed=seed, preset="small", pcd_format="binary")
    index = klane.io.DatasetIndex(root)
    truth = {rec.ts: klane.io.read_label(rec.paths["label"]) for rec in index.frames}
    order = [rec.ts for rec in index.frames]
    assert len(index.sequences) == 1, index.sequences
    reset_labels(root)
    return root, order, truth


def reset_labels(root: Path) -> None:
    """Every label, label image and kept vertices out of the tree (the simulator's and the last way's)."""
    seq = root / "train" / "seq_1"
    for folder in (seq / "bev_tensor_label", seq / "bev_image_label", root / "test"):
        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir()
    shutil.rmtree(seq / ".klane-vertices", ignore_errors=True)


def train_demo(out: Path, epochs: int, seed: int) -> Path:
    """The demo's network (klane/presets/demo.py) trained for ``epochs`` on a fresh 40-frame K-Lane-Sim set."""
    from klane.sim import generate

    data = generate(out / "train-data", frames=40, seed=seed + 1000, preset="small", pcd_format="binary")
    run = out / "run"
    cmd = [
        sys.executable,
        "-m",
        "klane",
        "train",
        "--config",
        "demo",
        "--data-root",
        str(data),
        "--out",
        str(run),
        "--epochs",
        str(epochs),
        "--no-progress",
    ]
    subprocess.run(cmd, check=True, env={**os.environ, "PYTHONPATH": str(ROOT / "src")})
    return run / "best.pt"


# -- the labeller in the browser --------------------------------------------------------------------------------

STATE_JS = """() => { const e = window.klane.editor, m = p => p.map(q => e.toMetres(q));
  const lanes = {}; for (const [k, p] of Object.entries(e.lanes)) if (p.length && !e.noLine.has(+k)) lanes[k] = m(p);
  const props = {}; for (const [k, p] of Object.entries(e.proposals)) if (p.length) props[k] = m(p);
  return {lanes, proposals: props, selected: e.lane}; }"""


def read_state(page) -> tuple[dict, dict, int]:
    s = page.evaluate(STATE_JS)
    lanes = {int(k): v for k, v in s["lanes"].items()}
    return lanes, {int(k): v for k, v in s["proposals"].items()}, int(s["selected"])


SCREEN_JS = "xy => window.klane.editor.toScreen(window.klane.editor.fromMetres(xy))"


def _on_canvas(page, box: dict, xy) -> tuple[float, float]:
    """The page position of the point ``xy`` (metres), a pixel inside the canvas at most: a point on the image's
    near edge (x = 0) or side lies on the canvas's border when the image fills it, where a press is not the
    canvas's and the page may end (a person grabs or clicks it a pixel in, within the editor's reach of 7 px)."""
    sx, sy = page.evaluate(SCREEN_JS, list(xy))
    return box["x"] + min(max(sx, 1.0), box["width"] - 1.0), box["y"] + min(max(sy, 1.0), box["height"] - 1.0)


def click_metres(page, xy) -> None:
    page.mouse.click(*_on_canvas(page, page.locator("#label-canvas").bounding_box(), xy))


def drag_metres(page, src, dst) -> None:
    box = page.locator("#label-canvas").bounding_box()
    (sx, sy), (tx, ty) = _on_canvas(page, box, src), _on_canvas(page, box, dst)
    page.mouse.move(sx, sy)
    page.mouse.down()
    page.mouse.move(tx, ty, steps=4)
    page.mouse.up()


def wait_ready(page, ts: str, way: str, view: str = "single") -> None:
    """The frame is shown and its starting point (or proposals) settled."""
    cond = {
        "scratch": "true",
        "propagated": "document.getElementById('label-start-msg').textContent !== ''",
        "pre-labelled": "S.proposalsTs === ts",
    }[way]
    if view == "accum":  # the accumulated picture of this frame is on screen (the checkbox's note says so)
        cond += (
            " && window.klane.editor.image && window.klane.editor.image !== S.bevImg"
            " && / registered by ego motion$/.test(document.getElementById('l-accum-msg').textContent)"
        )
    page.wait_for_function(
        f"ts => {{ const S = window.klane.S; return S.frame && S.frame.ts === ts && S.label && S.label.ts === ts && ({cond}); }}",
        arg=ts,
        timeout=WAIT_MS,
    )


MAX_ROUNDS = 3  # plan, act, look again: a mend that missed by a pixel is planned again from what the screen shows


def unmet_lanes(lanes: dict, truth: Truth) -> list[int]:
    return [k for k in truth.ids if not done(lanes.get(k), k, truth)] + [j for j in lanes if j not in truth.ids]


def act(page, actions: list[tuple]) -> None:
    for kind, what in actions:
        if kind == "click":
            click_metres(page, what)
        elif kind == "drag":
            drag_metres(page, *what)
        else:
            page.keyboard.press(what)


def label_frame(
    page, ts: str, way: str, truth: Truth, edit: bool, labeller: str = "oracle", view: str = "single"
) -> dict:
    wait_ready(page, ts, way, view)
    done_actions: list[tuple] = []
    _, proposals, _ = read_state(page)
    proposal_f1 = [lane_f1(proposals.get(k), k, truth) for k in truth.ids] if proposals else []
    if labeller == "sighted":  # one look at the page's BEV view, then act (the truth is only measured, after)
        lanes, _, selected = read_state(page)
        pts = paint_points(page)
        done_actions = sighted_plan(lanes, selected, seen_lanes(pts), pts)[:-1]
        if os.environ.get("KLANE_SIGHTED_DUMP"):  # diagnostics: what it saw, to replay its plan offline
            import io

            from klane.atomic import atomic_write_bytes

            buf = io.BytesIO()
            np.savez(
                buf,
                pts=pts,
                selected=selected,
                lanes=json.dumps({k: np.asarray(v).tolist() for k, v in lanes.items()}),
                grid=truth.grid,
                verts=json.dumps({k: v.tolist() for k, v in truth.vertices.items()}),
            )
            dump = Path(os.environ["KLANE_SIGHTED_DUMP"]) / f"{way}-{view}-{ts}.npz"
            dump.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(dump, buf.getvalue(), overwrite=False)
        act(page, done_actions)
    for _ in range(MAX_ROUNDS if labeller == "oracle" else 0):
        lanes, proposals, selected = read_state(page)
        if done_actions and not unmet_lanes(lanes, truth):
            break
        actions = choose(lanes, selected, proposals, truth, edit)[:-1]  # the save comes last, once
        act(page, actions)
        done_actions += actions
        if not actions:
            break
    final, _, _ = read_state(page)
    saved = not page.is_disabled("#l-save")  # else nothing drawn (the labeller saw no lane): nothing to save
    if not saved:
        print(f"  {way:12s} frame {ts}: no lane drawn, not saved (scored as a label without lanes)", flush=True)
    else:
        page.keyboard.press("s")
        done_actions.append(("key", "s"))
        page.wait_for_function(
            "() => /^(saved|.* not saved)/.test(document.getElementById('label-msg').textContent)", timeout=WAIT_MS
        )
        msg = page.text_content("#label-msg")
        if not msg.startswith("saved"):
            raise RuntimeError(f"frame {ts} ({way}): {msg}")
    return {
        "actions": len(done_actions),
        "saved": saved,
        "clicks": sum(kind in ("click", "drag") for kind, _ in done_actions),
        "keys": [what for kind, what in done_actions if kind == "key"],
        "unmet": unmet_lanes(final, truth),
        "accepted": sum(what in ("a", "A") for kind, what in done_actions if kind == "key"),
        "proposal_lane_f1": proposal_f1,
    }


def run_way(
    root: Path,
    order,
    truth: dict[str, Truth],
    way: str,
    model_args: list[str],
    edit: bool,
    labeller: str = "oracle",
    view: str = "single",
) -> list[dict]:
    from playwright.sync_api import sync_playwright

    from tests.app.live import CHROMIUM, CHROMIUM_ARGS, app_process

    reset_labels(root)
    rows = []
    with app_process(root, *(model_args if way == "pre-labelled" else [])) as url, sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1600, "height": 1000})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(url)
        page.wait_for_selector("body[data-ready='1']", timeout=WAIT_MS)
        page.keyboard.press("Alt+Digit4")  # the Label tab (setup, not counted: once a session)
        if way != "pre-labelled":  # no model: `klane app` pre-labels with the shipped sim-drives-rnf unless told not to
            page.select_option("#model-select", "")
            page.wait_for_function("() => !window.klane.S.info.models.active", timeout=WAIT_MS)
        if way != "propagated":
            page.select_option("#l-start-from", "none")
        if view == "accum":
            page.keyboard.press("b")  # the accumulated BEV, kept on from frame to frame (setup: once a session)
        for n, ts in enumerate(order):
            start = time.perf_counter()
            if n:
                page.keyboard.press("ArrowRight")
            row = label_frame(page, ts, way, truth[ts], edit, labeller, view)
            row["seconds"] = time.perf_counter() - start
            rows.append(row)
            print(f"  {way:12s} frame {n:2d}: {row['actions']:2d} actions, {row['seconds']:5.1f} s", flush=True)
        browser.close()
        if errors:
            raise RuntimeError(f"{way}: page errors {errors}")
    return rows


def saved_f1(root: Path, truth: dict[str, np.ndarray]) -> list[float]:
    """Per frame, the saved label's conf F1 against the ground truth (one-cell tolerance, the lanes' own rule)."""
    from klane.geometry import labels as L
    from klane.metrics import frame_f1

    return [frame_f1(L.conf_of(label), L.conf_of(saved), "conf", True) for label, saved in _saved_labels(root, truth)]


def saved_range_counts(root: Path, truth: dict[str, np.ndarray]) -> list[dict]:
    """Per frame, (tp, fp, fn) of the saved label against the truth near and far (:func:`range_counts`)."""
    return [range_counts(label, saved) for label, saved in _saved_labels(root, truth)]


def _saved_labels(root: Path, truth: dict[str, np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
    """(truth, saved label) per frame; a frame the labeller left unsaved (it saw no lane) has no lanes."""
    import klane.io
    from klane.geometry import labels as L

    index = klane.io.DatasetIndex(root)
    recs = [index.frame(ts) for ts in truth]
    empty = L.rasterize_polylines({})
    return [
        (label, klane.io.read_label(rec.paths["label"]) if rec.has("label") else empty)
        for rec, label in zip(recs, truth.values())
    ]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--seed", type=int, default=7, help="seed of the labelled sequence")
    model = parser.add_mutually_exclusive_group()
    model.add_argument("--ckpt", help="the network that pre-labels: a file or a zoo name (e.g. sim-drives-rnf)")
    model.add_argument("--heuristic", action="store_true", help="pre-label with the model-free heuristic")
    model.add_argument("--train-epochs", type=int, help="train the demo preset this many epochs first")
    parser.add_argument(
        "--policy",
        choices=("edit", "redraw"),
        default="edit",
        help="mend a lane that is off by moving it sideways or dragging an end when that is enough (edit), or "
        "always redraw it (redraw: only redraw / renumber / delete)",
    )
    parser.add_argument("--ways", default=",".join(WAYS), help="comma-separated subset of " + ", ".join(WAYS))
    parser.add_argument(
        "--labeller",
        choices=("oracle", "sighted"),
        default="oracle",
        help="oracle: mends lanes against the ground truth; sighted: places vertices from the page's BEV view "
        "only (its paint points), as a person would",
    )
    parser.add_argument(
        "--views",
        default="single",
        help="comma-separated views the labeller works on, each way once per view: single (the frame's own BEV "
        "labelling view), accum (the accumulated BEV, key b: the neighbouring frames registered by ego motion)",
    )
    parser.add_argument("--json", help="also write every figure to this file")
    args = parser.parse_args()
    ways = [w for w in args.ways.split(",") if w]
    if set(ways) - set(WAYS):
        parser.error(f"--ways: expected some of {', '.join(WAYS)}")
    views = [v for v in args.views.split(",") if v]
    if not views or set(views) - set(VIEWS):
        parser.error(f"--views: expected some of {', '.join(VIEWS)}")
    if args.ckpt:  # a file, or a name in klane's model zoo (sim-drives-rnf)
        from klane.models.zoo import resolve_checkpoint

        try:
            args.ckpt_path = resolve_checkpoint(args.ckpt).resolve()
        except FileNotFoundError as e:
            parser.error(f"--ckpt {e}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if "pre-labelled" not in ways:
            model_args, model_name = [], "no model (no pre-labelled way)"
        elif args.heuristic:
            model_args, model_name = ["--model", "heuristic"], "the heuristic"
        elif args.ckpt:
            model_args, model_name = ["--ckpt", str(args.ckpt_path)], args.ckpt
        else:
            epochs = args.train_epochs or 8
            ckpt = train_demo(tmp, epochs, args.seed)
            model_args, model_name = ["--ckpt", str(ckpt)], f"the demo preset trained {epochs} epochs here"
        started = time.perf_counter()
        root, order, labels = make_sequence(tmp, args.frames, args.seed)
        print(
            f"{args.frames}-frame K-Lane-Sim sequence (seed {args.seed}) made in {time.perf_counter() - started:.0f} s"
        )
        truth = {ts: truth_of(label) for ts, label in labels.items()}
        results, quality, ranges = {}, {}, {}
        for view in views:
            for way in ways:
                name = way_name(way, view)
                results[name] = run_way(root, order, truth, way, model_args, args.policy == "edit", args.labeller, view)
                quality[name] = saved_f1(root, labels)
                ranges[name] = saved_range_counts(root, labels)
    report(results, quality, model_name, args, ranges)
    return 0


def way_name(way: str, view: str) -> str:
    """The row a way of working gets in the report: the way, "+acc" on the accumulated BEV."""
    return way if view == "single" else f"{way}+acc"


def report(results: dict, quality: dict, model_name: str, args, ranges: dict | None = None) -> None:
    n = args.frames
    print(
        f"\nlabeller: {args.labeller}"
        + (" (vertices from the page's BEV view only)" if args.labeller == "sighted" else "")
    )
    print(f"\nlabelling a {n}-frame K-Lane-Sim sequence to its ground truth (lane done: F1 >= {DONE_F1}, one-cell")
    print(f"tolerance); pre-labels by {model_name}; headless Chromium 1600 x 1000, `klane app` in its own process")
    print(f"policy for a lane that is not done: {POLICIES[args.policy]}")
    print(f"{'way':16s} {'actions/frame':>19s} {'seconds/frame':>15s} {'total actions':>14s} {'saved F1':>13s}")
    for way, rows in results.items():
        acts = [r["actions"] for r in rows]
        secs = [r["seconds"] for r in rows]
        f1 = statistics.median(quality[way])
        span = f"{statistics.median(acts):5.1f} ({min(acts)}-{max(acts)})"
        print(f"{way:16s} {span:>19s} {statistics.median(secs):15.1f} {sum(acts):14d} {f1:13.3f}")
    print("\nper frame, actions (seconds):")
    print("frame " + "".join(f"{w:>18s}" for w in results))
    for i in range(n):
        cells = [f"{results[w][i]['actions']:5d} ({results[w][i]['seconds']:5.1f} s)" for w in results]
        print(f"{i:5d} " + "".join(f"{c:>18s}" for c in cells))
    for name in (w for w in results if w.startswith("propagated")):
        med = statistics.median(r["actions"] for r in results[name])
        print(f"\ngoal: median <= 5 actions a frame {name}: {med:.1f} -> {'met' if med <= 5 else 'NOT met'}")
    if "pre-labelled" in results and "scratch" in results:
        worse = [i for i in range(n) if results["pre-labelled"][i]["actions"] > results["scratch"][i]["actions"]]
        print(f"goal: pre-labelled no worse than scratch on any frame: {'met' if not worse else f'NOT met on {worse}'}")
    if "pre-labelled" in results:
        rows = results["pre-labelled"]
        f1s = [f for r in rows for f in r["proposal_lane_f1"]]
        accepted = sum(r["accepted"] for r in rows)
        passing = sum(f >= DONE_F1 for f in f1s)
        if f1s:
            print(
                f"the model's lanes: median lane F1 {statistics.median(f1s):.3f} against the ground truth, {passing} of "
                f"{len(f1s)} lanes done as proposed; accept keys pressed: {accepted}"
            )
    unmet = {w: sum(bool(r["unmet"]) for r in rows) for w, rows in results.items()}
    print(f"frames saved with a lane not done: {unmet}" + (" (should be 0)" if args.labeller == "oracle" else ""))
    if ranges:
        print(
            f"\nsaved labels against the simulator's truth, conf F1 (one-cell tolerance), near x <= {NEAR_X_M:g} m / far:"
        )
        print(
            f"{'way':16s} {'near, all frames':>14s} {'far, all frames':>16s} {'near per frame':>22s} {'far per frame':>22s}"
        )
        for way, per in ranges.items():
            cells = []
            for name in RANGES:
                f1s = [f1_of([c[name]]) for c in per]
                cells.append(f"{min(f1s):.2f}-{max(f1s):.2f} (med {statistics.median(f1s):.2f})")
            near, far = (f1_of([c[name] for c in per]) for name in RANGES)
            print(f"{way:16s} {near:14.3f} {far:16.3f} {cells[0]:>22s} {cells[1]:>22s}")
        lowest = {w: min(f1_of([c[name] for c in per]) for name in RANGES) for w, per in ranges.items()}
        met = [w for w, f in lowest.items() if f >= 0.9]
        print(
            f"goal: conf F1 >= 0.9 against the truth at every range: lowest {min(lowest.values()):.3f}; met by "
            + (", ".join(met) if met else "no way")
        )
    if args.json:
        figures = {"results": results, "saved_f1": quality, "model": model_name, "labeller": args.labeller}
        figures |= {"seed": args.seed, "frames": n}  # bench/labelling_table.py names each drive by its seed
        if ranges:
            figures["range_counts"] = ranges
        Path(args.json).write_text(json.dumps(figures, indent=1))


if __name__ == "__main__":
    sys.exit(main())
