"""The road of one sequence: a centreline with smoothly varying curvature, lane lines and markings.

Everything lives in a world frame (X east, Y north, metres) parametrised by arc length ``s`` along the
centreline and signed lateral offset ``d`` (positive to the left). Lines are "boundaries" between lanes,
indexed from the rightmost (0) to the leftmost, so their offsets never decrease with the index.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

DS_M = 0.5  # sampling step of the centreline and of every per-s profile

# Line kinds per s sample.
NONE, SOLID, DASHED, DOUBLE = 0, 1, 2, 3
DOUBLE_GAP_M = 0.15  # gap between the two strokes of a double line (the label goes through the middle)


@dataclass
class LaneLine:
    """One boundary: offset profile and paint style along s (arrays on the road's s grid)."""

    offset: np.ndarray  # (S,) lateral offset d in metres
    kind: np.ndarray  # (S,) uint8: NONE / SOLID / DASHED / DOUBLE
    width_m: float = 0.15
    dash_on_m: float = 3.0
    dash_off_m: float = 5.0
    dash_phase_m: float = 0.0
    yellow: bool = False
    wear: np.ndarray | None = None  # (S,) paint retro-reflectance factor in (0, 1]
    labelled: bool = True  # False for lines that annotators would not label (beyond a median barrier)


@dataclass
class Marking:
    """A distractor marking: a rectangle in (s, d) (stop line, crosswalk stripe, arrow parts, text blocks)."""

    s0: float
    s1: float
    d0: float
    d1: float
    kind: str


@dataclass
class Road:
    """Centreline samples and the lane structure of one sequence."""

    s: np.ndarray  # (S,) arc length
    xy: np.ndarray  # (S, 2) centreline in world metres
    heading: np.ndarray  # (S,) tangent heading, rad
    kappa: np.ndarray  # (S,) curvature, 1/m (positive = turning left)
    lines: list[LaneLine]  # boundaries from right (0) to left
    lane_extra: list[bool]  # per lane (between boundary i and i+1): a merge / diverge lane
    ego_lanes: tuple[int, ...]  # lanes that drive in the ego direction (indices)
    edge_right: np.ndarray  # (S,) offset of the paved right edge
    edge_left: np.ndarray  # (S,) offset of the paved left edge
    crown_d: np.ndarray  # (S,) offset of the crown (highest point of the cross section)
    tapers: list[tuple[float, float]] = field(default_factory=list)  # (s0, s1) of merge/diverge tapers
    markings: list[Marking] = field(default_factory=list)
    wet: list[Marking] = field(default_factory=list)  # wet patches (kind "wet")
    urban: bool = True
    cross_slope: float = 0.015

    # --- sampling helpers -------------------------------------------------------------------------
    def index(self, s: np.ndarray | float) -> np.ndarray:
        return np.clip(np.rint(np.asarray(s) / DS_M).astype(np.int64), 0, len(self.s) - 1)

    def interp(self, profile: np.ndarray, s: np.ndarray | float) -> np.ndarray:
        return np.interp(s, self.s, profile)

    def pose(self, s: np.ndarray | float, d: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """World position (..., 2) and heading of the point at (s, d)."""
        s = np.asarray(s, dtype=np.float64)
        x = np.interp(s, self.s, self.xy[:, 0])
        y = np.interp(s, self.s, self.xy[:, 1])
        h = np.interp(s, self.s, np.unwrap(self.heading))
        d = np.asarray(d, dtype=np.float64)
        pos = np.stack([x - d * np.sin(h), y + d * np.cos(h)], axis=-1)
        return pos, h

    def lane_centre(self, lane: int, s: np.ndarray | float) -> np.ndarray:
        return 0.5 * (self.interp(self.lines[lane].offset, s) + self.interp(self.lines[lane + 1].offset, s))

    def line_exists(self, k: int, s: np.ndarray) -> np.ndarray:
        return self.lines[k].kind[self.index(s)] != NONE

    @property
    def length_m(self) -> float:
        return float(self.s[-1])


# --- centreline -----------------------------------------------------------------------------------
def _curvature_profile(rng: np.random.Generator, n: int, urban: bool, feature_s: tuple[float, float]) -> np.ndarray:
    """Piecewise constant curvature with linear (clothoid) transitions.

    A sharp or gentle curve is placed with high probability so that it overlaps ``feature_s`` (the stretch of
    road seen during the sequence), so that short sequences still cover the curve conditions.
    """
    length = n * DS_M
    kinds = ["straight", "gentle", "sharp"]
    probs = [0.3, 0.38, 0.32] if urban else [0.35, 0.5, 0.15]
    knots_s, knots_k = [0.0], [0.0]
    s = 0.0
    first = True
    while s < length:
        kind = rng.choice(kinds, p=probs)
        if kind == "straight":
            seg, k = rng.uniform(30, 120), 0.0
        elif kind == "gentle":
            seg, k = rng.uniform(60, 200), 1.0 / rng.uniform(200, 900)
        else:
            r_min = 60.0 if urban else 110.0
            seg, k = rng.uniform(30, 90), 1.0 / rng.uniform(r_min, 150.0)
        k *= rng.choice([-1.0, 1.0])
        if first:
            # Start the first feature so that it is inside the seen stretch.
            seg = max(seg, 20.0)
            start = rng.uniform(max(0.0, feature_s[0] - 40.0), max(1.0, feature_s[1] - 30.0))
            knots_s += [start]
            knots_k += [0.0]
            s = start
            first = False
        trans = rng.uniform(15, 35)
        knots_s += [s + trans, s + trans + seg]
        knots_k += [k, k]
        s += trans + seg
    knots_s.append(s + 30.0)
    knots_k.append(0.0)
    grid = np.arange(n) * DS_M
    return np.interp(grid, np.asarray(knots_s), np.asarray(knots_k))


def _integrate(kappa: np.ndarray, heading0: float) -> tuple[np.ndarray, np.ndarray]:
    heading = heading0 + np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * DS_M)])
    mid = heading[:-1] + 0.5 * np.diff(heading)
    steps = np.stack([np.cos(mid), np.sin(mid)], axis=-1) * DS_M
    xy = np.concatenate([np.zeros((1, 2)), np.cumsum(steps, axis=0)])
    return xy, heading


