"""Lanes in metres (klane.eval.lanes): hand-built frames with known answers, a metamorphic test, the rule restated
independently on random polylines, Chamfer AP and the score sweep."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from klane.eval.lanes import (
    CHAMFER_RULE,
    LANE_RULE,
    aggregate_lanes,
    average_precision,
    chamfer_distance,
    match_lanes,
    score_frame_lanes,
)
from klane.io.lanes import Lane


def straight(y: float, x0: float = 0.16, x1: float = 45.92, lane_id: int = 2, score=None, n: int = 144) -> Lane:
    x = np.linspace(x0, x1, n)
    return Lane(lane_id, np.stack([x, np.full_like(x, y)], axis=1), score)


def sloped(y0: float, y1: float, lane_id: int, score=None) -> Lane:
    x = np.linspace(0.16, 45.92, 144)
    return Lane(lane_id, np.stack([x, np.linspace(y0, y1, 144)], axis=1), score)


def shifted(lane: Lane, d: float) -> Lane:
    return Lane(lane.id, lane.points + [0.0, d], lane.score)


def one_frame(gt, pred) -> dict:
    return aggregate_lanes({"f": score_frame_lanes(gt, pred)}, {"f": ("daylight",)})["total"]


# ---------------------------------------------------------------- known answers
def test_a_lane_shifted_one_metre_matches_and_two_metres_does_not():
    gt = [straight(1.8)]
    near = one_frame(gt, [shifted(gt[0], 1.0)])
    assert (near["f1"], near["precision"], near["recall"]) == (100.0, 100.0, 100.0)
    assert near["lateral_near_m"] == pytest.approx(1.0) and near["lateral_far_m"] == pytest.approx(1.0)
    far = one_frame(gt, [shifted(gt[0], 2.0)])
    assert (far["f1"], far["precision"], far["recall"]) == (0.0, 0.0, 0.0)
    assert far["matched"] == 0 and far["lateral_near_m"] is None  # no pair matched: no error to report
    edge = one_frame([straight(0.0)], [straight(1.5)])  # "within 1.5 m" is strict, as OpenLane's dist < dist_th
    assert edge["recall"] == 0.0


def test_a_lane_split_in_two_finds_one_half_and_never_the_truth_lane():
    gt = [straight(1.8)]
    halves = [straight(1.8, 0.16, 23.0), straight(1.8, 23.5, 45.92)]
    r = one_frame(gt, halves)
    # One to one: one half matches (all its stations hit: a right prediction), but it covers ~half of the truth
    # lane's stations (< 75 %): the truth lane is not found; the other half is a false positive.
    assert r["pred_lanes"] == 2 and r["matched"] == 1
    assert r["recall"] == 0.0 and r["precision"] == pytest.approx(50.0)


def test_a_missing_lane_and_an_extra_lane():
    gt = [straight(-1.8, lane_id=3), straight(1.8, lane_id=2), straight(5.4, lane_id=1)]
    missing = one_frame(gt, gt[:2])
    assert missing["recall"] == pytest.approx(200 / 3) and missing["precision"] == 100.0
    assert missing["f1"] == pytest.approx(80.0)
    extra = one_frame(gt[:2], gt)
    assert extra["recall"] == 100.0 and extra["precision"] == pytest.approx(200 / 3)


def test_crossing_lanes_are_matched_to_their_own_truth_and_ids():
    gt = [sloped(-3.0, 3.0, 3), sloped(3.0, -3.0, 2)]  # an X: they cross at x = 23 m
    pred = [Lane(2, gt[1].points[::-1].copy(), None), Lane(3, gt[0].points.copy(), None)]  # other order, reversed
    r = one_frame(gt, pred)
    assert (r["f1"], r["id_accuracy"], r["lateral_near_m"], r["lateral_far_m"]) == (100.0, 100.0, 0.0, 0.0)
    swapped = one_frame(gt, [Lane(2, gt[0].points, None), Lane(3, gt[1].points, None)])  # right lines, wrong ids
    assert swapped["f1"] == 100.0 and swapped["id_accuracy"] == 0.0


def test_a_lane_seen_only_beyond_20_m_has_a_far_error_and_no_near_one():
    gt = [straight(-1.8, 25.0, 45.0)]
    r = one_frame(gt, [shifted(gt[0], 0.4)])
    assert r["f1"] == 100.0 and r["lateral_near_m"] is None and r["lateral_far_m"] == pytest.approx(0.4)


def test_frames_without_lanes():
    empty = score_frame_lanes([], [])
    assert empty.counts["gt"] == empty.counts["pred"] == 0
    r = aggregate_lanes({"a": empty}, {"a": ("night",)})
    assert r["total"]["f1"] == 0.0 and r["total"]["id_accuracy"] is None and r["frames"] == 1
    ghost = one_frame([], [straight(1.8)])  # a predicted lane where there is none
    assert ghost["precision"] == 0.0 and ghost["pred_lanes"] == 1
    blind = one_frame([straight(1.8)], [])
    assert blind["recall"] == 0.0 and blind["gt_lanes"] == 1


def test_lanes_outside_the_roi_or_too_short_are_dropped_as_openlane_drops_them():
    stub = Lane(2, np.array([[10.0, 1.0], [10.4, 1.0]]), None)  # one station at most (x = 10 m)
    outside = straight(14.0)  # |y| > 11.52 m
    assert match_lanes([straight(1.8)], [stub, outside])["pred"] == 0


def test_groups_pool_counts_over_their_frames():
    gt = [straight(1.8)]
    frames = {"a": score_frame_lanes(gt, gt), "b": score_frame_lanes(gt, [])}
    r = aggregate_lanes(frames, {"a": ("daylight", "urban"), "b": ("night", "urban")})
    assert r["conditions"]["daylight"]["recall"] == 100.0 and r["conditions"]["night"]["recall"] == 0.0
    assert r["conditions"]["urban"]["recall"] == 50.0 and r["total"]["recall"] == 50.0
    assert "highway" not in r["conditions"]
    assert r["rules"]["openlane_2d"] == LANE_RULE and r["rules"]["chamfer_ap"] == CHAMFER_RULE


def test_station_spacing_is_configurable_and_recorded():
    gt = [straight(1.8, 0.16, 3.2)]  # stations 1, 2, 3 m at 1 m spacing
    assert match_lanes(gt, gt, station_m=1.0)["gt"] == 1
    assert match_lanes(gt, gt, station_m=4.0)["gt"] == 0  # only station 0 m: outside the lane, dropped
    assert aggregate_lanes({}, {}, station_m=0.5)["rules"]["openlane_2d"]["station_m"] == 0.5
    with pytest.raises(ValueError, match="station spacing"):
        match_lanes(gt, gt, station_m=0)


# ---------------------------------------------------------------- metamorphic
@pytest.mark.parametrize("d", [0.0, 0.3, 0.9, 1.4, -0.7])
def test_shifting_every_prediction_by_d_gives_error_d_and_the_same_f1(d, rng):
    gt = [sloped(y, y + rng.uniform(-2, 2), k) for k, y in zip((1, 2, 3, 4), (-6.0, -2.0, 2.0, 6.0), strict=True)]
    pred = [gt[0], gt[1], gt[3], straight(9.0, lane_id=5)]  # one missing, one extra
    base = one_frame(gt, pred)
    moved = one_frame(gt, [shifted(lane, d) for lane in pred])
    assert moved["f1"] == base["f1"] == pytest.approx(100 * 2 * 0.75 * 0.75 / 1.5)
    assert moved["lateral_near_m"] == pytest.approx(abs(d)) and moved["lateral_far_m"] == pytest.approx(abs(d))


# ---------------------------------------------------------------- the rule restated
def _reference(gt_lanes, pred_lanes):
    """LANE_RULE restated station by station with loops and a brute-force min-cost assignment (no scipy): a seen
    station costs min(|dy|, 1.5 m), a station one lane sees 1.5 m; a pair with no station within 1.5 m is no match."""
    stations = [float(s) for s in np.arange(0.0, 46.08, 1.0)]
    g = [(lane.id, s) for lane in gt_lanes if (s := _reference_sample(lane, stations)) is not None]
    p = [(lane.id, s) for lane in pred_lanes if (s := _reference_sample(lane, stations)) is not None]
    found = right = same = 0
    for i, j in _reference_assignment(g, p):
        _, hits = _reference_pair(g[i][1], p[j][1])
        if not hits:
            continue
        found += hits >= 0.75 * sum(v is not None for v in g[i][1])
        right += hits >= 0.75 * sum(v is not None for v in p[j][1])
        same += g[i][0] == p[j][0]
    return {"gt": len(g), "pred": len(p), "found": found, "right": right, "same_id": same}


def _reference_sample(lane, stations):
    """The lane's y at each station (None off its x range or outside the grid), None for under 2 seen stations."""
    pts = sorted((float(x), float(y)) for x, y in lane.points if 0 <= x <= 46.08 and -11.52 <= y <= 11.52)
    if len(pts) < 2:
        return None
    out = []
    for s in stations:
        if not pts[0][0] <= s <= pts[-1][0]:
            out.append(None)
            continue
        for (xa, ya), (xb, yb) in itertools.pairwise(pts):
            if xa <= s <= xb:
                y = ya if xb == xa else ya + (yb - ya) * (s - xa) / (xb - xa)
                break
        out.append(y if -11.52 <= y <= 11.52 else None)
    return out if sum(v is not None for v in out) >= 2 else None


