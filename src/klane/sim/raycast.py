"""Vectorised ray casting against the analytic scene: ground surface, vertical quads, boxes and cylinders.

All rays share one origin. Candidate (object, ray) pairs come from azimuth culling: rays are sorted by
azimuth once, every object's azimuth interval selects a contiguous run of rays (``np.searchsorted``), and
the exact intersection runs on those pairs only. No Python loop over rays or objects.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from klane.sim.scene import FrameScene

NONE, GROUND, QUAD, BOX, CYL, SPHERE = 0, 1, 2, 3, 4, 5
_EPS = 1e-9


@dataclass
class Hits:
    """Nearest hit per ray (inf / NONE on a miss)."""

    t: np.ndarray  # (N,) distance along the unit ray, metres
    kind: np.ndarray  # (N,) int8: NONE / GROUND / QUAD / BOX / CYL
    obj: np.ndarray  # (N,) int32 index into that kind's arrays (-1 for ground / none)
    normal: np.ndarray  # (N, 3) unit surface normal
    s: np.ndarray  # (N,) road arc length of ground hits (nan elsewhere)
    d: np.ndarray  # (N,) road lateral offset of ground hits (nan elsewhere)


# Road surface unevenness (m): a few long waves along the road and ruts across it. ⚠UNCONFIRMED amplitudes
# ([I] a 1 cm bump moves a ring at 4 deg elevation by 14 cm, which is the waviness real rings show).
_WAVES_S = ((3.1, 0.006), (7.3, 0.008), (17.0, 0.010))  # (wavelength m, amplitude m) along s
_RUT_M, _RUT_AMP = 1.8, 0.004  # across the road


def surface_undulation(scene: FrameScene, s: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Height (m) of the road surface above its smooth profile at road coordinates (s, d); fixed per sequence."""
    k = float(scene.world.spec.index)
    z = np.zeros(np.shape(s))
    for j, (lam, amp) in enumerate(_WAVES_S):
        phase = (k * 2.399 + j * 1.7) % (2 * np.pi)
        z = z + amp * np.sin(2 * np.pi * s / lam + phase + 0.15 * d)
    return z + _RUT_AMP * np.sin(2 * np.pi * d / _RUT_M + k)


