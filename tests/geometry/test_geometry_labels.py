"""klane.labels: grid geometry, existence columns, validation and the K-Lane rasterisation rule."""

from __future__ import annotations

import numpy as np
import pytest

from klane import constants as C
from klane import labels as L


def test_cell_geometry_round_trip():
    assert L.cell_center_xy(0, 0) == pytest.approx((0.32 * 143.5, 0.16 * 71.5))
    assert L.cell_center_xy(143, 143) == pytest.approx((0.16, -0.16 * 71.5))
    rows, cols = np.meshgrid(np.arange(144), np.arange(144), indexing="ij")
    x, y = L.cell_center_xy(rows, cols)
    r2, c2 = L.xy_to_cell(x, y)
    np.testing.assert_array_equal(r2, rows)
    np.testing.assert_array_equal(c2, cols)
    assert L.xy_to_cell(-0.1, 11.6) == (144, -1)  # outside the grid is allowed


def test_image_pixel_geometry():
    assert L.xy_to_image_pixel(46.07, 11.51) == (0, 0)
    assert L.xy_to_image_pixel(0.01, -11.51) == (1151, 575)
    assert L.xy_to_image_pixel(10.01, 0.0) == (901, 288)  # (46.08 - 10.01) / 0.04 = 901.75, 11.52 / 0.04 = 288


def test_orientation_flips():
    a = np.arange(2 * 3 * 4).reshape(2, 3, 4)
    assert L.proj_to_label(a)[1, 0, 0] == a[1, 2, 3]
    np.testing.assert_array_equal(L.label_to_proj(L.proj_to_label(a)), a)


def test_label_from_grid_existence_and_helpers():
    grid = np.full((144, 144), 255, np.uint8)
    grid[5, 10] = 2
    grid[5, 20] = 3
    grid[6, 11] = 2
    label = L.label_from_grid(grid)
    assert label.shape == (144, 150) and label.dtype == np.uint8
    assert label[5, 144:].tolist() == [0, 1, 255, 255, 4, 5]
    assert label[6, 144:].tolist() == [0, 1, 255, 3, 4, 5]
    assert label[0, 144:].tolist() == [0, 1, 2, 3, 4, 5]
    np.testing.assert_array_equal(L.grid_of(label), grid)
    assert L.conf_of(label).sum() == 3 and L.conf_of(label)[5, 10] == 1
    assert L.validate_label(label) == []
    with pytest.raises(ValueError, match="ids"):
        L.label_from_grid(np.full((144, 144), 7, np.uint8))


def test_validate_label_finds_problems():
    label = L.label_from_grid(np.full((144, 144), 255, np.uint8))
    assert L.validate_label(label) == []
    bad = label.copy()
    bad[3, 4] = 9
    assert any("hold values [9]" in p for p in L.validate_label(bad))
    bad = label.copy()
    bad[3, 4] = 1  # lane 1 present but existence says absent
    assert any("existence column 145" in p for p in L.validate_label(bad))
    bad = L.label_from_grid(np.full((144, 144), 255, np.uint8))
    bad[7, 3] = bad[7, 9] = 0
    bad[7, 144] = 255
    assert any("more than one cell" in p for p in L.validate_label(bad))
    assert L.validate_label(np.zeros((144, 144), np.uint8)) == ["shape (144, 144), expected (144, 150)"]
    assert any("dtype" in p for p in L.validate_label(label.astype(np.int64)))


def test_straight_line_at_y0_lands_in_col_72():
    # y = 0: pixel col floor(11.52 / 0.04) = 288 -> grid col 288 // 4 = 72 in every row.
    label = L.rasterize_polylines({2: np.array([[0.0, 0.0], [46.08, 0.0]])})
    grid = L.grid_of(label)
    assert np.flatnonzero(grid == 2).size == 144
    assert (np.argwhere(grid == 2)[:, 1] == 72).all()
    assert (label[:, 144 + 2] == 255).all() and (label[:, 144 + 3] == 3).all()
    assert L.validate_label(label) == []


def test_line_just_right_of_centre_lands_in_col_72_left_in_71():
    # y = -0.01 -> pixel col floor(11.53 / 0.04) = 288 -> cell 72; y = +0.01 -> 287 -> cell 71.
    g = L.grid_of(
        L.rasterize_polylines({0: np.array([[1.0, -0.01], [40.0, -0.01]]), 1: np.array([[1, 0.01], [40, 0.01]])})
    )
    assert set(np.argwhere(g == 0)[:, 1]) == {72}
    assert set(np.argwhere(g == 1)[:, 1]) == {71}


def test_diagonal_argmax_first_on_ties():
    # A line crossing one grid row: 8 pixel rows; from pixel col 2 (cell 0) to pixel col 9 (cell 2), 45 degrees.
    # Pixels per cell: cell 0 -> cols 2,3 (2), cell 1 -> 4..7 (4), cell 2 -> 8,9 (2): argmax cell 1.
    x0 = 46.08 - 0.04 * (8 * 10 + 0.5)  # pixel row 80 (grid row 10)
    y0 = 11.52 - 0.04 * 2.5  # pixel col 2
    x1, y1 = x0 - 0.04 * 7, y0 - 0.04 * 7  # pixel row 87, col 9
    g = L.grid_of(L.rasterize_polylines({4: np.array([[x0, y0], [x1, y1]])}))
    assert np.argwhere(g == 4).tolist() == [[10, 1]]
    # Tie: cols 2..9 in one pixel row... a horizontal segment at pixel cols 2..5 -> cell 0: 2, cell 1: 2 -> first.
    x2 = x0
    g = L.grid_of(L.rasterize_polylines({5: np.array([[x2, 11.52 - 0.04 * 2.5], [x2, 11.52 - 0.04 * 5.5]])}))
    assert np.argwhere(g == 5).tolist() == [[10, 0]]