def _reference_pair(a, b):
    """(cost, stations within 1.5 m) of two sampled lanes."""
    cost, hits = 0.0, 0
    for u, v in zip(a, b, strict=True):
        if u is not None and v is not None:
            cost += min(abs(u - v), 1.5)
            hits += abs(u - v) < 1.5
        elif (u is None) != (v is None):
            cost += 1.5
    return cost, hits


def _reference_assignment(g, p):
    """The (gt, pred) index pairs of the min-cost assignment, by trying every one (the first of equal costs)."""
    best, best_cost = [], float("inf")
    small, large = (g, p) if len(g) <= len(p) else (p, g)
    for chosen in itertools.permutations(range(len(large)), len(small)):
        pairs = [(i, j) if small is g else (j, i) for i, j in enumerate(chosen)]
        total = sum(_reference_pair(g[i][1], p[j][1])[0] for i, j in pairs)
        if total < best_cost - 1e-9:
            best, best_cost = pairs, total
    return best


def _random_lane(rng) -> Lane:
    n = int(rng.integers(2, 12))
    x = np.sort(rng.uniform(-3, 50, n))
    y = rng.uniform(-8, 8) + np.cumsum(rng.normal(0, 0.6, n))
    return Lane(int(rng.integers(0, 6)), np.stack([x, y], axis=1), None)