class _AzimuthIndex:
    """Rays sorted by azimuth about the common origin, for interval look-ups."""

    def __init__(self, dirs: np.ndarray):
        self.az = np.arctan2(dirs[:, 1], dirs[:, 0])
        self.order = np.argsort(self.az, kind="stable")
        self.sorted = self.az[self.order]

    def pairs(self, lo: np.ndarray, width: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(object index, ray index) for every ray whose azimuth lies in [lo, lo + width] (wrapping at pi)."""
        lo = (lo + np.pi) % (2 * np.pi) - np.pi
        hi = lo + width
        i0 = np.searchsorted(self.sorted, lo, side="left")
        i1 = np.searchsorted(self.sorted, np.minimum(hi, np.pi), side="right")
        j1 = np.where(hi > np.pi, np.searchsorted(self.sorted, hi - 2 * np.pi, side="right"), 0)
        starts = np.concatenate([i0, np.zeros_like(j1)])
        counts = np.concatenate([np.maximum(i1 - i0, 0), j1])
        objs = np.concatenate([np.arange(len(lo)), np.arange(len(lo))])
        total = int(counts.sum())
        if total == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        obj = np.repeat(objs, counts)
        offsets = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
        pos = np.repeat(starts, counts) + offsets
        return obj, self.order[pos]


def _interval_of_points(pts: np.ndarray, origin_xy: np.ndarray, pad: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth interval (lo, width) covering the corner points (M, K, 2) of each object, seen from the origin."""
    rel = pts - origin_xy
    ang = np.arctan2(rel[..., 1], rel[..., 0])  # (M, K)
    ref = ang[:, :1]
    delta = (ang - ref + np.pi) % (2 * np.pi) - np.pi
    lo = ref[:, 0] + delta.min(axis=1) - pad
    width = delta.max(axis=1) - delta.min(axis=1) + 2 * pad
    return lo, np.minimum(width, 2 * np.pi)


def _reduce(n: int, rays: np.ndarray, t: np.ndarray, best: np.ndarray) -> np.ndarray:
    """Indices (into the pair arrays) of the nearest valid pair per ray that beats ``best``."""
    if len(rays) == 0:
        return np.zeros(0, np.int64)
    order = np.lexsort((t, rays))
    r_sorted = rays[order]
    first = np.ones(len(order), bool)
    first[1:] = r_sorted[1:] != r_sorted[:-1]
    win = order[first]
    return win[t[win] < best[rays[win]]]


def cast(
    scene: FrameScene, origin: np.ndarray, dirs: np.ndarray, ground: bool = True, max_range_m: float = 250.0
) -> Hits:
    """Cast unit rays ``dirs`` (N, 3, level sensor frame) from ``origin`` (3,) into ``scene``.

    1. The ground surface (when ``ground``); then each kind of object in turn keeps, per ray, its nearest hit when
       it beats the nearest so far: 2. vertical quads, 3. oriented boxes, 4. vertical cylinders, 5. spheres.
    6. Hits beyond ``max_range_m`` become misses.
    """
    origin = np.asarray(origin, dtype=np.float64)
    hits = _no_hits(len(dirs))
    if ground:
        _cast_ground(scene, origin, dirs, max_range_m, hits)
    index = _AzimuthIndex(dirs)
    for step in (_cast_quads, _cast_boxes, _cast_cylinders, _cast_spheres):
        step(scene, origin, dirs, index, hits)
    miss = ~np.isfinite(hits.t) | (hits.t > max_range_m)
    hits.kind[miss] = NONE
    hits.t[miss] = np.inf
    return hits


def _no_hits(n: int) -> Hits:
    """Hits of ``n`` rays that hit nothing yet (distance inf, an upward normal)."""
    normal = np.zeros((n, 3))
    normal[:, 2] = 1.0
    nan = np.full(n, np.nan)
    return Hits(
        t=np.full(n, np.inf),
        kind=np.zeros(n, np.int8),
        obj=np.full(n, -1, np.int32),
        normal=normal,
        s=nan,
        d=nan.copy(),
    )


def _take(hits: Hits, rays: np.ndarray, t: np.ndarray, kind: int, obj: np.ndarray, normal: np.ndarray) -> None:
    """Make (t, kind, obj, normal) the nearest hit of ``rays`` (an object hit: no road coordinates)."""
    hits.t[rays], hits.kind[rays], hits.obj[rays] = t, kind, obj
    hits.normal[rays] = normal
    hits.s[rays] = hits.d[rays] = np.nan


def _cast_ground(scene: FrameScene, origin: np.ndarray, dirs: np.ndarray, max_range_m: float, hits: Hits) -> None:
    """Ground surface: plane first, then fixed-point refinement on the road's height profile."""
    down = np.nonzero(dirs[:, 2] < -1e-4)[0]
    dz = dirs[down, 2]
    tg = (-scene.height_m - origin[2]) / dz
    ok = tg < max_range_m * 1.2
    down, dz, tg = down[ok], dz[ok], tg[ok]
    hint = None
    for _ in range(2):
        p = origin[:2] + tg[:, None] * dirs[down, :2]
        s, d, hint = scene.road_coords(p, hint, return_index=True)
        tg = (scene.ground_z(s, d) + surface_undulation(scene, s, d) - origin[2]) / dz
    p = origin[:2] + tg[:, None] * dirs[down, :2]
    s, d = scene.road_coords(p, hint)
    good = (tg > 0) & (tg < max_range_m)
    sel = down[good]
    hits.t[sel] = tg[good]
    hits.kind[sel] = GROUND
    hits.s[sel], hits.d[sel] = s[good], d[good]


def _cast_quads(scene: FrameScene, origin: np.ndarray, dirs: np.ndarray, index: _AzimuthIndex, hits: Hits) -> None:
    """Vertical quads (curbs, rails, barriers, walls, facades)."""
    q = scene.quads
    if not len(q["p0"]):
        return
    oxy = origin[:2]
    lo, width = _interval_of_points(np.stack([q["p0"], q["p1"]], axis=1), oxy)
    oi, ri = index.pairs(lo, width)
    p0, e = q["p0"][oi], q["p1"][oi] - q["p0"][oi]
    dxy = dirs[ri, :2]
    denom = dxy[:, 0] * e[:, 1] - dxy[:, 1] * e[:, 0]
    w = p0 - oxy
    with np.errstate(divide="ignore", invalid="ignore"):
        tq = (w[:, 0] * e[:, 1] - w[:, 1] * e[:, 0]) / denom
        u = (w[:, 0] * dxy[:, 1] - w[:, 1] * dxy[:, 0]) / denom
    z = origin[2] + tq * dirs[ri, 2]
    valid = (np.abs(denom) > _EPS) & (tq > 0.05) & (u >= 0) & (u <= 1) & (z >= q["z0"][oi]) & (z <= q["z1"][oi])
    oi, ri, tq, e = oi[valid], ri[valid], tq[valid], e[valid]
    win = _reduce(len(dirs), ri, tq, hits.t)
    r = ri[win]
    nrm = np.stack([e[win, 1], -e[win, 0], np.zeros(len(win))], axis=-1)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True) + _EPS
    flip = np.einsum("ij,ij->i", nrm, dirs[r]) > 0
    nrm[flip] *= -1
    _take(hits, r, tq[win], QUAD, oi[win], nrm)


