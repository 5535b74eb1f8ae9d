"""The model's lanes as proposals (klane.app.proposals): synthetic predictions and clouds with a known answer."""

from __future__ import annotations

import numpy as np
import pytest

from klane import constants as C
from klane.app import proposals as P
from klane.geometry import labels as L

ROAD = {2: 1.68, 3: -1.68, 4: -4.88}  # K-Lane ids and where the lines run (m, label cell centres), a straight road


def grid_of(lines: dict[int, tuple[float, float, float]] | dict[int, np.ndarray]) -> np.ndarray:
    """A decoded (144, 144) id grid: id -> (y, x_from, x_to) straight pieces or an (N, 2) polyline."""
    polys = {}
    for k, v in lines.items():
        polys[k] = np.asarray(v, float) if not isinstance(v, tuple) else np.array([[v[1], v[0]], [v[2], v[0]]])
    return L.grid_of(L.rasterize_polylines(polys))


def merge_grids(*grids: np.ndarray) -> np.ndarray:
    out = np.full((C.GRID_ROWS, C.GRID_COLS), C.BACKGROUND, np.uint8)
    for g in grids:
        out = np.where(g != C.BACKGROUND, g, out)
    return out


def cloud(lines: dict, x_to: float = 46.0, seed: int = 0, course=lambda x: 0.0 * x) -> np.ndarray:
    """(N, 4) x, y, z, intensity: dim asphalt from 7 m on (the lidar's blind zone near the car) and bright paint
    dots along each line (y = offset + course(x)), every 0.3 m from 7 m to ``x_to``."""
    rng = np.random.default_rng(seed)
    n = 6000
    ax, ay = rng.uniform(7, 46, n), rng.uniform(-11, 11, n)
    rows = [np.stack([ax, ay, np.full(n, -1.5), rng.uniform(0, 5, n)], 1)]
    for y in lines.values():
        x = np.arange(7.0, x_to, 0.3)
        rows.append(
            np.stack([x, y + course(x) + rng.normal(0, 0.03, x.size), np.full(x.size, -1.5), np.full(x.size, 25.0)], 1)
        )
    return np.concatenate(rows).astype(np.float32)


def y_at(poly: np.ndarray, x: float) -> float:
    return float(np.interp(x, poly[:, 0], poly[:, 1]))


def test_a_lane_in_pieces_becomes_one_line_drawn_to_both_edges():
    ids = merge_grids(grid_of({2: (1.68, 8, 18), 3: (-1.68, 8, 30)}), grid_of({2: (1.68, 22, 34)}))
    out = P.proposal_lanes(None, ids)
    assert sorted(out) == [2, 3]
    lane = out[2]
    assert len(lane) == 2, lane  # one straight line, not two pieces
    assert lane[0, 0] == pytest.approx(0.0) and lane[-1, 0] == pytest.approx(C.ROI_X[1])
    assert np.allclose(lane[:, 1], 1.68, atol=0.05)


def test_a_lane_whose_id_changes_half_way_is_one_lane():
    """The network calls the first half of the ego lane's left line 2 and the rest 1: one line, numbered 2."""
    ids = merge_grids(grid_of({2: (1.68, 8, 20), 3: (-1.68, 8, 35)}), grid_of({1: (1.68, 21, 35)}))
    out = P.proposal_lanes(None, ids)
    assert sorted(out) == [2, 3]
    assert y_at(out[2], 30.0) == pytest.approx(1.68, abs=0.05)


def test_a_stray_speck_and_a_crowding_piece_are_left_out():
    road = grid_of({k: (y, 8, 40) for k, y in ROAD.items()})
    speck = grid_of({5: (-8.0, 20, 22)})  # a blob of a few rows on its own
    crowd = grid_of({1: (-3.44, 12, 24)})  # a 12 m piece 1.4 m beside a line: narrower than any lane
    out = P.proposal_lanes(None, merge_grids(road, speck, crowd))
    assert sorted(out) == [2, 3, 4]
    assert [y_at(out[k], 20.0) for k in (2, 3, 4)] == pytest.approx(list(ROAD.values()), abs=0.05)


def test_lanes_are_numbered_by_the_k_lane_rule_not_as_the_network_did():
    """Ids one too low (0, 1, 2) come out as 2, 3, 4; a missed ego lane's right line leaves id 3 out."""
    off_by_two = grid_of({0: (1.68, 8, 40), 1: (-1.68, 8, 40), 2: (-4.88, 8, 40)})
    assert sorted(P.proposal_lanes(None, off_by_two)) == [2, 3, 4]
    missed = grid_of({2: (1.68, 8, 40), 3: (-4.88, 8, 40), 4: (-8.08, 8, 40)})
    out = P.proposal_lanes(None, missed)
    assert sorted(out) == [2, 4, 5] and y_at(out[4], 20.0) == pytest.approx(-4.88, abs=0.05)


def test_proposals_are_laid_onto_the_paint_under_them():
    """The network's cells lie one cell (0.16 m) right of the painted lines: the proposals lie on the paint."""
    ids = grid_of({k: (y - C.CELL_Y_M, 8, 40) for k, y in ROAD.items()})
    out = P.proposal_lanes(None, ids, cloud(ROAD))
    for k, y in ROAD.items():
        assert y_at(out[k], 20.0) == pytest.approx(y, abs=0.04), k
    unsnapped = P.proposal_lanes(None, ids)  # without the cloud: where the network put them
    assert y_at(unsnapped[2], 20.0) == pytest.approx(1.52, abs=0.04)