def test_the_rule_restated_independently_on_random_polylines(rng):
    for _ in range(120):
        gt = [_random_lane(rng) for _ in range(int(rng.integers(0, 4)))]
        pred = [shifted(lane, rng.normal(0, 0.8)) for lane in gt if rng.random() < 0.8]
        pred += [_random_lane(rng) for _ in range(int(rng.integers(0, 3)))]
        got = match_lanes(gt, pred)
        assert {k: got[k] for k in ("gt", "pred", "found", "right", "same_id")} == _reference(gt, pred)


# ---------------------------------------------------------------- Chamfer AP
def test_chamfer_distance_is_direction_free_and_known_for_parallel_lines():
    a, b = straight(0.0, 5, 25, n=50), straight(1.0, 5, 25, n=7)
    assert chamfer_distance(a.points, b.points) == pytest.approx(1.0)
    assert chamfer_distance(a.points, b.points[::-1]) == pytest.approx(1.0)
    half = straight(0.0, 5, 15, n=20)  # half of a: from a, the far half is 0..10 m away; from half, 0
    assert 0 < chamfer_distance(a.points, half.points) < chamfer_distance(a.points, straight(0.0, 30, 40).points)


def test_chamfer_ap_per_threshold():
    gt = [straight(1.8), straight(-1.8, lane_id=3)]
    r = one_frame(gt, [shifted(gt[1], 0.2), shifted(gt[0], 0.8)])  # no scores: ranked as given
    assert r["chamfer_ap_0.5m"] == pytest.approx(50.0)  # one of two lanes within 0.5 m, found at precision 1
    other = one_frame(gt, [shifted(gt[0], 0.8), shifted(gt[1], 0.2)])
    assert other["chamfer_ap_0.5m"] == pytest.approx(25.0)  # the false positive ranks first
    assert r["chamfer_ap_1.0m"] == r["chamfer_ap_1.5m"] == pytest.approx(100.0)
    assert r["chamfer_ap"] == pytest.approx(250 / 3)