def _cast_boxes(scene: FrameScene, origin: np.ndarray, dirs: np.ndarray, index: _AzimuthIndex, hits: Hits) -> None:
    """Oriented boxes (vehicles, sign plates): slab method in each box's frame."""
    b = scene.boxes
    if not len(b["c"]):
        return
    oxy = origin[:2]
    cy, sy = np.cos(b["yaw"]), np.sin(b["yaw"])
    corners = []
    for sx_, sy_ in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        lx, ly = sx_ * b["half"][:, 0], sy_ * b["half"][:, 1]
        corners.append(np.stack([b["c"][:, 0] + lx * cy - ly * sy, b["c"][:, 1] + lx * sy + ly * cy], axis=-1))
    lo, width = _interval_of_points(np.stack(corners, axis=1), oxy)
    oi, ri = index.pairs(lo, width)
    c, s_, cc = b["c"][oi], sy[oi], cy[oi]
    rel = oxy - c
    o_l = np.stack(
        [rel[:, 0] * cc + rel[:, 1] * s_, -rel[:, 0] * s_ + rel[:, 1] * cc, np.full(len(oi), origin[2])], axis=-1
    )
    dv = dirs[ri]
    d_l = np.stack([dv[:, 0] * cc + dv[:, 1] * s_, -dv[:, 0] * s_ + dv[:, 1] * cc, dv[:, 2]], axis=-1)
    lo_b = np.stack([-b["half"][oi, 0], -b["half"][oi, 1], b["z0"][oi]], axis=-1)
    hi_b = np.stack([b["half"][oi, 0], b["half"][oi, 1], b["z1"][oi]], axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / np.where(np.abs(d_l) < _EPS, _EPS, d_l)
        t1, t2 = (lo_b - o_l) * inv, (hi_b - o_l) * inv
    tmin, tmax = np.minimum(t1, t2), np.maximum(t1, t2)
    axis = np.argmax(tmin, axis=1)
    t_near = tmin[np.arange(len(oi)), axis]
    t_far = tmax.min(axis=1)
    valid = (t_near <= t_far) & (t_near > 0.05)
    oi, ri, t_near, axis, d_l = oi[valid], ri[valid], t_near[valid], axis[valid], d_l[valid]
    win = _reduce(len(dirs), ri, t_near, hits.t)
    ax = axis[win]
    sign = -np.sign(d_l[win, ax])
    nl = np.zeros((len(win), 3))
    nl[np.arange(len(win)), ax] = sign
    o = oi[win]
    nrm = np.stack([nl[:, 0] * cy[o] - nl[:, 1] * sy[o], nl[:, 0] * sy[o] + nl[:, 1] * cy[o], nl[:, 2]], -1)
    _take(hits, ri[win], t_near[win], BOX, o, nrm)


def _cast_cylinders(scene: FrameScene, origin: np.ndarray, dirs: np.ndarray, index: _AzimuthIndex, hits: Hits) -> None:
    """Vertical cylinders (poles, trunks, crowns) with caps."""
    cyl = scene.cylinders
    if not len(cyl["c"]):
        return
    oxy = origin[:2]
    rel = cyl["c"] - oxy
    dist = np.hypot(rel[:, 0], rel[:, 1])
    half = np.arcsin(np.clip(cyl["r"] / np.maximum(dist, _EPS), 0, 1))
    half = np.where(dist <= cyl["r"], np.pi, half)
    lo = np.arctan2(rel[:, 1], rel[:, 0]) - half
    oi, ri = index.pairs(lo, 2 * half)
    dv = dirs[ri]
    w = oxy - cyl["c"][oi]
    a = dv[:, 0] ** 2 + dv[:, 1] ** 2
    bq = 2 * (w[:, 0] * dv[:, 0] + w[:, 1] * dv[:, 1])
    c0 = w[:, 0] ** 2 + w[:, 1] ** 2 - cyl["r"][oi] ** 2
    disc = bq * bq - 4 * a * c0
    with np.errstate(invalid="ignore", divide="ignore"):
        ts = (-bq - np.sqrt(np.maximum(disc, 0))) / (2 * np.maximum(a, _EPS))
        zs = origin[2] + ts * dv[:, 2]
        side_ok = (disc >= 0) & (ts > 0.05) & (zs >= cyl["z0"][oi]) & (zs <= cyl["z1"][oi])
        zcap = np.where(dv[:, 2] < 0, cyl["z1"][oi], cyl["z0"][oi])
        tc = (zcap - origin[2]) / np.where(np.abs(dv[:, 2]) < _EPS, _EPS, dv[:, 2])
        pc = w + tc[:, None] * dv[:, :2]
        cap_ok = (tc > 0.05) & (pc[:, 0] ** 2 + pc[:, 1] ** 2 <= cyl["r"][oi] ** 2)
    tt = np.where(side_ok, ts, np.inf)
    tt = np.where(cap_ok & (tc < tt), tc, tt)
    is_cap = cap_ok & (tt == tc)
    valid = np.isfinite(tt)
    oi, ri, tt, is_cap = oi[valid], ri[valid], tt[valid], is_cap[valid]
    win = _reduce(len(dirs), ri, tt, hits.t)
    r = ri[win]
    hit = origin[:2] + tt[win, None] * dirs[r, :2] - cyl["c"][oi[win]]
    nrm = np.concatenate([hit / (np.linalg.norm(hit, axis=1, keepdims=True) + _EPS), np.zeros((len(r), 1))], 1)
    cap = is_cap[win]
    nrm[cap] = 0.0
    nrm[cap, 2] = np.where(dirs[r[cap], 2] < 0, 1.0, -1.0)
    _take(hits, r, tt[win], CYL, oi[win], nrm)


def _cast_spheres(scene: FrameScene, origin: np.ndarray, dirs: np.ndarray, index: _AzimuthIndex, hits: Hits) -> None:
    """Spheres (tree crowns)."""
    sp = scene.spheres
    if not len(sp.get("c", ())):
        return
    oxy = origin[:2]
    rel = sp["c"] - oxy
    dist = np.hypot(rel[:, 0], rel[:, 1])
    half = np.where(dist <= sp["r"], np.pi, np.arcsin(np.clip(sp["r"] / np.maximum(dist, _EPS), 0, 1)))
    oi, ri = index.pairs(np.arctan2(rel[:, 1], rel[:, 0]) - half, 2 * half)
    dv = dirs[ri]
    w = origin - np.concatenate([sp["c"][oi], sp["z"][oi, None]], axis=1)  # (P, 3)
    bq = np.einsum("ij,ij->i", w, dv)
    c0 = np.einsum("ij,ij->i", w, w) - sp["r"][oi] ** 2
    disc = bq * bq - c0
    ts = -bq - np.sqrt(np.maximum(disc, 0))
    valid = (disc >= 0) & (ts > 0.05)
    oi, ri, ts, w = oi[valid], ri[valid], ts[valid], w[valid]
    win = _reduce(len(dirs), ri, ts, hits.t)
    r = ri[win]
    nrm = w[win] + ts[win, None] * dirs[r]
    _take(hits, r, ts[win], SPHERE, oi[win], nrm / (np.linalg.norm(nrm, axis=1, keepdims=True) + _EPS))