def test_a_line_the_network_stops_short_on_follows_the_paint_round_the_bend():
    """The road bends from 20 m on (y grows by 0.004 (x - 20)^2: 2.6 m at the far edge); the network saw the lines
    only to 22 m. The proposals follow the paint of all lines round the bend, within a label cell."""

    def course(x):
        return 0.004 * np.maximum(x - 20.0, 0.0) ** 2

    ids = grid_of({k: (y, 8, 22) for k, y in ROAD.items()})
    out = P.proposal_lanes(None, ids, cloud(ROAD, course=course))
    for k, y in ROAD.items():
        for x in (30.0, 38.0, 44.0):
            assert y_at(out[k], x) == pytest.approx(y + course(x), abs=C.CELL_Y_M), (k, x)
    straight = P.proposal_lanes(None, ids)  # without paint the lines go on straight
    assert y_at(straight[2], 44.0) == pytest.approx(1.68, abs=0.05)


def test_a_few_stray_far_dots_do_not_bend_the_road():
    """Paint seen to 22 m, then two bright dots far out beside one line where a bend would put it: the lines go on
    straight (a bend must lay more paint under the lines than a couple of dots)."""
    ids = grid_of({k: (y, 8, 22) for k, y in ROAD.items()})
    pts = cloud(ROAD, x_to=22.0)
    strays = np.array([[x, ROAD[2] + 0.004 * (x - 20.0) ** 2, -1.5, 25.0] for x in (40.0, 44.0)], np.float32)
    out = P.proposal_lanes(None, ids, np.concatenate([pts, strays]))
    for k, y in ROAD.items():
        assert y_at(out[k], 44.0) == pytest.approx(y, abs=C.CELL_Y_M / 2), k


def test_a_line_with_no_paint_under_it_is_left_out_but_not_the_ego_lanes():
    """A kerb the network took for a lane (no paint under it) is dropped; the ego lane's right line, its paint worn
    away, stays (annotators draw through)."""
    ids = grid_of({2: (1.68, 8, 40), 3: (-1.68, 8, 40), 4: (-4.88, 8, 40), 1: (5.2, 8, 40)})
    painted = {2: 1.68, 4: -4.88}  # no paint on the ego's right line nor on the "lane" at 5.2 m
    out = P.proposal_lanes(None, ids, cloud(painted))
    assert sorted(out) == [2, 3, 4]
    assert y_at(out[3], 20.0) == pytest.approx(-1.68, abs=0.05)


def test_transverse_markings_are_no_paint_under_a_line():
    """Stop lines across the road every 4 m: the bright dots a made-up line (a kerb at 5.2 m, no paint of its own)
    crosses there are not its paint, so it is left out; the painted lines stay."""
    ids = grid_of({1: (5.2, 8, 40), **{k: (y, 8, 40) for k, y in ROAD.items()}})
    yy = np.arange(-7.0, 7.0, 0.05)
    stripes = [
        np.stack([np.full(yy.size, x), yy, np.full(yy.size, -1.5), np.full(yy.size, 30.0)], 1) for x in range(10, 40, 4)
    ]
    out = P.proposal_lanes(None, ids, np.concatenate([cloud(ROAD), *stripes]).astype(np.float32))
    assert sorted(out) == [2, 3, 4]


def test_between_dashes_a_line_moves_with_the_paint():
    """Dashed paint (3 m painted, 6 m gap) one cell left of the network's cells: the line lies on the paint in the
    gaps too, not back on the cells."""
    ids = grid_of({k: (y - C.CELL_Y_M, 8, 40) for k, y in ROAD.items()})
    pts = cloud(ROAD)
    paint = pts[:, 3] > 20
    dashed = pts[~paint | (pts[:, 0] % 9.0 < 3.0)]
    out = P.proposal_lanes(None, ids, dashed)
    for k, y in ROAD.items():
        for x in (16.5, 25.5, 34.5):  # mid-gap
            assert y_at(out[k], x) == pytest.approx(y, abs=0.05), (k, x)


def test_nothing_predicted_proposes_nothing():
    empty = np.full((C.GRID_ROWS, C.GRID_COLS), C.BACKGROUND, np.uint8)
    assert P.proposal_lanes(None, empty) == {}
    assert P.proposal_lanes(None, empty, cloud(ROAD)) == {}


def test_following_a_steep_line_whose_dots_sit_at_the_bins_ends_adds_no_nan():
    """A line at 0.5 m across per metre whose paint in the next metre lies at its two ends only: no dot is within
    NEAREST_M of the dots' median y. That once gave a NaN anchor, and the next step crashed the app's start route
    ("arange: cannot compute length")."""
    from klane.app.proposals import Line, follow_paint

    x = np.arange(0.0, 20.0, 1.0)
    line = Line(x=x.copy(), y=0.5 * x)
    px = np.array([20.05, 20.1, 20.9, 20.95])
    follow_paint(line, np.stack([px, 0.5 * px], axis=1))
    assert np.isfinite(line.x).all() and np.isfinite(line.y).all()
    assert line.hi > 20.0  # the paint was followed, not skipped
    laid = Line(x=x.copy(), y=0.5 * x)  # the same paint inside the line: laying it on the paint
    P.lay_on_paint(laid, np.stack([px - 10.0, 0.5 * (px - 10.0)], axis=1))
    assert np.isfinite(laid.x).all() and np.isfinite(laid.y).all()
