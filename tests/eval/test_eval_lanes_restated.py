"""The lane figures' fast paths give the numbers of a straightforward restatement, bit for bit: grids to polylines,
a prediction's lane scores, resampling every lane at once, the pruned float32 Chamfer matrix, the matching and the
sweep, the Chamfer true positives and AP of a group (klane.eval.lanes, klane.io.lanes, klane.geometry.labels)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from klane import constants as C
from klane.eval import lanes as L
from klane.geometry.labels import grid_to_polylines
from klane.io.lanes import Lane, prediction_lanes
from klane.io.prediction import lane_ids


def _random_grid(rng) -> np.ndarray:
    grid = np.full((144, 144), 255, np.uint8)
    n = int(rng.integers(0, 400))
    grid[rng.integers(0, 144, n), rng.integers(0, 144, n)] = rng.choice([0, 1, 2, 3, 4, 5, 6, 9, 200], n)
    for k in rng.choice(6, int(rng.integers(0, 4)), replace=False):  # a lane or two along the rows
        rows = np.arange(int(rng.integers(0, 100)), 144)
        grid[rows, np.clip(20 * k + 10 + (rows // int(rng.integers(5, 40))), 0, 143)] = k
    return grid


def _polylines_restated(grid) -> dict:
    """One point per row holding lane k: the centre of its cells' mean column, rows from near (143) to far."""
    out = {}
    for k in range(C.NUM_LANES):
        pts = []
        for row in range(143, -1, -1):
            cols = np.flatnonzero(grid[row] == k).tolist()
            if cols:
                col = sum(cols) / len(cols)
                pts.append((C.CELL_X_M * (C.GRID_ROWS - (row + 0.5)), C.CELL_Y_M * (C.GRID_COLS / 2 - (col + 0.5))))
        if pts:
            out[k] = np.asarray(pts, np.float64)
    return out


def test_grid_to_polylines_is_the_row_by_row_rule(rng):
    for i in range(12):
        grid = _random_grid(rng)
        label = np.concatenate([grid, rng.integers(0, 256, (144, 6), dtype=np.uint8)], axis=1) if i % 2 else grid
        got, want = grid_to_polylines(label), _polylines_restated(grid)
        assert list(got) == list(want)  # lane ids ascending
        for k in want:
            assert got[k].dtype == np.float64 and got[k].tobytes() == want[k].tobytes(), k
    assert grid_to_polylines(np.full((144, 144), 255, np.uint8)) == {}


def test_a_predictions_lane_score_is_the_mean_conf_over_its_cells(rng):
    for i in range(20):
        conf = (rng.random((144, 144)) ** rng.uniform(0.3, 4)).astype(np.float32 if i % 3 else np.float64)
        cls = rng.integers(0, 6 if i % 2 else 8, (144, 144)).astype(np.uint8)
        cls[rng.random((144, 144)) < 0.3] = 255
        ids = lane_ids(conf, cls)
        want = {
            k: (xy, float(np.asarray(conf, np.float64)[ids == k].mean())) for k, xy in grid_to_polylines(ids).items()
        }
        got = prediction_lanes({"conf": conf, "cls": cls})
        assert [lane.id for lane in got] == sorted(want)
        for lane in got:
            assert lane.points.tobytes() == want[lane.id][0].tobytes() and lane.score == want[lane.id][1]


