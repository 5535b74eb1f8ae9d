"""Lidar realism figures of a WRITTEN K-Lane tree (the realism table of docs/sim.md), counted the same way on sim and real data.

Everything is measured from the files a reader gets (``.pcd`` clouds and label pickles through klane.io), never
from generator internals, so the same code runs on a real K-Lane tree. Numpy only.

Counting rules:
- ground points: the published "down" slice, z in [-2.0, -1.2] m, with x > 0.02 m (K-Lane drops the (0, 0, 0)
  no-return points that way) inside the ROI |y| < 11.52 m; 7-30 m ahead unless a band says otherwise;
- a point's label cell is the 144 x 144 grid cell holding it (``klane.geometry.labels.xy_to_cell``);
  "on a line" = its cell is a lane cell, "near lines" = a lane cell or within 1 cell of one (3 x 3 dilation),
  "away" = at least 3 cells from any lane cell (outside the 5 x 5 dilation);
- "visible" = intensity >= 1.2 (the faintest points a BEV viewer shows);
- "paint" in a written tree = the bright (I >= 10) near-line points, i.e. what the labelling tool paints red or
  green on the lines: a written tree has no material ids, and dash gaps and grey paint cannot be told from
  asphalt there. Paint-vs-asphalt AUC compares on-line points (lane cells) with away points.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from klane import constants as C
from klane.geometry.labels import grid_of, xy_to_cell

GROUND_Z = (-2.0, -1.2)
VISIBLE_I = 1.2
NEAR_X = (7.0, 30.0)
BANDS_M = ((7.0, 10.0), (10.0, 20.0), (20.0, 30.0), (30.0, C.ROI_X[1]))

# The real column of docs/sim.md's realism table (what each test asserts): figure key -> (low, high) or a text target.
REAL_TARGETS: dict[str, str] = {
    "asphalt_median": "about 2.5 / 3.1 / 3.5 / 3.9 (flat; 2-4.5 in every band, no band > 2x another)",
    "paint_median_10_20": "mostly 10-30, median about 22",
    "share_bright_near_away": "16 % / 3 % (near 8-30 %, away 1-6 %)",
    "share_30_of_bright_near": "about 20 % (10-40 %)",
    "auc_intensity": "clearly below 1",
    "auc_reflectivity": "clearly below 1",
    "first_ring_m": "8.4-8.9 m",
    "ground_z_median": "near -1.5 m",
    "beam_phase_spread_deg": "per-beam azimuth offsets (OS2: about 1.5 deg spread)",
    "ring_residual_m": "no figure (range noise dominates it)",
}


def _dilate(mask: np.ndarray, k: int) -> np.ndarray:
    """Chebyshev dilation of a boolean grid by ``k`` cells (numpy shifts; no scipy)."""
    out = mask.copy()
    h, w = mask.shape
    for dr in range(-k, k + 1):
        for dc in range(-k, k + 1):
            if dr == 0 and dc == 0:
                continue
            src = mask[max(0, -dr) : h - max(0, dr), max(0, -dc) : w - max(0, dc)]
            out[max(0, dr) : h - max(0, -dr), max(0, dc) : w - max(0, -dc)] |= src
    return out


def auc(pos: np.ndarray, neg: np.ndarray) -> float:
    """Area under the ROC curve of ``pos`` above ``neg`` (Mann-Whitney, ties count half); nan when one is empty."""
    pos = np.asarray(pos, dtype=np.float64)
    neg = np.sort(np.asarray(neg, dtype=np.float64))
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    below = np.searchsorted(neg, pos, side="left")
    not_above = np.searchsorted(neg, pos, side="right")
    return float(np.mean(below + 0.5 * (not_above - below)) / len(neg))


@dataclass
class FrameGround:
    """Ground points of one frame with their line classes.

    Attributes (all (G,) arrays over the frame's ground points in the ROI):
        x, y, z: metres; intensity: float; reflectivity: float;
        line_dist: 0 on a lane cell, 1 within one cell of one, 2 two cells away, 3 farther (or no lane cell).
    """

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    intensity: np.ndarray
    reflectivity: np.ndarray
    line_dist: np.ndarray


def frame_ground(points: np.ndarray, label: np.ndarray) -> FrameGround:
    """Ground points of a frame's cloud (structured, fields x y z intensity reflectivity) and (144, 150|144) label."""
    x = np.asarray(points["x"], dtype=np.float64)
    y = np.asarray(points["y"], dtype=np.float64)
    z = np.asarray(points["z"], dtype=np.float64)
    g = (x > 0.02) & (x < C.ROI_X[1]) & (np.abs(y) < C.ROI_Y[1]) & (z >= GROUND_Z[0]) & (z <= GROUND_Z[1])
    grid = grid_of(label)
    lane = grid != C.BACKGROUND
    d1, d2 = _dilate(lane, 1), _dilate(lane, 2)
    r, c = xy_to_cell(x[g], y[g])
    r = np.clip(np.asarray(r), 0, C.GRID_ROWS - 1)
    c = np.clip(np.asarray(c), 0, C.GRID_COLS - 1)
    dist = np.full(len(r), 3, np.int8)
    dist[d2[r, c]] = 2
    dist[d1[r, c]] = 1
    dist[lane[r, c]] = 0
    refl = points["reflectivity"] if "reflectivity" in points.dtype.names else np.zeros(len(x))
    return FrameGround(
        x[g], y[g], z[g], np.asarray(points["intensity"], np.float64)[g], np.asarray(refl, np.float64)[g], dist
    )


def first_ring_m(points: np.ndarray) -> float:
    """Nearest ground return straight ahead: min x of ground points with |y| < 1 m (nan when none)."""
    x, y, z = (np.asarray(points[k], dtype=np.float64) for k in "xyz")
    sel = (x > 0.02) & (np.abs(y) < 1.0) & (z >= GROUND_Z[0]) & (z <= GROUND_Z[1])
    return float(x[sel].min()) if sel.any() else float("nan")


def _organised(points: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, int] | None:
    """x, y, z (float64, beam-major) and the beam count of an organised cloud of ``width`` columns; None when the
    cloud is not organised that way."""
    x = np.asarray(points["x"], np.float64)
    if width <= 0 or len(x) % width:
        return None
    return x, np.asarray(points["y"], np.float64), np.asarray(points["z"], np.float64), len(x) // width


def beam_phase_offsets_deg(points: np.ndarray, width: int) -> np.ndarray:
    """Per-beam azimuth phase (degrees) of an organised cloud: the median over the beam's returns of the point's
    azimuth minus its column's nominal azimuth (Ouster column c looks at pi - 2 pi (c + 0.5) / width).

    Returns:
        (beams,) float64, nan for beams without returns.
    """
    cloud = _organised(points, width)
    if cloud is None:
        return np.zeros(0)
    x, y, _, beams = cloud
    n = len(x)
    col = np.tile(np.arange(width), beams)
    nominal = np.pi - 2.0 * np.pi * (col + 0.5) / width
    ok = (np.hypot(x, y) > 2.0) & ~((x == 0) & (y == 0))
    diff = np.rad2deg((np.arctan2(y, x) - nominal + np.pi) % (2 * np.pi) - np.pi)
    out = np.full(beams, np.nan)
    beam = np.arange(n) // width
    for b in range(beams):
        m = ok & (beam == b)
        if m.sum() > 20:
            out[b] = np.median(diff[m])
    return out


def ring_residuals_m(points: np.ndarray, width: int, x_range=(10.0, 30.0)) -> np.ndarray:
    """Per-beam zig-zag of the ground rings (m): the median |second difference| of the horizontal range along
    adjacent columns of a beam, over ground points 10-30 m ahead with |y| < 10 m.

    A smooth arc (crown, pitch and roll included) has almost none; range noise, road unevenness and per-beam
    timing give some. Local, so kerbs and the crown's kink barely count. Beams with < 50 such pairs are skipped.
    """
    cloud = _organised(points, width)
    if cloud is None:
        return np.zeros(0)
    x, y, z, beams = cloud
    g = (x > x_range[0]) & (x < x_range[1]) & (np.abs(y) < 10.0) & (z >= GROUND_Z[0]) & (z <= GROUND_Z[1])
    r = np.hypot(x, y).reshape(beams, width)
    g = g.reshape(beams, width)
    ok = g[:, :-2] & g[:, 1:-1] & g[:, 2:]
    d2 = np.abs(r[:, 2:] - 2 * r[:, 1:-1] + r[:, :-2])
    out = [float(np.median(d2[b][ok[b]])) for b in range(beams) if ok[b].sum() >= 50]
    return np.asarray(out)


@dataclass
class RealismFigures:
    """Issue 11's lidar figures of a tree (see the module docstring for the counting rules)."""

    frames: int
    asphalt_median: tuple[float, ...]  # per band of BANDS_M: median I of visible away points
    paint_median_10_20: float  # median I of bright (I >= 10) near-line points at 10-20 m
    paint_share_10_30: float  # share of those in 10-30
    share_bright_near: float  # share of near-line ground points (7-30 m) at I >= 10
    share_bright_away: float  # share of away ground points (7-30 m) at I >= 10
    share_30_of_bright_near: float  # share at I >= 30 among the bright near-line points (7-30 m)
    auc_intensity: tuple[float, ...]  # per band: on-line vs away
    auc_reflectivity: tuple[float, ...]
    first_ring_m: tuple[float, float, float]  # 10th percentile, median, 90th percentile over frames
    ground_z_median: float  # median z of away ground points 7-30 m
    beam_phase_spread_deg: float  # median over frames of the std over beams of the per-beam azimuth phase
    ring_residual_m: float  # median over frames and beams of the per-beam ring radius residual
    extra: dict = field(default_factory=dict)


def measure_frames(frames) -> RealismFigures:
    """Figures over ``frames``: an iterable of (points structured array, label (144, 150), organised width)."""
    parts: list[FrameGround] = []
    rings, phases, resid = [], [], []
    n = 0
    for points, label, width in frames:
        n += 1
        parts.append(frame_ground(points, label))
        rings.append(first_ring_m(points))
        ph = beam_phase_offsets_deg(points, width)
        if np.isfinite(ph).sum() > 3:
            phases.append(float(np.nanstd(ph)))
        rr = ring_residuals_m(points, width)
        if len(rr):
            resid.append(float(np.median(rr)))
    if n == 0:
        raise ValueError("no frames to measure")
    x = np.concatenate([p.x for p in parts])
    z = np.concatenate([p.z for p in parts])
    inten = np.concatenate([p.intensity for p in parts])
    refl = np.concatenate([p.reflectivity for p in parts])
    dist = np.concatenate([p.line_dist for p in parts])
    near, away, on = dist <= 1, dist >= 3, dist == 0
    inband = (x >= NEAR_X[0]) & (x < NEAR_X[1])

    def med(v):
        return float(np.median(v)) if len(v) else float("nan")

    def share(m):
        return float(np.mean(m)) if len(m) else float("nan")

    asphalt = tuple(med(inten[away & (x >= a) & (x < b) & (inten >= VISIBLE_I)]) for a, b in BANDS_M)
    bright_near = near & (inten >= 10.0)
    p1020 = inten[bright_near & (x >= 10.0) & (x < 20.0)]
    auc_i, auc_r = [], []
    for a, b in BANDS_M:
        m = (x >= a) & (x < b)
        auc_i.append(auc(inten[on & m], inten[away & m]))
        auc_r.append(auc(refl[on & m], refl[away & m]))
    rings_a = np.asarray([r for r in rings if np.isfinite(r)])
    ring_q = tuple(float(v) for v in np.percentile(rings_a, [10, 50, 90])) if len(rings_a) else (np.nan,) * 3
    return RealismFigures(
        frames=n,
        asphalt_median=asphalt,
        paint_median_10_20=med(p1020),
        paint_share_10_30=share((p1020 >= 10) & (p1020 < 30)),
        share_bright_near=share(inten[near & inband] >= 10.0),
        share_bright_away=share(inten[away & inband] >= 10.0),
        share_30_of_bright_near=share(inten[bright_near & inband] >= 30.0),
        auc_intensity=tuple(auc_i),
        auc_reflectivity=tuple(auc_r),
        first_ring_m=ring_q,
        ground_z_median=med(z[away & inband]),
        beam_phase_spread_deg=med(np.asarray(phases)),
        ring_residual_m=med(np.asarray(resid)),
    )


def iter_tree_frames(root: str | os.PathLike, max_frames: int | None = None):
    """(points, label, width) of a tree's labelled frames, in index order, read through klane.io."""
    from klane.io import DatasetIndex, read_label, read_pcd, read_pcd_header

    index = DatasetIndex(Path(root), strict=False)
    k = 0
    for rec in index:
        if not (rec.has("pc") and rec.has("label")):
            continue
        if max_frames is not None and k >= max_frames:
            return
        k += 1
        header = read_pcd_header(rec.paths["pc"])
        yield read_pcd(rec.paths["pc"]), read_label(rec.paths["label"]), header.width


def measure_tree(root: str | os.PathLike, max_frames: int | None = None) -> RealismFigures:
    """Issue 11's lidar figures of the K-Lane tree at ``root`` (labelled frames with a cloud)."""
    return measure_frames(iter_tree_frames(root, max_frames))


def _f(v: float, fmt: str = "{:.2f}") -> str:
    return "nan" if not np.isfinite(v) else fmt.format(v)


def table_rows(f: RealismFigures) -> list[tuple[str, str, str]]:
    """(figure, sim value, real target) rows of the figures."""
    pct = "{:.0%}"
    return [
        (
            "asphalt I median, visible, 7-10/10-20/20-30/30-46 m",
            " / ".join(_f(v) for v in f.asphalt_median),
            REAL_TARGETS["asphalt_median"],
        ),
        (
            "paint I median at 10-20 m (bright near-line points)",
            f"{_f(f.paint_median_10_20, '{:.1f}')} ({_f(f.paint_share_10_30, pct)} in 10-30)",
            REAL_TARGETS["paint_median_10_20"],
        ),
        (
            "share I >= 10 near lines / away",
            f"{_f(f.share_bright_near, pct)} / {_f(f.share_bright_away, pct)}",
            REAL_TARGETS["share_bright_near_away"],
        ),
        (
            "share I >= 30 among bright near-line points",
            _f(f.share_30_of_bright_near, pct),
            REAL_TARGETS["share_30_of_bright_near"],
        ),
        (
            "AUC on-line vs away, intensity, per band",
            " / ".join(_f(v, "{:.3f}") for v in f.auc_intensity),
            REAL_TARGETS["auc_intensity"],
        ),
        (
            "AUC on-line vs away, reflectivity, per band",
            " / ".join(_f(v, "{:.3f}") for v in f.auc_reflectivity),
            REAL_TARGETS["auc_reflectivity"],
        ),
        (
            "first ground ring ahead (p10 / median / p90 over frames)",
            " / ".join(_f(v) for v in f.first_ring_m),
            REAL_TARGETS["first_ring_m"],
        ),
        ("ground z median (away points, 7-30 m)", _f(f.ground_z_median), REAL_TARGETS["ground_z_median"]),
        ("per-beam azimuth phase spread (deg)", _f(f.beam_phase_spread_deg), REAL_TARGETS["beam_phase_spread_deg"]),
        (
            "ring roughness: median abs. 2nd difference of ring radius (m), informational",
            _f(f.ring_residual_m, "{:.3f}"),
            REAL_TARGETS["ring_residual_m"],
        ),
    ]


def format_table(f: RealismFigures) -> str:
    """A markdown table "figure | sim | real target"."""
    lines = [f"lidar realism over {f.frames} frames", "", "| figure | sim | real target |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in table_rows(f)]
    return "\n".join(lines)