def test_chamfer_ranks_by_score():
    gt = [straight(1.8)]
    good, bad = shifted(gt[0], 0.1), shifted(gt[0], 0.8)  # within 0.5 m, and not
    first = one_frame(gt, [Lane(2, good.points, 0.9), Lane(2, bad.points, 0.4)])
    second = one_frame(gt, [Lane(2, good.points, 0.4), Lane(2, bad.points, 0.9)])
    assert first["chamfer_ap_0.5m"] == pytest.approx(100.0)  # the true positive ranks first
    assert second["chamfer_ap_0.5m"] == pytest.approx(50.0)  # a false positive first: precision 1/2 at recall 1
    # at 1.0 m both are near enough, but the truth lane is taken once: the second-ranked lane is a false positive
    assert first["chamfer_ap_1.0m"] == second["chamfer_ap_1.0m"] == pytest.approx(100.0)


# ---------------------------------------------------------------- score sweep
def test_average_precision_all_point():
    assert average_precision(np.array([1.0]), np.array([1.0])) == pytest.approx(1.0)
    assert average_precision(np.array([0.5, 1.0]), np.array([1.0, 0.5])) == pytest.approx(0.75)
    assert average_precision(np.array([0.5, 0.5]), np.array([0.2, 0.8])) == pytest.approx(0.4)  # envelope


def test_the_score_sweep_finds_the_threshold_that_drops_the_false_lane():
    gt = [straight(1.8), straight(-1.8, lane_id=3)]
    pred = [Lane(2, gt[0].points, 0.9), Lane(3, gt[1].points, 0.7), straight(6.0, lane_id=1, score=0.3)]
    r = aggregate_lanes({"f": score_frame_lanes(gt, pred)}, {"f": ()})
    sweep = r["sweep"]
    at = dict(zip(sweep["thresholds"], zip(sweep["precision"], sweep["recall"], strict=True), strict=True))
    assert (
        at[0.0] == pytest.approx((200 / 3, 100.0), abs=1e-3)
        and at[0.35] == (100.0, 100.0)
        and at[0.75] == (100.0, 50.0)
    )
    assert at[0.95] == (0.0, 0.0)
    assert sweep["best_f1"] == 100.0 and 0.3 < sweep["best_threshold"] <= 0.7
    assert sweep["ap"] == pytest.approx(100.0) and r["total"]["ap"] == sweep["ap"]


def test_no_sweep_without_scores():
    gt = [straight(1.8)]
    r = aggregate_lanes({"f": score_frame_lanes(gt, gt)}, {"f": ()})
    assert "sweep" not in r and "ap" not in r["total"]


def test_the_chamfer_shortcut_skips_only_pairs_beyond_every_threshold(rng):
    """_chamfer_matrix leaves out pairs whose boxes are far apart: each kept entry equals chamfer_distance, each
    left-out one is truly beyond the largest threshold."""
    from klane.eval.lanes import _chamfer_matrix

    for _ in range(20):
        gt = [_random_lane(rng) for _ in range(4)]
        pred = [shifted(lane, rng.normal(0, 1.0)) for lane in gt] + [_random_lane(rng)]
        cd = _chamfer_matrix(gt, pred, 100, 1.5)
        for i, p in enumerate(pred):
            for j, g in enumerate(gt):
                exact = chamfer_distance(g.points, p.points)
                if np.isfinite(cd[i, j]):
                    assert cd[i, j] == pytest.approx(exact, abs=1e-5)
                else:
                    assert exact > 1.5
