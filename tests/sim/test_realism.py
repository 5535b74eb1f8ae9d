"""K-Lane-Sim's lidar against real K-Lane frames (the realism table of docs/sim.md): each figure measured from a WRITTEN tree.

The tree is a 24-frame ``--preset klane --no-camera`` tree (every sequence of the preset, urban and highway,
day and night), generated once for the module; klane.measure.realism reads it back through klane.io, as it would a
real tree. Each test asserts that the figure sits in the real range of docs/sim.md.
"""

from __future__ import annotations

import numpy as np
import pytest

from klane.measure import realism as RZ

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


@pytest.fixture(scope="module")
def figures(tmp_path_factory):
    from klane.sim import generate

    root = tmp_path_factory.mktemp("realism") / "tree"
    generate(root, 24, 7, "klane", camera=False)
    return RZ.measure_tree(root)


@pytest.mark.slow  # ~11.8 s
def test_asphalt_flat_over_range_at_about_3(figures):
    med = np.asarray(figures.asphalt_median)
    assert np.all((med >= 2.0) & (med <= 4.5)), med
    assert med.max() <= 2.0 * med.min(), med


@pytest.mark.slow  # measures a klane-preset tree
def test_paint_mostly_10_to_30(figures):
    assert 15.0 <= figures.paint_median_10_20 <= 28.0, figures.paint_median_10_20
    assert figures.paint_share_10_30 > 0.6, figures.paint_share_10_30


@pytest.mark.slow  # measures a klane-preset tree
def test_bright_share_near_and_away_from_lines(figures):
    assert 0.08 <= figures.share_bright_near <= 0.30, figures.share_bright_near
    assert 0.01 <= figures.share_bright_away <= 0.06, figures.share_bright_away


@pytest.mark.slow  # measures a klane-preset tree
def test_minority_of_bright_line_points_above_30(figures):
    assert 0.10 <= figures.share_30_of_bright_near <= 0.40, figures.share_30_of_bright_near


@pytest.mark.slow  # measures a klane-preset tree
def test_paint_vs_asphalt_auc_clearly_below_1(figures):
    for name in ("auc_intensity", "auc_reflectivity"):
        vals = np.asarray(getattr(figures, name))
        assert np.all(np.isfinite(vals)), (name, vals)
        # Lines still read brighter than the road (above chance), but far from a perfect separation.
        assert np.all((vals > 0.55) & (vals < 0.9)), (name, vals)


@pytest.mark.slow  # measures a klane-preset tree
def test_first_ground_ring_ahead_8_4_to_8_9_m_with_road_near_minus_1_5(figures):
    p10, med, p90 = figures.first_ring_m
    assert 8.4 <= med <= 8.9, figures.first_ring_m
    assert p10 > 7.9 and p90 < 9.4, figures.first_ring_m
    assert -1.65 <= figures.ground_z_median <= -1.45, figures.ground_z_median


@pytest.mark.slow  # measures a klane-preset tree
def test_rings_zig_zag_per_beam_azimuth_offsets(figures):
    # OS2 offsets +2.07 / +0.66 / -0.71 / -2.08 deg have a spread of about 1.5 deg; perfect arcs have 0.
    assert 1.0 <= figures.beam_phase_spread_deg <= 2.0, figures.beam_phase_spread_deg


# --- the measuring code itself -----------------------------------------------------------------------------
def test_auc_counts_ties_half():
    assert RZ.auc(np.array([2.0, 3.0]), np.array([0.0, 1.0])) == 1.0
    assert RZ.auc(np.array([1.0]), np.array([1.0])) == 0.5
    assert RZ.auc(np.array([0.0]), np.array([1.0, 2.0])) == 0.0


def _plane_frame(paint_i: float, asphalt_i: float, line_y: float = 1.68):
    """A flat ground at z = -1.55 with one straight 16 cm line at y = line_y (a cell centre): a 4 cm point grid."""
    from klane.geometry.labels import rasterize_polylines

    xs, ys = np.meshgrid(np.arange(5.0, 46.0, 0.04), np.arange(-11.0, 11.0, 0.04), indexing="ij")
    pts = np.zeros(xs.size, [("x", "f8"), ("y", "f8"), ("z", "f8"), ("intensity", "f8"), ("reflectivity", "u2")])
    pts["x"], pts["y"], pts["z"] = xs.ravel(), ys.ravel(), -1.55
    on = np.abs(pts["y"] - line_y) < 0.08
    pts["intensity"] = np.where(on, paint_i, asphalt_i)
    pts["reflectivity"] = (pts["intensity"] * 300).astype(np.uint16)
    label = rasterize_polylines({2: np.array([[0.5, line_y], [46.0, line_y]])})
    return pts, label


def test_measures_flag_bright_means_lane():
    """A frame whose paint is uniformly 190 and asphalt 3 fails the real ranges (the old K-Lane-Sim look)."""
    pts, label = _plane_frame(190.0, 3.0)
    f = RZ.measure_frames([(pts, label, 0)])
    assert f.share_30_of_bright_near == 1.0
    assert f.share_bright_away == 0.0
    assert all(v > 0.95 for v in f.auc_intensity)
    assert f.asphalt_median == (3.0, 3.0, 3.0, 3.0)
    assert f.first_ring_m[1] == pytest.approx(5.0)
    assert np.isnan(f.beam_phase_spread_deg)  # not an organised cloud


def test_line_classes_follow_label_cells():
    pts, label = _plane_frame(20.0, 3.0)
    g = RZ.frame_ground(pts, label)
    # Points 0.1 m from the line are near it; points 2 m away are away (>= 3 cells of 0.16 m).
    assert np.all(g.line_dist[np.abs(g.y - 1.68) < 0.07] == 0)
    assert np.all(g.line_dist[np.abs(g.y - 1.68) < 0.2] <= 1)
    assert np.all(g.line_dist[np.abs(g.y - 1.68) > 0.6] == 3)