def test_rasterize_gapless_and_clipped():
    # A steep line is 8-connected: every pixel row between its ends holds a pixel, so every grid row has its cell.
    px = L.polyline_pixels(np.array([[-5.0, 3.0], [60.0, -2.0]]))
    assert px[:, 0].min() == 0 and px[:, 0].max() == 1151
    assert len(np.unique(px[:, 0])) == 1152
    assert (px[:, 1] >= 0).all() and (px[:, 1] < 576).all()
    g = L.grid_of(L.rasterize_polylines({3: np.array([[-5.0, 3.0], [60.0, -2.0]])}))
    assert (np.sum(g == 3, axis=1) == 1).all()
    # Entirely outside the ROI: absent everywhere.
    out = L.rasterize_polylines({1: np.array([[50.0, 0.0], [60.0, 0.0]])})
    assert (L.grid_of(out) == 255).all() and L.validate_label(out) == []
    with pytest.raises(ValueError, match="lane id"):
        L.rasterize_polylines({6: np.array([[1.0, 0.0], [2.0, 0.0]])})


def test_render_label_image_and_round_trip_to_polylines():
    lines = {2: np.array([[0.5, 1.8], [45.0, 1.6]]), 3: np.array([[0.5, -1.7], [20.0, -1.9], [45.0, -2.5]])}
    img = L.render_label_image(lines)
    assert img.shape == (1152, 576, 3) and img.dtype == np.uint8
    yellow = np.all(img == C.LANE_COLOURS[2], axis=2)
    assert len(np.unique(np.argwhere(yellow)[:, 0])) == yellow.sum()  # 1 px wide (near-vertical line)
    label = L.rasterize_polylines(lines)
    back = L.label_to_polylines(label)
    assert sorted(back) == [2, 3]
    assert np.all(np.diff(back[3][:, 0]) > 0)
    assert L.grid_of(L.rasterize_polylines(back)).tolist() == L.grid_of(label).tolist()


def test_single_vertex_and_argmax_against_a_loop(rng):
    # One vertex: one pixel -> one cell. (46.08 - 5) / 0.32 = 128.375, (11.52 - 1) / 0.16 = 65.75.
    g = L.grid_of(L.rasterize_polylines({1: np.array([[5.0, 1.0]])}))
    assert np.argwhere(g == 1).tolist() == [[128, 65]]
    # A wiggly line: the vectorised per-row argmax equals a plain loop over its pixels.
    x = np.linspace(-2, 48, 60)
    line = np.stack([x, 3 * np.sin(x / 4) + rng.normal(0, 0.3, len(x))], axis=1)
    px = L.polyline_pixels(line)
    expected = np.full((144, 144), 255, np.uint8)
    for row in range(144):
        counts = [0] * 144
        for r, c in px.tolist():
            if r // 8 == row:
                counts[c // 4] += 1
        if max(counts):
            expected[row, counts.index(max(counts))] = 0
    np.testing.assert_array_equal(L.grid_of(L.rasterize_polylines({0: line})), expected)
    # Consecutive pixels are 8-neighbours: no gaps in the drawn line.
    walk = L.polyline_pixels(np.array([[1.0, -10.0], [45.0, 10.0]]))
    order = walk[np.lexsort((walk[:, 1], walk[:, 0]))]
    assert np.abs(np.diff(order, axis=0)).max() <= 1


def test_snap_click_is_the_tools_border_rule():
    """mainframe.py: within 8 px of the border a click snaps to the border cell's edge (top band first, then the
    left and right bands above the bottom band, then the bottom band); elsewhere it stays; outside it is refused."""
    cases = {
        (300, 0): (300, 0),
        (300, 7): (300, 0),
        (300, 8): (300, 8),  # top band: row 0
        (3, 500): (0, 500),
        (6, 500): (4, 500),
        (8, 500): (8, 500),  # left: the cell's left edge (cells 4 wide)
        (568, 500): (571, 500),
        (573, 500): (575, 500),
        (567, 500): (567, 500),  # right: the cell's right edge
        (300, 1144): (300, 1151),
        (300, 1143): (300, 1143),  # bottom band: row 1151
        (3, 3): (3, 0),
        (573, 2): (573, 0),  # top corners: only the row snaps (the top band is tested first)
        (3, 1150): (3, 1151),
        (573, 1146): (573, 1151),  # bottom corners: only the row snaps
        (6, 1143): (4, 1143),  # the left band ends just above the bottom band
    }
    cols, rows = np.array(list(cases)).T
    c, r, inside = L.snap_click(cols, rows)
    assert inside.all()
    assert list(zip(c.tolist(), r.tolist())) == list(cases.values())
    _, _, inside = L.snap_click([-1, 576, 10, 10], [10, 10, -1, 1152])
    assert not inside.any()
    c, r, inside = L.snap_click(5, 5)  # scalars
    assert (int(c), int(r), bool(inside)) == (5, 0, True)


def test_vertices_far_away_are_refused_and_outside_ones_clip_as_opencv():
    with pytest.raises(ValueError, match="vertex beyond 1e\\+06 m"):
        L.rasterize_polylines({2: np.array([[1.0, 0.0], [2e6, 0.0]])})
    px = L.polyline_pixels(np.array([[-20.0, 30.0], [80.0, -40.0]]))  # both ends outside the image
    assert len(px) and px.min() >= 0 and px[:, 0].max() < 1152 and px[:, 1].max() < 576
