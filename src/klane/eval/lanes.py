"""Lane-instance metrics in metres (docs/benchmark.md#lanes-in-metres): lanes matched one to one, beside the
per-cell F1 (which they never change). Three named, versioned rules, recorded in a result's JSON:

- ``LANE_RULE`` (OpenLane-style, 2D, K-Lane's range; OpenLane's eval_3D_lane.py settles the details): each lane is
  resampled at stations x = 0, 1, ..., 46 m (``station_m``) by linear interpolation in x; a station is visible for
  a lane inside the x extent of its points with the interpolated y inside the ROI (points outside the ROI are
  dropped first; a lane with fewer than 2 points or 2 visible stations is dropped). Per (truth, prediction) pair and
  station: both visible -> |dy| capped at 1.5 m, one visible -> 1.5 m (the match distance: never a match), neither
  -> 0. The pair's cost is the sum over stations; the min-cost one-to-one assignment (scipy's linear_sum_assignment)
  pairs the lanes, and an assigned pair is matched when at least one station both see lies within 1.5 m. A matched
  truth lane is found (recall) when at least 75 % of its visible stations lie within 1.5 m; a matched prediction is
  right (precision) when 75 % of its own do. Counts are pooled over the frames of a group; F1 = 2 P R / (P + R). Lateral error: per matched pair, the mean |dy| over
  the stations both see, near (x < 20 m) and far (x >= 20 m); the group's error is the mean over pairs. Lane-id
  accuracy: matched pairs with the same lane id.
- ``SWEEP_RULE``: where every prediction has a score, the same matching with only the predictions scoring at least
  t, for t = 0, 0.05, ..., 0.95: the PR curve; AP = the area under its precision envelope (all-point, as VOC);
  the best F1 and its threshold.
- ``CHAMFER_RULE`` (the online HD-map benchmarks'): each lane resampled at 100 points evenly along its length;
  Chamfer distance = (mean nearest distance truth -> prediction + prediction -> truth) / 2 (direction-free);
  predictions by score, highest first, each a true positive when its nearest truth lane (least Chamfer distance)
  is within the threshold and not taken yet; AP (all-point) at 0.5, 1.0 and 1.5 m and their mean.

No torch; eval never runs a network.
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from klane import constants as C

__all__ = [
    "CHAMFER_RULE",
    "LANE_METRICS",
    "LANE_RULE",
    "LANE_RULES",
    "SWEEP_RULE",
    "FrameLanes",
    "aggregate_lanes",
    "average_precision",
    "chamfer_distance",
    "lane_rules",
    "match_lanes",
    "resample_lane",
    "score_frame_lanes",
]

LANE_RULE = {
    "name": "openlane-2d",
    "version": 1,
    "station_m": 1.0,  # stations x = 0, station_m, 2 station_m, ... < 46.08 m
    "x_range_m": list(C.ROI_X),
    "y_range_m": list(C.ROI_Y),
    "match_m": 1.5,  # a station matches within this lateral distance
    "min_match_ratio": 0.75,  # of the lane's visible stations
    "unseen_station_cost_m": 1.5,  # a station only one of the two lanes sees (= match_m, as OpenLane)
    "station_cost_cap_m": 1.5,  # a seen station's cost is min(|dy|, this): a far lane cannot break a right pair
    "matched_pair": "assigned, with at least one station both lanes see within match_m",
    "assignment": "min-cost one-to-one, scipy.optimize.linear_sum_assignment on the summed station distances",
    "near_m": [0.0, 20.0],
    "far_m": [20.0, C.ROI_X[1]],
    "aggregation": "counts pooled over the frames of a group; lateral errors: mean over matched pairs",
}
SWEEP_RULE = {
    "name": "score-sweep",
    "version": 1,
    "thresholds": [round(0.05 * i, 2) for i in range(20)],  # keep predictions with score >= t
    "matching": "openlane-2d",
    "ap": "area under the precision envelope of the (recall, precision) points, all-point (VOC)",
}
CHAMFER_RULE = {
    "name": "chamfer-ap",
    "version": 1,
    "thresholds_m": [0.5, 1.0, 1.5],
    "samples": 100,  # points per lane, evenly along its length
    "distance": "(mean nearest truth->prediction + mean nearest prediction->truth) / 2",
    "assignment": "by score (highest first), each to its nearest truth lane if within threshold and not taken",
    "ap": "all-point (VOC), pooled over the frames of a group",
}
LANE_RULES = {"openlane_2d": LANE_RULE, "score_sweep": SWEEP_RULE, "chamfer_ap": CHAMFER_RULE}
# What aggregate_lanes reports for a group (percent, except the errors in metres).
LANE_METRICS = ("f1", "precision", "recall", "lateral_near_m", "lateral_far_m", "id_accuracy", "chamfer_ap")


def lane_rules(station_m: float = LANE_RULE["station_m"]) -> dict:
    """The three rules as a result records them (``station_m`` as configured)."""
    rules = copy.deepcopy(LANE_RULES)
    rules["openlane_2d"]["station_m"] = float(station_m)
    return rules


def _stations(station_m: float) -> np.ndarray:
    if not station_m > 0:
        raise ValueError(f"station spacing {station_m!r} m, expected a positive number")
    return np.arange(C.ROI_X[0], C.ROI_X[1], float(station_m))


def resample_lane(points, stations: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """A lane's y at each station and which stations it sees (``LANE_RULE``), or None when the lane is dropped
    (fewer than 2 points inside the ROI, or fewer than 2 visible stations)."""
    xy = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    inside = (xy[:, 0] >= C.ROI_X[0]) & (xy[:, 0] <= C.ROI_X[1]) & (xy[:, 1] >= C.ROI_Y[0]) & (xy[:, 1] <= C.ROI_Y[1])
    xy = xy[inside]
    if len(xy) < 2:
        return None
    if np.all(xy[1:, 0] > xy[:-1, 0]):  # already strictly ascending in x (lanes of a grid): as they are
        xs, ys = xy[:, 0], xy[:, 1]
    else:  # sorted in x; points at one x: their mean y
        xs, inverse = np.unique(xy[:, 0], return_inverse=True)
        ys = np.bincount(inverse, weights=xy[:, 1]) / np.bincount(inverse)
    y = np.interp(stations, xs, ys)
    seen = (stations >= xs[0]) & (stations <= xs[-1]) & (y >= C.ROI_Y[0]) & (y <= C.ROI_Y[1])
    if np.count_nonzero(seen) < 2:
        return None
    return y, seen


@dataclass
class _Sampled:
    ids: np.ndarray  # (n,) lane ids
    y: np.ndarray  # (n, S)
    seen: np.ndarray  # (n, S) bool
    scores: np.ndarray  # (n,), NaN where a lane has no score
    index: np.ndarray | None = None  # (n,) each lane's place among the lanes given (the dropped ones left out)


def _xy(points) -> np.ndarray:
    """A lane's points as (N, 2) float64 (a lane's own array when it is one already)."""
    if type(points) is np.ndarray and points.dtype == np.float64 and points.ndim == 2 and points.shape[1] == 2:
        return points
    return np.asarray(points, dtype=np.float64).reshape(-1, 2)


def _sample(lanes: Sequence, stations: np.ndarray) -> _Sampled:
    """``resample_lane`` of every lane in one pass, the dropped lanes left out (the same numbers, bit for bit:
    tests/eval/test_eval_lanes_restated.py)."""
    n, s = len(lanes), len(stations)
    if not n:
        return _Sampled(np.zeros(0, np.int64), np.zeros((0, s)), np.zeros((0, s), bool), np.zeros(0), np.zeros(0, int))
    pts = [_xy(lane.points) for lane in lanes]
    xy = np.concatenate(pts)
    lane = np.repeat(np.arange(n), [len(v) for v in pts])
    x, y = xy[:, 0], xy[:, 1]
    inside = (x >= C.ROI_X[0]) & (x <= C.ROI_X[1]) & (y >= C.ROI_Y[0]) & (y <= C.ROI_Y[1])
    x, y, lane = x[inside], y[inside], lane[inside]
    x, y, lane = _ascending(x, y, lane)
    # lanes of at least 2 points after merging points at one x (fewer see at most one station: dropped)
    count = np.bincount(lane, minlength=n)
    kept = np.flatnonzero(count >= 2)
    if len(kept) < n:
        mine = count[lane] >= 2
        x, y = x[mine], y[mine]
    y_at, seen = _interp_lanes(x, y, count[kept], stations)
    ok = seen.sum(1) >= 2
    kept, y_at, seen = kept[ok], y_at[ok], seen[ok]
    return _Sampled(
        np.asarray([int(lanes[i].id) for i in kept], np.int64).reshape(-1),
        y_at,
        seen,
        np.asarray([np.nan if lanes[i].score is None else lanes[i].score for i in kept], np.float64).reshape(-1),
        kept,
    )


def _sample_both(gt_lanes: Sequence, pred_lanes: Sequence, stations: np.ndarray) -> tuple[_Sampled, _Sampled]:
    """``_sample`` of the truth and the predicted lanes, in one pass (each lane's numbers are its own)."""
    both = _sample([*gt_lanes, *pred_lanes], stations)
    g = int(np.searchsorted(both.index, len(gt_lanes)))  # the kept truth lanes come first

    def part(at: slice, first: int) -> _Sampled:
        return _Sampled(both.ids[at], both.y[at], both.seen[at], both.scores[at], both.index[at] - first)

    return part(slice(0, g), 0), part(slice(g, None), len(gt_lanes))


def _ascending(x: np.ndarray, y: np.ndarray, lane: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each lane's points strictly ascending in x, points at one x merged into their mean y (``resample_lane``'s
    np.unique + bincount, per lane: the same sums in the same order). Lanes of a grid pass as they are."""
    same = lane[1:] == lane[:-1]
    if not (same & ~(x[1:] > x[:-1])).any():
        return x, y, lane
    order = np.lexsort((x, lane))  # by lane, then x; stable
    xs, ls = x[order], lane[order]
    new = np.concatenate([[True], (ls[1:] != ls[:-1]) | (xs[1:] != xs[:-1])])
    group = np.cumsum(new) - 1  # group of each sorted point
    of_point = np.empty_like(group)
    of_point[order] = group  # group of each point in its own order: bincount sums in the lanes' point order
    k = int(group[-1]) + 1 if len(group) else 0
    merged = np.bincount(of_point, weights=y, minlength=k) / np.bincount(of_point, minlength=k)
    return xs[new], merged, ls[new]


def _interp_lanes(
    x: np.ndarray, y: np.ndarray, counts: np.ndarray, stations: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(lanes, S) ``np.interp(stations, x_k, y_k)`` of each lane k (its ``counts[k]`` >= 2 points, strictly ascending
    in x, one lane after the other in ``x``, ``y``), and which stations the lane sees: inside its x extent, with y
    inside the ROI."""
    n, s = len(counts), len(stations)
    if not n:
        return np.zeros((0, s)), np.zeros((0, s), bool)
    ends = np.cumsum(counts).tolist()
    starts = [0, *ends[:-1]]
    out = np.array([np.interp(stations, x[a:b], y[a:b]) for a, b in zip(starts, ends, strict=True)])
    lo, hi = x[starts][:, None], x[np.asarray(ends) - 1][:, None]
    seen = (stations >= lo) & (stations <= hi) & (out >= C.ROI_Y[0]) & (out <= C.ROI_Y[1])
    return out, seen


@dataclass
class _Pairs:
    cost: np.ndarray  # (g, p) summed station distances
    hits: list  # (g, p) stations both see within match_m (nested lists: a frame's few pairs go faster in Python)
    near: list  # (g, p) summed |dy| over both-seen near stations
    near_n: list
    far: list
    far_n: list
    gt_need: list  # (g,) hits a truth lane needs to be found: min_match_ratio x its visible stations
    pred_need: list  # (p,) hits a prediction needs to be right


def _pairs(gt: _Sampled, pred: _Sampled, stations: np.ndarray, rule: dict) -> _Pairs:
    match_m = rule["match_m"]
    dy = np.abs(gt.y[:, None, :] - pred.y[None, :, :])  # (g, p, S)
    both = gt.seen[:, None, :] & pred.seen[None, :, :]
    one = gt.seen[:, None, :] ^ pred.seen[None, :, :]
    # a station farther than match_m costs match_m, as one only one lane sees (klane's cap; OpenLane sums |dy|)
    seen_cost = np.minimum(dy, rule["station_cost_cap_m"])
    dist = np.where(both, seen_cost, 0.0) + np.where(one, rule["unseen_station_cost_m"], 0.0)
    near_station = stations < rule["near_m"][1]
    both_near, both_far = both & near_station, both & ~near_station
    return _Pairs(
        dist.sum(-1),
        (both & (dy < match_m)).sum(-1).tolist(),
        np.where(both_near, dy, 0.0).sum(-1).tolist(),
        both_near.sum(-1).tolist(),
        np.where(both_far, dy, 0.0).sum(-1).tolist(),
        both_far.sum(-1).tolist(),
        [rule["min_match_ratio"] * n for n in gt.seen.sum(-1).tolist()],
        [rule["min_match_ratio"] * n for n in pred.seen.sum(-1).tolist()],
    )


def _match(pairs: _Pairs, gt: _Sampled, pred: _Sampled, keep: np.ndarray, rule: dict, lateral: bool = True) -> dict:
    """Counts of one frame for the predictions ``keep`` (indices into pred); without ``lateral``, only "gt", "pred",
    "found" and "right" (the score sweep's)."""
    out = {"gt": len(gt.ids), "pred": len(keep), "found": 0, "right": 0}
    if lateral:
        out.update(matched=0, same_id=0, near_sum=0.0, near_pairs=0, far_sum=0.0, far_pairs=0)
    if not len(gt.ids) or not len(keep):
        return out
    from scipy.optimize import linear_sum_assignment  # heavy import (~0.5 s); only scoring lanes needs it

    rows, cols = linear_sum_assignment(pairs.cost[:, keep])
    gt_ids, pred_ids = (gt.ids.tolist(), pred.ids.tolist()) if lateral else ((), ())
    found = right = 0
    for g, p in zip(rows.tolist(), keep[cols].tolist(), strict=True):
        hits = pairs.hits[g][p]
        if not hits:  # no station in common within match_m: an assignment, not a match
            continue
        found += hits >= pairs.gt_need[g]
        right += hits >= pairs.pred_need[p]
        if not lateral:
            continue
        out["matched"] += 1
        out["same_id"] += gt_ids[g] == pred_ids[p]
        if pairs.near_n[g][p]:
            out["near_sum"] += pairs.near[g][p] / pairs.near_n[g][p]
            out["near_pairs"] += 1
        if pairs.far_n[g][p]:
            out["far_sum"] += pairs.far[g][p] / pairs.far_n[g][p]
            out["far_pairs"] += 1
    out["found"], out["right"] = int(found), int(right)
    return out


def match_lanes(gt_lanes: Sequence, pred_lanes: Sequence, station_m: float = LANE_RULE["station_m"]) -> dict:
    """One frame by ``LANE_RULE``: counts {"gt", "pred", "found", "right", "matched", "same_id", "near_sum",
    "near_pairs", "far_sum", "far_pairs"} (lanes left after the drop rule; sums of per-pair mean errors in m)."""
    stations = _stations(station_m)
    gt, pred = _sample_both(gt_lanes, pred_lanes, stations)
    return _match(_pairs(gt, pred, stations, LANE_RULE), gt, pred, np.arange(len(pred.ids)), LANE_RULE)


# ---------------------------------------------------------------- Chamfer
def _along(points, samples: int) -> np.ndarray:
    """``samples`` points evenly along a polyline's length (a single point repeated)."""
    xy = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    seg = np.hypot(*np.diff(xy, axis=0).T) if len(xy) > 1 else np.zeros(0)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] == 0:
        return np.repeat(xy[:1], samples, axis=0)
    at = np.linspace(0.0, s[-1], samples)
    return np.stack([np.interp(at, s, xy[:, 0]), np.interp(at, s, xy[:, 1])], axis=1)