def _random_lane(rng) -> Lane:
    kind, n = int(rng.integers(0, 5)), int(rng.integers(1, 30))
    if kind == 0:  # a grid's lane: cell centres, x ascending
        rows = np.sort(rng.choice(144, n, replace=False))[::-1]
        x, y = 0.32 * (144 - (rows + 0.5)), rng.uniform(-11, 11) + np.cumsum(rng.normal(0, 0.1, n))
    elif kind == 1:  # points on the stations, repeated x, a lane out of range
        x, y = rng.integers(-2, 50, n).astype(float), rng.integers(-13, 13, n) * rng.choice([1.0, 0.5])
    elif kind == 2:  # unordered
        x, y = rng.uniform(-5, 50, n), rng.uniform(-14, 14, n)
    elif kind == 3:
        x, y = np.sort(rng.uniform(-5, 50, n)), rng.uniform(-3, 3) + np.cumsum(rng.normal(0, 0.5, n))
    else:  # several points at each x, shuffled: their mean y
        x = rng.permutation(np.repeat(rng.uniform(0, 46, max(1, n // 3)), 3))
        y = rng.normal(0, 5, len(x))
    score = None if rng.random() < 0.3 else float(rng.random())
    return Lane(int(rng.integers(0, 6)), np.stack([x, y], axis=1), score)


@pytest.mark.parametrize("station_m", [1.0, 0.5, 0.37])
def test_resampling_every_lane_at_once_is_resample_lane(rng, station_m):
    stations = L._stations(station_m)
    for _ in range(40):
        gt = [_random_lane(rng) for _ in range(int(rng.integers(0, 6)))]
        pred = [_random_lane(rng) for _ in range(int(rng.integers(0, 6)))]
        for sampled, lanes in zip(L._sample_both(gt, pred, stations), (gt, pred), strict=True):
            want = [(i, r) for i, lane in enumerate(lanes) if (r := L.resample_lane(lane.points, stations))]
            assert sampled.index.tolist() == [i for i, _ in want]
            assert sampled.ids.tolist() == [lanes[i].id for i, _ in want]
            for row, (i, (y, seen)) in enumerate(want):
                assert sampled.y[row].tobytes() == y.tobytes() and np.array_equal(sampled.seen[row], seen)
            scores = [np.nan if lanes[i].score is None else lanes[i].score for i, _ in want]
            assert np.array_equal(sampled.scores, np.asarray(scores, np.float64), equal_nan=True)


def test_chamfer_samples_of_two_sets_at_once_are_those_of_each_set(rng):
    for _ in range(30):
        a = [_random_lane(rng) for _ in range(int(rng.integers(1, 6)))]
        b = [_random_lane(rng) for _ in range(int(rng.integers(1, 6)))]
        for (x, y), lanes in zip(L._along_sets([a, b], 100), (a, b), strict=True):
            want = L._along_many(lanes, 100)
            assert x.tobytes() == np.ascontiguousarray(want[..., 0]).tobytes()
            assert y.tobytes() == np.ascontiguousarray(want[..., 1]).tobytes()


def _chamfer_restated(gt, pred) -> np.ndarray:
    """(pred, gt) float32 Chamfer distances of every pair, no pair left out."""
    g, p = L._along_many(gt, 100).astype(np.float32), L._along_many(pred, 100).astype(np.float32)
    out = np.zeros((len(pred), len(gt)))
    for i in range(len(pred)):
        for j in range(len(gt)):
            dx = p[i, :, 0][:, None] - g[j, :, 0][None, :]
            dy = p[i, :, 1][:, None] - g[j, :, 1][None, :]
            d2 = dx * dx + dy * dy
            out[i, j] = (np.sqrt(d2.min(1)).mean(dtype=np.float64) + np.sqrt(d2.min(0)).mean(dtype=np.float64)) / 2
    return out


def test_the_pruned_chamfer_matrix_is_the_brute_force_where_it_counts(rng):
    left_out = 0
    for _ in range(25):
        gt = [_random_lane(rng) for _ in range(int(rng.integers(1, 5)))]
        pred = [Lane(lane.id, lane.points + rng.normal(0, 0.7, 2), lane.score) for lane in gt]
        pred += [_random_lane(rng) for _ in range(int(rng.integers(0, 3)))]
        got, want = L._chamfer_matrix(gt, pred, 100, 1.5), _chamfer_restated(gt, pred)
        kept = np.isfinite(got)
        assert got[kept].tobytes() == want[kept].tobytes()  # the same float32 arithmetic, bit for bit
        assert np.all(want[~kept] > 1.5)  # left out: beyond every threshold
        left_out += np.count_nonzero(~kept & (want < 3.0))  # some by the box bound, not only far apart
        scores = np.asarray([1.0 if lane.score is None else lane.score for lane in pred])
        assert np.array_equal(L._chamfer_tp(got, scores, [0.5, 1.0, 1.5]), _tp_restated(want, scores, [0.5, 1.0, 1.5]))
    assert left_out


def _tp_restated(cd, scores, thresholds):
    tp = np.zeros((len(thresholds), len(scores)), bool)
    if not cd.shape[1]:
        return tp
    for t, thr in enumerate(thresholds):
        taken = np.zeros(cd.shape[1], bool)
        for i in np.argsort(-scores, kind="stable"):
            j = int(np.argmin(cd[i]))
            if cd[i, j] <= thr and not taken[j]:
                taken[j] = tp[t, i] = True
    return tp


def test_chamfer_true_positives_with_ties_and_lanes_near_nothing(rng):
    for _ in range(60):
        cd = rng.choice([0.2, 0.7, 1.2, 1.5, 2.0, np.inf], (int(rng.integers(1, 6)), int(rng.integers(1, 5))))
        scores = rng.choice([0.3, 0.6, 0.9], len(cd))
        assert np.array_equal(L._chamfer_tp(cd, scores, [0.5, 1.0, 1.5]), _tp_restated(cd, scores, [0.5, 1.0, 1.5]))


def _match_restated(gt_lanes, pred_lanes, keep=None) -> dict:
    """LANE_RULE's counts by a loop over the assignment's pairs, station arrays recomputed pair by pair."""
    stations = L._stations(1.0)
    g = [(lane, r) for lane in gt_lanes if (r := L.resample_lane(lane.points, stations))]
    p = [(lane, r) for lane in pred_lanes if (r := L.resample_lane(lane.points, stations))]
    if keep is not None:
        p = [p[i] for i in keep]
    out = dict.fromkeys(("found", "right", "matched", "same_id", "near_pairs", "far_pairs"), 0)
    out.update(gt=len(g), pred=len(p), near_sum=0.0, far_sum=0.0)
    if not g or not p:
        return out
    cost = np.zeros((len(g), len(p)))
    for a, (_, (ya, sa)) in enumerate(g):
        for b, (_, (yb, sb)) in enumerate(p):
            dy = np.abs(ya - yb)
            cost[a, b] = (np.where(sa & sb, np.minimum(dy, 1.5), 0.0) + np.where(sa ^ sb, 1.5, 0.0)).sum()
    for a, b in zip(*linear_sum_assignment(cost), strict=True):
        (lg, (ya, sa)), (lp, (yb, sb)) = g[a], p[b]
        dy, both = np.abs(ya - yb), sa & sb
        hits = int(np.count_nonzero(both & (dy < 1.5)))
        if not hits:
            continue
        out["matched"] += 1
        out["found"] += hits >= 0.75 * int(sa.sum())
        out["right"] += hits >= 0.75 * int(sb.sum())
        out["same_id"] += lg.id == lp.id
        for part, mask in (("near", both & (stations < 20.0)), ("far", both & (stations >= 20.0))):
            if mask.any():
                out[f"{part}_sum"] += np.where(mask, dy, 0.0).sum() / int(mask.sum())
                out[f"{part}_pairs"] += 1
    return out


def test_matching_and_the_sweep_are_a_loop_over_the_assignment(rng):
    for _ in range(20):
        gt = [_random_lane(rng) for _ in range(int(rng.integers(0, 5)))]
        pred = [
            Lane(lane.id if rng.random() < 0.7 else 5, lane.points + [0, rng.normal(0, 1.0)], rng.random())
            for lane in gt
        ]
        pred += [Lane(lane.id, lane.points, rng.choice([0.2, 0.5])) for lane in (_random_lane(rng) for _ in range(2))]
        assert L.match_lanes(gt, pred) == _match_restated(gt, pred)
        frame = L.score_frame_lanes(gt, pred)
        assert frame.counts == _match_restated(gt, pred)
        sampled = L._sample_both(gt, pred, L._stations(1.0))[1]
        for t, row in zip(L.SWEEP_RULE["thresholds"], frame.sweep.tolist(), strict=True):
            c = _match_restated(gt, pred, keep=np.flatnonzero(sampled.scores >= t))
            assert row == [c["found"], c["right"], c["pred"]], t


def test_a_groups_chamfer_ap_is_per_threshold_over_the_pooled_frames(rng):
    frames = []
    for _ in range(12):
        gt = [_random_lane(rng) for _ in range(int(rng.integers(0, 4)))]
        pred = [Lane(lane.id, lane.points + rng.normal(0, 0.6, 2), lane.score) for lane in gt if rng.random() < 0.8]
        frames.append(L.score_frame_lanes(gt, pred + [_random_lane(rng) for _ in range(int(rng.integers(0, 2)))]))
    for group in (frames, frames[:1], frames[3:7], []):
        want = []
        gts, scores = sum(f.gt for f in group), np.concatenate([f.scores for f in group] or [np.zeros(0)])
        for t in range(3):
            tp = np.concatenate([f.tp[t] for f in group] or [np.zeros(0, bool)])[np.argsort(-scores, kind="stable")]
            ctp, cfp = np.cumsum(tp), np.cumsum(~tp)
            want.append(L.average_precision(ctp / gts, ctp / np.maximum(ctp + cfp, 1)) if gts and len(tp) else 0.0)
        assert L._chamfer_ap(group) == want