def _smooth_noise(rng: np.random.Generator, n: int, scale_samples: int, lo: float, hi: float) -> np.ndarray:
    """A smooth random profile in [lo, hi] (paint wear, ...)."""
    knots = rng.uniform(lo, hi, size=n // max(scale_samples, 1) + 2)
    return np.interp(np.arange(n) / max(scale_samples, 1), np.arange(len(knots)), knots)


def _wear(rng: np.random.Generator, n: int) -> np.ndarray:
    """Retro-reflectance factor of a line along s: mostly fresh, worn stretches, some lines worn out."""
    top = 1.0 if rng.random() > 0.15 else rng.uniform(0.35, 0.6)
    return _smooth_noise(rng, n, int(rng.integers(20, 120)), rng.uniform(0.2, 0.7) * top, top)


def _taper_profile(n: int, s_a: float, s_b: float, taper: float, width: float, begins: bool) -> np.ndarray:
    """Width of an extra lane: 0 outside [s_a, s_b], ramps of length ``taper`` at the ends.

    ``begins`` True: the lane opens at s_a (diverge) and simply continues to s_b; False: it ends at s_b (merge).
    """
    s = np.arange(n) * DS_M
    w = np.zeros(n)
    inside = (s >= s_a) & (s <= s_b)
    w[inside] = width
    if begins:
        ramp = (s >= s_a) & (s < s_a + taper)
        w[ramp] = width * (s[ramp] - s_a) / taper
    else:
        ramp = (s > s_b - taper) & (s <= s_b)
        w[ramp] = width * (s_b - s[ramp]) / taper
    return w


# --- road builder ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class RoadSpec:
    """What the sequence asks of its road."""

    urban: bool
    length_m: float
    seen_s: tuple[float, float]  # stretch of s that the ego's ROI covers during the sequence
    ego_s0: float
    wide: bool = False  # a wide road with the ego in a middle lane (six labelled lines): congested sequences
    changing: bool = False  # a drive through changing road (widths, lane count, line styles, junctions along it)


def build_road(rng: np.random.Generator, spec: RoadSpec) -> tuple[Road, int]:
    """Draw a road and the ego lane index.

    1. The centreline (curvature profile, start heading). 2. The lanes: count, width and dash pattern per kind of
    road, the ego-direction lanes, an optional merge / diverge lane, the opposite lanes. 3. The lines between
    them (offsets, paint), hiding the boundary of an extra lane where it has no width. 4. The ego lane, the
    paved edges and the crown, the cross slope. 5. Distractor markings and wet patches.

    Returns:
        (road, ego_lane): ``ego_lane`` indexes ``road.lines`` (its right boundary is ``lines[ego_lane]``).
    """
    n = int(np.ceil(spec.length_m / DS_M)) + 1
    kappa = _curvature_profile(rng, n, spec.urban, spec.seen_s)
    xy, heading = _integrate(kappa, rng.uniform(-np.pi, np.pi))
    s = np.arange(n) * DS_M
    urban = spec.urban

    n_ego, n_opp, w_lane, dash = _lane_layout(rng, spec)
    widths = [np.full(n, w_lane + rng.uniform(-0.05, 0.05)) for _ in range(n_ego)]
    extra = [False] * n_ego
    side, tapers = _add_extra_lane(rng, spec, n, n_ego, n_opp, w_lane, widths, extra)
    crng = None
    if spec.changing:  # its own stream, drawn only for changing roads: a steady road's draws stay as they were
        crng = np.random.default_rng(int(rng.integers(2**62)))
        _change_widths(crng, spec, s, widths, extra)
        side, tapers = _lane_count_changes(crng, spec, n, n_ego, n_opp, w_lane, widths, extra, side, tapers)
    ego_dir = len(widths)
    for _ in range(n_opp):
        widths.append(np.full(n, w_lane + rng.uniform(-0.05, 0.05)))
        extra.append(False)

    offsets = _line_offsets(widths, extra, ego_dir, side, n)
    lines = _lane_lines(rng, offsets, urban, n_opp, ego_dir, dash)
    _hide_thin_boundaries(rng, lines, widths, extra)
    junctions = _change_styles(crng, spec, s, lines, ego_dir) if crng is not None else []
    ego_lane = _pick_ego_lane(rng, spec, extra, ego_dir)

    edge_right = offsets[0] - (rng.uniform(0.3, 0.8) if urban else rng.uniform(1.0, 2.5))
    edge_left = offsets[-1] + (rng.uniform(0.3, 0.8) if urban or n_opp else rng.uniform(0.5, 1.0))
    crown_d = 0.5 * (offsets[0] + offsets[ego_dir]) if (not urban or n_opp == 0) else offsets[ego_dir]
    road = Road(
        s=s,
        xy=xy,
        heading=heading,
        kappa=kappa,
        lines=lines,
        lane_extra=extra,
        ego_lanes=tuple(range(ego_dir)),
        edge_right=np.asarray(edge_right),
        edge_left=np.asarray(edge_left),
        crown_d=np.asarray(crown_d),
        tapers=tapers,
        urban=urban,
        cross_slope=float(rng.uniform(0.005, 0.015)),
    )
    road.markings = _markings(rng, road, spec, ego_dir)
    for s_j in junctions:  # a stop line across the ego carriageway before each junction area
        right, centre = float(offsets[0][road.index(s_j)]), float(offsets[ego_dir][road.index(s_j)])
        road.markings.append(Marking(s_j - 3.0, s_j - 2.55, right, centre, "stop"))
    road.wet = _wet_patches(rng, spec, offsets)
    return road, ego_lane


# --- changing road (RoadSpec.changing) --------------------------------------------------------------
def _segment_profile(rng: np.random.Generator, s: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """A value that holds for segments of 80-250 m and changes between them over 20-40 m transitions."""
    knots_s, knots_v = [0.0], [rng.uniform(lo, hi)]
    while knots_s[-1] < s[-1]:
        hold, trans = rng.uniform(80.0, 250.0), rng.uniform(20.0, 40.0)
        knots_s += [knots_s[-1] + hold, knots_s[-1] + hold + trans]
        knots_v += [knots_v[-1], rng.uniform(lo, hi)]
    return np.interp(s, knots_s, knots_v)


def _change_widths(rng: np.random.Generator, spec: RoadSpec, s: np.ndarray, widths: list, extra: list) -> None:
    """The regular lanes widen and narrow together along the drive (urban 3.0-3.5 m, highway 3.4-3.7 m)."""
    lo, hi = (3.0, 3.5) if spec.urban else (3.4, 3.7)
    profile = _segment_profile(rng, s, lo, hi)
    for i, is_extra in enumerate(extra):
        if not is_extra:
            widths[i] = profile + (widths[i] - float(np.mean(widths[i])))


def _open_close(n: int, s_a: float, s_b: float, taper: float, width: float) -> np.ndarray:
    """Width of a lane that opens over ``taper`` metres from ``s_a`` and closes over ``taper`` metres to ``s_b``."""
    s = np.arange(n) * DS_M
    return width * np.clip(np.minimum(s - s_a, s_b - s) / taper, 0.0, 1.0)


def _lane_count_changes(rng, spec: RoadSpec, n, n_ego, n_opp, w_lane, widths, extra, side, tapers):
    """An outer lane that opens and closes again along the drive (lane added, lane drop, ramp), its events spread
    over the seen stretch: the lane count changes where they are. Returns (its side, the tapers)."""
    if side is None:
        side = "right" if (not spec.urban or rng.random() < 0.6 or n_opp == 0 or n_ego < 2) else "left"
        widths.insert(0 if side == "right" else len(widths), np.zeros(n))
        extra.insert(0 if side == "right" else len(extra), True)
    lane = 0 if side == "right" else next(i for i in range(len(extra) - 1, -1, -1) if extra[i])
    w = widths[lane].copy()
    s = spec.seen_s[0] - rng.uniform(0.0, 120.0)
    while s < spec.seen_s[1]:
        taper = rng.uniform(20.0, 45.0) if spec.urban else rng.uniform(30.0, 70.0)
        length = rng.uniform(2.5 * taper, 250.0)
        w = np.maximum(w, _open_close(n, s, s + length, taper, w_lane))
        tapers += [(s, s + taper), (s + length - taper, s + length)]
        s += length + rng.uniform(60.0, 250.0)
    widths[lane] = w
    return side, tapers


def _change_styles(rng: np.random.Generator, spec: RoadSpec, s: np.ndarray, lines: list, ego_dir: int) -> list:
    """Line styles that change along the drive: dashed dividers turn solid for stretches (no lane change before a
    junction or a ramp); urban drives cross junction areas where no line is painted. Returns the junctions' s."""
    for k in range(1, len(lines) - 1):
        if k == ego_dir:
            continue
        at = spec.seen_s[0] + rng.uniform(-60.0, 60.0)
        while at < spec.seen_s[1]:
            stretch = (s >= at) & (s < at + rng.uniform(25.0, 90.0)) & (lines[k].kind == DASHED)
            lines[k].kind[stretch] = SOLID
            at += rng.uniform(80.0, 300.0)
    junctions = []
    if spec.urban:
        at = spec.seen_s[0] + rng.uniform(10.0, 150.0)
        while at < spec.seen_s[1]:
            gap = (s >= at) & (s < at + rng.uniform(12.0, 30.0))
            for line in lines:
                line.kind[gap] = NONE
            junctions.append(float(at))
            at += rng.uniform(120.0, 400.0)
    return junctions


def _lane_layout(rng: np.random.Generator, spec: RoadSpec) -> tuple[int, int, float, tuple[float, float]]:
    """(ego-direction lanes, opposite lanes, lane width m, (dash on, dash off) m) of the kind of road."""
    if spec.urban and spec.wide:
        n_ego, n_opp = int(rng.choice([3, 4])), 2
        return n_ego, n_opp, rng.uniform(3.0, 3.4), (3.0, 5.0)
    if spec.urban:
        n_ego = int(rng.choice([1, 2, 2, 3, 3, 4]))
        n_opp = int(rng.choice([0, 1, 2, 2, 3])) if n_ego < 4 else int(rng.choice([1, 2]))
        return n_ego, n_opp, rng.uniform(3.0, 3.4), (3.0, 5.0)
    if spec.wide:
        return 5, 0, rng.uniform(3.5, 3.65), (8.0, 12.0)
    n_ego = int(rng.choice([2, 3, 3, 4, 4, 5]))
    return n_ego, 0, rng.uniform(3.5, 3.65), (8.0, 12.0)


def _add_extra_lane(
    rng: np.random.Generator,
    spec: RoadSpec,
    n: int,
    n_ego: int,
    n_opp: int,
    w_lane: float,
    widths: list[np.ndarray],
    extra: list[bool],
) -> tuple[str | None, list[tuple[float, float]]]:
    """Maybe a merge / diverge lane at an outer side, its taper inside the seen stretch: inserted into ``widths``
    and ``extra``. Returns (its side "right" | "left" | None, the tapers (s from, s to))."""
    urban = spec.urban
    tapers: list[tuple[float, float]] = []
    p_merge = 0.35 if urban else 0.55
    side = None
    if rng.random() < p_merge:
        side = "right" if (not urban or rng.random() < 0.6 or n_opp == 0 or n_ego < 2) else "left"
        begins = bool(rng.random() < 0.5)
        taper = rng.uniform(30.0, 70.0) if not urban else rng.uniform(20.0, 45.0)
        t0 = rng.uniform(spec.seen_s[0] - 0.3 * taper, max(spec.seen_s[1] - 0.7 * taper, spec.seen_s[0]))
        if begins:
            s_a, s_b = t0, t0 + rng.uniform(150, 400)
            tapers.append((s_a, s_a + taper))
        else:
            s_b = t0 + taper
            s_a = s_b - rng.uniform(150, 400)
            tapers.append((t0, s_b))
        w_ex = _taper_profile(n, s_a, s_b, taper, w_lane, begins)
        if side == "right":
            widths.insert(0, w_ex)
            extra.insert(0, True)
        else:
            widths.append(w_ex)
            extra.append(True)
    return side, tapers


def _line_offsets(widths: list[np.ndarray], extra: list[bool], ego_dir: int, side: str | None, n: int) -> list:
    """Per line (right to left) its offset profile (S,): the right edge at a fixed offset so that the
    ego-direction carriageway is centred near d = 0; regular lanes keep their width, an extra lane on the right
    pushes the right edge out."""
    right0 = -sum(float(w[0]) if not e else 0.0 for w, e in zip(widths[:ego_dir], extra[:ego_dir]))
    offsets = [np.full(n, right0)]
    for w in widths:
        offsets.append(offsets[-1] + w)
    if side == "right":
        shift = widths[0]
        offsets = [offsets[0] - shift] + [o - shift for o in offsets[1:]]
    return offsets


def _lane_lines(
    rng: np.random.Generator, offsets: list, urban: bool, n_opp: int, ego_dir: int, dash: tuple[float, float]
) -> list[LaneLine]:
    """The lines on ``offsets``: solid edges, dashed dividers, the centre line double yellow (urban, two-way) or
    solid yellow (highway); paint width, dash phase and wear drawn per line."""
    n_lines, n = len(offsets), len(offsets[0])
    dash_on, dash_off = dash
    lines: list[LaneLine] = []
    for k in range(n_lines):
        kind = np.full(n, DASHED, dtype=np.uint8)
        yellow = False
        labelled = True
        if k == 0 or k == n_lines - 1:
            kind[:] = SOLID
        if urban and n_opp > 0 and k == ego_dir:
            kind[:] = DOUBLE
            yellow = True
        if not urban and k == ego_dir:
            kind[:] = SOLID
            yellow = True
        line = LaneLine(
            offset=offsets[k],
            kind=kind,
            width_m=float(rng.uniform(0.14, 0.2)),
            dash_on_m=dash_on,
            dash_off_m=dash_off,
            dash_phase_m=float(rng.uniform(0, dash_on + dash_off)),
            yellow=yellow,
            wear=_wear(rng, n),
            labelled=labelled,
        )
        lines.append(line)
    return lines


def _hide_thin_boundaries(
    rng: np.random.Generator, lines: list[LaneLine], widths: list[np.ndarray], extra: list[bool]
) -> None:
    """Hide the boundary that coincides with its neighbour where an extra lane has (almost) no width."""
    for lane, is_extra in enumerate(extra):
        if not is_extra:
            continue
        w = widths[lane]
        hidden_k = lane  # right extra (lane 0): its outer line; left pocket: its right line
        thin = w < 0.25
        lines[hidden_k].kind[thin] = NONE
        if lane == 0:
            # The former edge line becomes a dashed divider where the extra lane is open.
            lines[1].kind[~thin] = DASHED
            lines[1].kind[thin] = SOLID
        else:
            lines[lane].kind[~thin] = SOLID if rng.random() < 0.5 else DASHED


def _pick_ego_lane(rng: np.random.Generator, spec: RoadSpec, extra: list[bool], ego_dir: int) -> int:
    """A regular ego-direction lane, never the extra one nor the one right of a left pocket; on a wide road the
    lane with the most lanes on its narrower side (two each side: all six lines labelled)."""
    candidates = [i for i in range(ego_dir) if not extra[i] and not (i + 1 < len(extra) and extra[i + 1])]
    if spec.wide:
        n_lanes = len(extra)
        best = max(min(i, n_lanes - 1 - i) for i in candidates)
        candidates = [i for i in candidates if min(i, n_lanes - 1 - i) == best]
    return int(rng.choice(candidates))


def _wet_patches(rng: np.random.Generator, spec: RoadSpec, offsets: list) -> list[Marking]:
    """On about a third of the roads, 1-4 wet patches across the seen stretch."""
    wet: list[Marking] = []
    if rng.random() < 0.35:
        lo, hi = spec.seen_s[0] - 10.0, spec.seen_s[1] + 60.0
        for _ in range(int(rng.integers(1, 5))):
            s0 = rng.uniform(lo, hi)
            d0 = rng.uniform(float(offsets[0][0]) - 1.0, float(offsets[-1][0]))
            wet.append(Marking(s0, s0 + rng.uniform(3, 25), d0, d0 + rng.uniform(1.0, 6.0), "wet"))
    return wet


def _markings(rng: np.random.Generator, road: Road, spec: RoadSpec, ego_dir: int) -> list[Marking]:
    """Distractors: stop lines + crosswalks (urban), arrows and text blocks in lanes, gore hatching (highway)."""
    out: list[Marking] = []
    lo, hi = spec.seen_s[0] - 10.0, spec.seen_s[1] + 60.0
    right = float(road.lines[0].offset[road.index(lo)])
    centre = float(road.lines[ego_dir].offset[road.index(lo)])
    left = float(road.lines[-1].offset[road.index(lo)])
    if road.urban and rng.random() < 0.6:
        s_stop = rng.uniform(lo + 20, hi)
        out.append(Marking(s_stop, s_stop + 0.45, right, centre, "stop"))
        # Zebra crosswalk: 0.5 m stripes with 0.5 m gaps, 3-4 m long along the road, across the whole road.
        c0, depth = s_stop + rng.uniform(1.5, 3.0), rng.uniform(3.0, 4.5)
        d = right + 0.3
        while d < left - 0.3:
            out.append(Marking(c0, c0 + depth, d, d + 0.5, "crosswalk"))
            d += 1.0
    n_arrows = int(rng.integers(0, 4)) if road.urban else int(rng.integers(0, 2))
    for _ in range(n_arrows):
        lane = int(rng.integers(0, ego_dir))
        s0 = rng.uniform(lo, hi)
        dc = road.lane_centre(lane, s0)
        out.append(Marking(s0, s0 + 3.0, dc - 0.08, dc + 0.08, "arrow"))  # shaft
        out.append(Marking(s0 + 3.0, s0 + 4.2, dc - 0.35, dc + 0.35, "arrow"))  # head (blocky)
    if road.urban and rng.random() < 0.3:
        lane = int(rng.integers(0, ego_dir))
        s0 = rng.uniform(lo, hi)
        dc = road.lane_centre(lane, s0)
        for j in range(3):  # three "characters" of road text
            out.append(Marking(s0 + 2.2 * j, s0 + 2.2 * j + 1.6, dc - 0.6, dc + 0.6, "text"))
    return out
