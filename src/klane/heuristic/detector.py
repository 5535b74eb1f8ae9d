"""HeuristicDetector: threshold + DBSCAN + polynomial fit, the paper's Appendix E baseline.

Steps of ``detect`` (all in the lidar frame: x forward, y left, metres):
  1. Keep points inside the ROI whose z lies in the ground band and whose chosen channel (intensity or
     reflectivity) reaches the threshold: lane paint is brighter than asphalt.
  2. Cluster the kept points with DBSCAN on (x * x_scale, y). x_scale < 1 stretches the neighbourhood along x,
     because lane lines are long in x and the lidar rings that sample them are metres apart far ahead.
  3. Fit y = poly(x) (order 1 by default, 2 optional) to each cluster. Optionally merge clusters that lie on
     one line (dashes of a dashed line) and refit the merged points.
  4. Drop lines shorter than min_length_m in x (or with too few points, or too wide a residual when asked).
  5. Give lane ids by the lateral position of each line at x = ref_x_m: lines with y > 0 are on the left
     (nearest = 2, then 1, 0), the others on the right (nearest = 3, then 4, 5); extra lines are dropped.
  6. Sample every line within its x extent and rasterise with klane.labels.rasterize_polylines (the K-Lane
     label rule), so predicted cells mean exactly what label cells mean.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from klane import constants as C

log = logging.getLogger(__name__)

_CHANNELS = ("intensity", "reflectivity")
_LEFT_IDS = (2, 1, 0)  # nearest left line first
_RIGHT_IDS = (3, 4, 5)  # nearest right line first
_MIN_EXTENT_M = {1: 1.0, 2: 6.0}  # x extent a cluster needs for a fit of that order
_SAMPLE_STEP_M = 0.16  # polyline sampling step: half a cell length, fine enough for order-2 curves


@dataclass(frozen=True)
class HeuristicParams:
    """Parameters of the heuristic detector.

    Defaults were tuned on the calibrated K-Lane-Sim (paint mostly 10-30, asphalt about 3, as real K-Lane frames):
    bench/tune_heuristic.py grid-searched mean conf F1 over the 30 train frames of `klane synth --frames 60 --seed 7
    --preset klane` (threshold x x_scale x eps x min_length, then z band, merging, min_points, max_rms and fit order
    around the winner): 27.3 with the previous defaults (threshold 30, tuned on the uncalibrated simulator), 48.0
    with these.

    Attributes:
        channel: "intensity" (signal photons, as the paper) or "reflectivity" (range compensated, 16-bit).
        threshold: keep points whose channel value is >= threshold (intensity units or reflectivity counts).
        z_min_m, z_max_m: ground band; the road lies near z = -1.5 m under a roof-mounted lidar.
        eps_m: DBSCAN neighbourhood radius, metres in the scaled (x * x_scale, y) space.
        min_samples: DBSCAN core-point count (the point itself included).
        x_scale: factor applied to x before clustering (< 1: anisotropic, long along x).
        min_length_m: minimum x extent of a line.
        min_points: minimum number of points of a line.
        fit_order: polynomial order of y = poly(x), 1 or 2.
        merge_lateral_m: merge clusters whose fits are within this lateral distance where they meet (0: never).
        max_rms_m: drop lines whose RMS lateral residual exceeds this (None: keep all, as the published method).
        ref_x_m: x at which a line's lateral position decides its lane id.
    """

    channel: str = "intensity"
    threshold: float = 20.0
    z_min_m: float = -2.0
    z_max_m: float = -1.35
    eps_m: float = 0.3
    min_samples: int = 3
    x_scale: float = 0.01
    min_length_m: float = 2.0
    min_points: int = 6
    fit_order: int = 2
    merge_lateral_m: float = 0.0
    max_rms_m: float | None = None
    ref_x_m: float = 0.0

    def __post_init__(self) -> None:
        if self.channel not in _CHANNELS:
            raise ValueError(f"heuristic channel {self.channel!r}; expected one of {_CHANNELS}")
        if self.fit_order not in (1, 2):
            raise ValueError(f"heuristic fit_order {self.fit_order}; expected 1 or 2")
        if not self.z_min_m < self.z_max_m:
            raise ValueError(f"heuristic z band [{self.z_min_m}, {self.z_max_m}] is empty; expected z_min_m < z_max_m")
        for name in ("eps_m", "x_scale"):
            if not getattr(self, name) > 0:
                raise ValueError(f"heuristic {name} = {getattr(self, name)}; expected > 0")
        if self.min_samples < 1 or self.min_points < 2:
            raise ValueError(
                f"heuristic min_samples {self.min_samples} / min_points {self.min_points}; expected >= 1 / >= 2"
            )
        if self.min_length_m < 0 or self.merge_lateral_m < 0:
            raise ValueError("heuristic min_length_m and merge_lateral_m must be >= 0")


@dataclass
class Detection:
    """Output of one frame, label orientation (row 0 farthest ahead, col 0 leftmost).

    Attributes:
        conf: (144, 144) float32, 1.0 on cells crossed by a fitted line, else 0.0.
        cls: (144, 144) uint8 lane ids 0..5, 255 background.
        polylines: lane id -> (N, 2) float64 (x, y) metres, ordered by x ascending.
        num_candidates: number of bright ground points that went into DBSCAN.
        num_clusters: number of DBSCAN clusters before filtering and merging.
    """

    conf: np.ndarray
    cls: np.ndarray
    polylines: dict[int, np.ndarray] = field(default_factory=dict)
    num_candidates: int = 0
    num_clusters: int = 0

    def as_prediction(self) -> dict[str, np.ndarray]:
        """The maps as a prediction dict (keys conf, cls), as klane.metrics.write_prediction / score_frames take."""
        return {"conf": self.conf, "cls": self.cls}


def points_to_columns(points) -> dict[str, np.ndarray]:
    """Columns x, y, z, intensity, reflectivity (float64, (N,)) of a cloud.

    Args:
        points: a structured array (klane.io.read_pcd), a mapping of 1-D arrays, or an (N, 4|5) array with
            columns x, y, z, intensity[, reflectivity].
    """
    if isinstance(points, Mapping) or (isinstance(points, np.ndarray) and points.dtype.names):
        names = points.keys() if isinstance(points, Mapping) else points.dtype.names
        missing = [n for n in ("x", "y", "z") if n not in names]
        if missing:
            raise ValueError(f"point cloud lacks fields {missing}; found {list(names)}")
        cols = {n: np.asarray(points[n], dtype=np.float64).reshape(-1) for n in C.PCD_FIELDS if n in names}
    else:
        arr = np.asarray(points, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] < 4:
            raise ValueError(f"point array of shape {arr.shape}; expected (N, 4|5): x, y, z, intensity[, reflectivity]")
        cols = {n: arr[:, i] for i, n in enumerate(C.PCD_FIELDS[: arr.shape[1]])}
    return cols


class HeuristicDetector:
    """The threshold + DBSCAN + line-fit lane detector. ``HeuristicDetector(threshold=25).detect(points)``."""

    name = "heuristic"

    def __init__(self, **params) -> None:
        self.params = HeuristicParams(**params)
        # Import scikit-learn now (about a second) so that detect() times measure detection, not the import.
        from sklearn.cluster import DBSCAN

        self._dbscan = DBSCAN

    def __repr__(self) -> str:
        return f"HeuristicDetector({', '.join(f'{k}={v!r}' for k, v in dataclasses.asdict(self.params).items())})"

    def candidates(self, points) -> np.ndarray:
        """Step 1: (M, 2) float64 x, y of the bright ground points inside the ROI."""
        p = self.params
        cols = points_to_columns(points)
        if p.channel not in cols:
            raise ValueError(f"point cloud has no {p.channel!r} field; found {list(cols)}")
        x, y, z, v = cols["x"], cols["y"], cols["z"], cols[p.channel]
        keep = (
            (x > C.PROJ_X_MIN_M)
            & (x < C.ROI_X[1])
            & (y > C.ROI_Y[0])
            & (y < C.ROI_Y[1])
            & (z >= p.z_min_m)
            & (z <= p.z_max_m)
            & (v >= p.threshold)
        )
        return np.stack([x[keep], y[keep]], axis=1)  # (M, 2)

    def cluster(self, xy: np.ndarray) -> list[np.ndarray]:
        """Step 2: DBSCAN clusters of (M, 2) points, as a list of (K_i, 2) arrays (noise dropped)."""
        p = self.params
        if len(xy) < p.min_samples:
            return []
        scaled = xy * np.array([p.x_scale, 1.0])  # (M, 2)
        labels = self._dbscan(eps=p.eps_m, min_samples=p.min_samples).fit_predict(scaled)
        return [xy[labels == k] for k in range(labels.max() + 1)]

    def fit_lines(self, clusters: list[np.ndarray]) -> list[_Line]:
        """Steps 3-4: fitted, merged and filtered lines."""
        p = self.params
        lines = [_fit(c, p.fit_order) for c in clusters if len(c) >= 2]
        if p.merge_lateral_m > 0 and len(lines) > 1:
            lines = _merge(lines, p.merge_lateral_m, p.fit_order)
        keep = []
        for line in lines:
            if line.x_max - line.x_min < p.min_length_m or len(line.points) < p.min_points:
                continue
            if p.max_rms_m is not None and line.rms > p.max_rms_m:
                continue
            keep.append(line)
        return keep

    def assign_ids(self, lines: list[_Line]) -> dict[int, _Line]:
        """Step 5: lane id -> line, by the lateral position at ref_x_m (nearest left = 2, nearest right = 3)."""
        ref = self.params.ref_x_m
        # Order 2: no extrapolation to ref_x_m, a parabola runs away quickly outside its data.
        lateral = [float(line.lateral(ref, extrapolate=line.order == 1)) for line in lines]
        left = sorted((y, i) for i, y in enumerate(lateral) if y > 0)
        right = sorted(((y, i) for i, y in enumerate(lateral) if y <= 0), reverse=True)
        out = {lane: lines[i] for lane, (_, i) in zip(_LEFT_IDS, left)}
        out.update({lane: lines[i] for lane, (_, i) in zip(_RIGHT_IDS, right)})
        if len(out) < len(lines):
            log.debug("heuristic: %d lines beyond the third on a side dropped", len(lines) - len(out))
        return out

    def detect(self, points) -> Detection:
        """Detect lane lines in one cloud.

        Args:
            points: the frame's cloud (see ``points_to_columns``); x, y, z in metres (lidar frame).

        Returns:
            Detection with conf/cls maps in label orientation and polylines in metres.
        """
        xy = self.candidates(points)
        return self.detect_clusters(self.cluster(xy), num_candidates=len(xy))

    def detect_clusters(self, clusters: list[np.ndarray], num_candidates: int = 0) -> Detection:
        """Steps 3-6 on given DBSCAN clusters (lets a parameter search reuse the clustering)."""
        from klane.geometry import labels as klabels

        ids = self.assign_ids(self.fit_lines(clusters))
        polylines = {lane: poly for lane, line in ids.items() if len(poly := _sample(line)) >= 2}
        if polylines:
            grid = klabels.grid_of(klabels.rasterize_polylines(polylines))
        else:
            grid = np.full((C.GRID_ROWS, C.GRID_COLS), C.BACKGROUND, dtype=np.uint8)
        cls = np.ascontiguousarray(grid, dtype=np.uint8)
        conf = (cls != C.BACKGROUND).astype(np.float32)
        return Detection(conf, cls, polylines, num_candidates=num_candidates, num_clusters=len(clusters))

    __call__ = detect


@dataclass
class _Line:
    points: np.ndarray  # (K, 2) x, y metres
    coef: np.ndarray  # np.polyval coefficients in (x - x0), highest power first
    x0: float  # centring offset of the fit (well-conditioned polyfit)
    order: int  # requested order (the fit may use a lower one when the cluster is too short)
    x_min: float
    x_max: float
    rms: float

    def lateral(self, x: np.ndarray | float, extrapolate: bool = True) -> np.ndarray:
        """y of the line at x; without extrapolation x is clamped to the cluster's extent."""
        x = np.asarray(x, dtype=np.float64)
        if not extrapolate:
            x = np.clip(x, self.x_min, self.x_max)
        return np.polyval(self.coef, x - self.x0)