def _along_many(lanes: Sequence, samples: int) -> np.ndarray:
    """(lanes, samples, 2): ``_along`` of every lane in one pass (the lanes joined, each shifted to its own stretch
    of one arc-length axis)."""
    return np.stack(_along_xy(lanes, samples), axis=-1)


@functools.cache
def _unit_steps(samples: int) -> np.ndarray:
    """np.linspace(0, 1, samples), made once (read only)."""
    out = np.linspace(0.0, 1.0, samples)
    out.flags.writeable = False
    return out


def _along_xy(lanes: Sequence, samples: int) -> tuple[np.ndarray, np.ndarray]:
    """``_along_many``'s x and y, (lanes, samples) each."""
    return _along_sets([lanes], samples)[0]


def _along_sets(sets: Sequence[Sequence], samples: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """``_along_xy`` of each (non-empty) set of lanes, in one pass: each set on an arc-length axis of its own, so the
    numbers are those of one call per set."""
    pts = [_xy(lane.points) for lanes in sets for lane in lanes]
    counts = np.array([len(v) for v in pts])
    xy = np.concatenate(pts)
    lane = np.repeat(np.arange(len(pts)), counts)
    seg = np.hypot(*np.diff(xy, axis=0).T)
    seg[lane[1:] != lane[:-1]] = 0.0  # no length between one lane's end and the next one's start
    first = np.cumsum([0, *(len(lanes) for lanes in sets)]).tolist()  # each set's lanes: first[k] .. first[k + 1]
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    bounds = [*starts[first[:-1]].tolist(), len(xy)]  # each set's points
    s, offset = [], []
    for k in range(len(sets)):
        s_set = np.concatenate([[0.0], np.cumsum(seg[bounds[k] : bounds[k + 1] - 1])])
        s.append(s_set)
        offset.append((s_set[-1] + 1.0) * np.arange(first[k + 1] - first[k]))  # each lane beyond every earlier one
    s, offset = np.concatenate(s), np.concatenate(offset)
    base, length = s[starts], s[starts + counts - 1] - s[starts]
    key = s + offset[lane]
    at = (base + offset)[:, None] + length[:, None] * _unit_steps(samples)[None, :]
    out = []
    for k in range(len(sets)):
        lanes_k, pts_k = slice(first[k], first[k + 1]), slice(bounds[k], bounds[k + 1])
        out.append(tuple(np.interp(at[lanes_k], key[pts_k], xy[pts_k, c]) for c in (0, 1)))
    return out


def chamfer_distance(a, b, samples: int = CHAMFER_RULE["samples"]) -> float:
    """Chamfer distance of two polylines (``CHAMFER_RULE``), metres."""
    pa, pb = _along(a, samples), _along(b, samples)
    d = np.hypot(pa[:, None, 0] - pb[None, :, 0], pa[:, None, 1] - pb[None, :, 1])
    return float((d.min(1).mean() + d.min(0).mean()) / 2)


_BOUND_MARGIN_M = 1e-3  # float32 rounding is relative to the distances: under 1e-6 m at 1.5 m


def _chamfer_matrix(gt_lanes: Sequence, pred_lanes: Sequence, samples: int, beyond: float) -> np.ndarray:
    """(pred, gt) Chamfer distances; inf for a pair whose Chamfer distance is surely beyond ``beyond``: their bounding
    boxes lie more than ``beyond`` apart (every point pair is farther), or the mean distance of each lane's points to
    the other's box is (such a pair is no true positive at any threshold up to ``beyond``)."""
    out = np.full((len(pred_lanes), len(gt_lanes)), np.inf)
    if not len(gt_lanes) or not len(pred_lanes):
        return out
    # (2, lanes, samples): x and y planes (numpy reduces a trailing axis of 2 slowly), float32 (half the traffic)
    g, p = (np.array(xy, dtype=np.float32) for xy in _along_sets([gt_lanes, pred_lanes], samples))
    g_lo, g_hi, p_lo, p_hi = g.min(2), g.max(2), p.min(2), p.max(2)  # (2, lanes): the boxes
    gap = np.maximum(0.0, np.maximum(g_lo[:, None, :] - p_hi[:, :, None], p_lo[:, :, None] - g_hi[:, None, :]))
    i, j = np.divmod(np.flatnonzero(np.hypot(gap[0], gap[1]) <= beyond), len(gt_lanes))  # (pred, gt) pairs
    if not len(i):
        return out
    pi, gj = p[:, i], g[:, j]  # (2, pairs, samples)
    # a point's distance to the other lane's box is at most its distance to the nearest point of that lane: the mean
    # of both ways bounds the Chamfer distance from below; pairs bounded beyond ``beyond`` (with a margin far above
    # float32 rounding) are no true positive at any threshold up to it, and are left out
    bound = (_to_box(pi, g_lo[:, j], g_hi[:, j]) + _to_box(gj, p_lo[:, i], p_hi[:, i])) / 2
    near = np.flatnonzero(bound <= beyond + _BOUND_MARGIN_M)
    if len(near):
        pi, gj = pi[:, near], gj[:, near]
        dx = pi[0][:, :, None] - gj[0][:, None, :]
        dy = pi[1][:, :, None] - gj[1][:, None, :]
        dx *= dx
        dy *= dy
        dx += dy  # (pairs, samples a, samples b): squared distances
        out[i[near], j[near]] = (
            np.sqrt(dx.min(2)).mean(1, dtype=np.float64) + np.sqrt(dx.min(1)).mean(1, dtype=np.float64)
        ) / 2
    return out


def _to_box(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(pairs,) the mean distance of each pair's points ((2, pairs, samples): x and y) to its box ((2, pairs) lo and
    hi)."""
    d = np.maximum(lo[:, :, None] - points, points - hi[:, :, None])
    np.maximum(d, 0.0, out=d)
    return np.hypot(d[0], d[1]).mean(1)


def _chamfer_tp(cd: np.ndarray, scores: np.ndarray, thresholds: Sequence[float]) -> np.ndarray:
    """(thresholds, pred) bool: true positives of one frame, predictions in score order (highest first)."""
    order = np.argsort(-scores, kind="stable")
    tp = np.zeros((len(thresholds), len(scores)), bool)
    if not cd.shape[1]:
        return tp
    nearest, best = cd.argmin(1).tolist(), cd.min(1).tolist()  # an all-inf row: best inf, never a true positive
    for t, thr in enumerate(thresholds):
        taken = set()
        for i in order.tolist():
            if best[i] <= thr and nearest[i] not in taken:
                taken.add(nearest[i])
                tp[t, i] = True
    return tp


def average_precision(recall: np.ndarray, precision: np.ndarray) -> float:
    """All-point AP (VOC): the area under the precision envelope of (recall, precision) points in any order."""
    order = np.argsort(recall, kind="stable")
    r = np.concatenate([[0.0], np.asarray(recall, np.float64)[order], [1.0]])
    p = np.concatenate([[0.0], np.asarray(precision, np.float64)[order], [0.0]])
    p = np.maximum.accumulate(p[::-1])[::-1]  # envelope: the best precision at this recall or beyond
    return float(np.sum((r[1:] - r[:-1]) * p[1:]))


# ---------------------------------------------------------------- frames and groups
@dataclass
class FrameLanes:
    """One frame's lane figures: ``counts`` (LANE_RULE, all predictions), ``sweep`` ((thresholds, 3) found, right,
    predictions kept; None without scores), Chamfer ``scores`` (n_pred,) and ``tp`` ((thresholds, n_pred)) with
    ``gt`` truth lanes."""

    counts: dict
    sweep: np.ndarray | None
    scores: np.ndarray
    tp: np.ndarray
    gt: int


def score_frame_lanes(
    gt_lanes: Sequence, pred_lanes: Sequence, station_m: float = LANE_RULE["station_m"]
) -> FrameLanes:
    """All three rules on one frame (``gt_lanes`` / ``pred_lanes``: objects with ``id``, ``points``, ``score``)."""
    stations = _stations(station_m)
    gt, pred = _sample_both(gt_lanes, pred_lanes, stations)
    pairs = _pairs(gt, pred, stations, LANE_RULE)
    counts = _match(pairs, gt, pred, np.arange(len(pred.ids)), LANE_RULE)
    sweep = None
    if all(lane.score is not None for lane in pred_lanes):  # every prediction scored (none: an empty frame)
        thresholds = np.asarray(SWEEP_RULE["thresholds"])
        kept = (pred.scores[None, :] >= thresholds[:, None]).sum(1)
        rows = {}  # thresholds keeping as many lanes keep the same lanes (the kept sets are nested): the same counts
        for t, k in zip(thresholds, kept.tolist(), strict=True):
            if k not in rows:
                c = _match(pairs, gt, pred, np.flatnonzero(pred.scores >= t), LANE_RULE, lateral=False)
                rows[k] = (c["found"], c["right"], c["pred"])
        sweep = np.asarray([rows[k] for k in kept.tolist()], np.int64).reshape(len(thresholds), 3)
    cham_scores = np.asarray([1.0 if lane.score is None else lane.score for lane in pred_lanes], np.float64)
    cd = _chamfer_matrix(gt_lanes, pred_lanes, CHAMFER_RULE["samples"], max(CHAMFER_RULE["thresholds_m"]))
    tp = _chamfer_tp(cd, cham_scores, CHAMFER_RULE["thresholds_m"])
    return FrameLanes(counts, sweep, cham_scores, tp, len(gt_lanes))


def _ratio(a: float, b: float) -> float:
    return a / b if b else 0.0


def _chamfer_ap(frames: Sequence[FrameLanes]) -> list[float]:
    n = len(CHAMFER_RULE["thresholds_m"])
    gts = sum(f.gt for f in frames)
    scores = np.concatenate([f.scores for f in frames]) if frames else np.zeros(0)
    if not gts or not len(scores):
        return [0.0] * n
    tp = np.concatenate([f.tp for f in frames], axis=1)[:, np.argsort(-scores, kind="stable")]  # (thresholds, pred)
    ctp, cfp = np.cumsum(tp, axis=1), np.cumsum(~tp, axis=1)
    return [average_precision(ctp[t] / gts, ctp[t] / np.maximum(ctp[t] + cfp[t], 1)) for t in range(n)]


def _sweep(frames: Sequence[FrameLanes], curve: bool = True) -> dict | None:
    """The score sweep of a group (percent): AP, best F1 and its threshold, and with ``curve`` the PR curve."""
    if not frames or any(f.sweep is None for f in frames):
        return None
    total = np.sum([f.sweep for f in frames], axis=0)
    gts = sum(f.counts["gt"] for f in frames)
    recall = total[:, 0] / gts if gts else np.zeros(len(total))
    precision = np.where(total[:, 2] > 0, total[:, 1] / np.maximum(total[:, 2], 1), 0.0)
    f1 = np.where(precision + recall > 0, 2 * precision * recall / np.maximum(precision + recall, 1e-12), 0.0)
    best = int(np.argmax(f1))
    out = {
        "ap": round(100 * average_precision(recall, precision), 3),
        "best_f1": round(100 * float(f1[best]), 3),
        "best_threshold": SWEEP_RULE["thresholds"][best],
    }
    if curve:
        out = {
            "thresholds": list(SWEEP_RULE["thresholds"]),
            "precision": np.round(100 * precision, 3).tolist(),
            "recall": np.round(100 * recall, 3).tolist(),
            "f1": np.round(100 * f1, 3).tolist(),
            **out,
        }
    return out


_COUNTS = ("gt", "pred", "found", "right", "matched", "same_id", "near_sum", "near_pairs", "far_sum", "far_pairs")


def _group(frames: Sequence[FrameLanes]) -> dict:
    columns = zip(*[[f.counts[k] for k in _COUNTS] for f in frames], strict=True) if frames else [()] * len(_COUNTS)
    s = {k: sum(v) for k, v in zip(_COUNTS, columns, strict=True)}  # sum(), frame by frame, as ever
    recall, precision = _ratio(s["found"], s["gt"]), _ratio(s["right"], s["pred"])
    f1 = _ratio(2 * precision * recall, precision + recall)
    ap = _chamfer_ap(frames)
    out = {
        "f1": 100 * f1,
        "precision": 100 * precision,
        "recall": 100 * recall,
        "lateral_near_m": _ratio(s["near_sum"], s["near_pairs"]) if s["near_pairs"] else None,
        "lateral_far_m": _ratio(s["far_sum"], s["far_pairs"]) if s["far_pairs"] else None,
        "id_accuracy": 100 * _ratio(s["same_id"], s["matched"]) if s["matched"] else None,
        "chamfer_ap": 100 * float(np.mean(ap)),
        **{f"chamfer_ap_{t}m": 100 * v for t, v in zip(CHAMFER_RULE["thresholds_m"], ap, strict=True)},
        "gt_lanes": s["gt"],
        "pred_lanes": s["pred"],
        "matched": s["matched"],
    }
    sweep = _sweep(frames, curve=False)
    if sweep is not None:
        out["ap"], out["best_f1"], out["best_threshold"] = sweep["ap"], sweep["best_f1"], sweep["best_threshold"]
    return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in out.items()}


def aggregate_lanes(
    per_frame: dict[str, FrameLanes],
    frame_conditions: dict[str, tuple[str, ...]],
    station_m: float = LANE_RULE["station_m"],
) -> dict:
    """The "lanes" section of a result: {"rules", "frames", "total", "conditions": {group: ...}, "sweep"}; figures
    in percent (lateral errors in metres; None where no pair / no match defines them)."""
    members: dict[str, list[FrameLanes]] = {}
    for ts, conds in frame_conditions.items():
        if ts in per_frame:
            for g in C.condition_groups(conds):
                members.setdefault(g, []).append(per_frame[ts])
    frames = list(per_frame.values())
    out = {
        "rules": lane_rules(station_m),
        "frames": len(frames),
        "total": _group(frames),
        "conditions": {g: _group(members[g]) for g in C.CONDITION_GROUPS if g in members},
    }
    sweep = _sweep(frames)
    if sweep is not None:
        out["sweep"] = sweep
    return out