def _fit(points: np.ndarray, order: int) -> _Line:
    x, y = points[:, 0], points[:, 1]
    x_min, x_max = float(x.min()), float(x.max())
    x0 = 0.5 * (x_min + x_max)
    # A short cluster (one lidar ring crossing a line) cannot support a slope, let alone a parabola:
    # lower the order as the data demands, or the fit extrapolates wildly when clusters are merged.
    extent = x_max - x_min
    usable = min(order, 2 if extent >= _MIN_EXTENT_M[2] else 1 if extent >= _MIN_EXTENT_M[1] else 0)
    coef = np.polyfit(x - x0, y, usable) if usable >= 1 else np.array([float(np.mean(y))])
    resid = y - np.polyval(coef, x - x0)
    return _Line(points, coef, x0, order, x_min, x_max, float(np.sqrt(np.mean(resid**2))))


def _merge(lines: list[_Line], max_lateral_m: float, order: int) -> list[_Line]:
    """Union clusters that lie on one line: each fit, evaluated where the two meet, within max_lateral_m."""
    parent = list(range(len(lines)))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i in range(len(lines)):
        for j in range(i + 1, len(lines)):
            a, b = lines[i], lines[j]
            # Meeting point: the middle of the gap between the x ranges (or of their overlap).
            xm = 0.5 * (max(a.x_min, b.x_min) + min(a.x_max, b.x_max))
            ya = a.lateral(xm, extrapolate=order == 1)  # a parabola runs away outside its data
            yb = b.lateral(xm, extrapolate=order == 1)
            if abs(ya - yb) <= max_lateral_m:
                parent[root(i)] = root(j)
    groups: dict[int, list[int]] = {}
    for i in range(len(lines)):
        groups.setdefault(root(i), []).append(i)
    return [
        lines[g[0]] if len(g) == 1 else _fit(np.concatenate([lines[i].points for i in g]), order)
        for g in groups.values()
    ]


def _sample(line: _Line) -> np.ndarray:
    """(N, 2) x, y points of the fitted line within its x extent, cut to the ROI (longest inside run)."""
    n = max(2, int(np.ceil((line.x_max - line.x_min) / _SAMPLE_STEP_M)) + 1)
    x = np.linspace(line.x_min, line.x_max, n)
    y = line.lateral(x)
    inside = (x >= C.ROI_X[0]) & (x < C.ROI_X[1]) & (y > C.ROI_Y[0]) & (y < C.ROI_Y[1])
    if not inside.all():
        # Longest run of consecutive inside samples (a steep line leaves the ROI sideways).
        edges = np.flatnonzero(np.diff(np.concatenate([[0], inside.astype(np.int8), [0]])))
        starts, stops = edges[::2], edges[1::2]
        if len(starts) == 0:
            return np.zeros((0, 2))
        k = int(np.argmax(stops - starts))
        x, y = x[starts[k] : stops[k]], y[starts[k] : stops[k]]
    return np.stack([x, y], axis=1)  # (N, 2)
