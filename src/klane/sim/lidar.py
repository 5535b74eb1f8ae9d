"""The lidar scan: ray casting, surface lookup (paint in road coordinates), intensity, noise and drops."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from klane.sim import materials as M
from klane.sim import raycast as R
from klane.sim.road import DASHED, DOUBLE, DOUBLE_GAP_M, NONE, SOLID
from klane.sim.scene import BOX_BODY, BOX_BUS, BOX_CAB, BOX_CABIN, BOX_SIGN, FrameScene
from klane.sim.sensor import SensorModel

# Physical return (photons): signal = SIGNAL_SCALE * (rho cos + retro cos^0.2) / r^2. It decides detection and
# range noise (docs/sim.md: return power falls as 1/r^2, Lambertian return ~ cos).
SIGNAL_SCALE = 20000.0  # photons * m^2 for a unit Lambertian target at normal incidence
DETECT_PHOTONS = 0.03  # detection probability 1 - exp(-signal / this): ~90 % for a 10 % target at 240 m (OS2 spec)
PAINT_RETRO_EXP = 0.2  # retro-reflection barely depends on incidence

# Written intensity. [I] Real K-Lane intensity does not fall with range: asphalt reads about 2.5-3.9 from 7 to
# 46 m and paint 10-30 at every range (measured on the published screenshots), and the K-Lane
# labelling tool colours points with FIXED bands (<10, 10-30, >=30, docs/sim.md) over the whole
# 46 m, which only works on a range-normalised signal. Ouster's firmware of that era scaled the reported
# signal with an auto-exposure / range compensation (the SDK's viewers "need auto-exposure" for old firmware,
# OE python/src/ouster/sdk/viz/view_mode.py), so we model the written intensity as range-normalised: a
# per-material level (materials.INTENSITY) times a weak incidence term, the beam's gain and texture. Dark,
# grazing and far points still DROP by the physical signal, which is why far visible asphalt reads a little
# brighter than near asphalt, as in real frames.
INTENSITY_ANGLE_EXP = 0.05  # weak incidence dependence left after normalisation
# [I] The normalisation slightly over-corrects range: real asphalt rises from about 2.5 (7-10 m) to 3.9
# (30-46 m). A gain (r / 20 m)^0.2 reproduces that trend.
RANGE_GAIN_EXP = 0.2
RANGE_GAIN_REF_M = 20.0
COS_REF = 0.1  # incidence cosine of the reference (the road about 15 m ahead)
# Reflectivity (16-bit, pre-2.1 firmware, "not rigorously calibrated", docs/sim.md): the same return
# with the per-beam sensitivity divided out, so it tracks intensity (K-Lane clips it at 32768).
REFLECTIVITY_PER_INTENSITY = 300.0
# Road texture (world-fixed, the same in every frame of a sequence): bright specks of asphalt (stones, tar
# seams), paint dirt and missing paint. Rates calibrated to the realism calibration's "away from lines 1-6 % at I >= 10" and
# "grey points on paint". ⚠UNCONFIRMED as physical rates.
SPECK_CELL_M = 0.1
SPECK_RATE = 0.009
SPECK_LEVEL = 15.0
SEAM_PERIOD_M = 6.0  # transverse tar seams (sealed cracks, joints): at most one per 6 m stretch
SEAM_RATE = 0.35
SEAM_HALF_WIDTH_M = 0.05
SEAM_LEVEL = 11.0
PAINT_MISSING_RATE = 0.18  # share of paint cells (0.4 x 0.3 m) worn through to asphalt
GRIME_HEIGHT_M = 0.45
GRIME_FACTOR = 0.5
MIXED_PIXEL_JUMP_M = 0.8  # range jump between neighbouring columns that makes a depth edge
MIXED_PIXEL_RATE = 0.3  # chance that an edge pixel reports a range between the two surfaces

POINT_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("reflectivity", "<u2")])


@dataclass
class Scan:
    points: np.ndarray  # (N,) POINT_DTYPE, beam-major organised, zeros for no return
    hits: R.Hits  # geometric nearest hits (before drops)
    material: np.ndarray  # (N,) int16 material of the hit (-1 for none)
    returned: np.ndarray  # (N,) bool: a point was written
    dirs_level: np.ndarray  # (N, 3) ray directions in the level frame


def ground_material(scene: FrameScene, s: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Material, retro factor (paint wear) and yellow flag of ground points at road coordinates (s, d)."""
    road = scene.world.road
    n = len(s)
    mat = np.full(n, M.ASPHALT, np.int16)
    wear = np.ones(n)
    yellow = np.zeros(n, bool)
    er = np.interp(s, road.s, np.broadcast_to(road.edge_right, road.s.shape))
    el = np.interp(s, road.s, np.broadcast_to(road.edge_left, road.s.shape))
    off_road = (d < er) | (d > el)
    mat[off_road] = M.SIDEWALK if road.urban else M.GRASS
    if not road.urban:
        # Past the median barrier lies the other carriageway: plain asphalt (its lines are not ours to label).
        mat[(d > el) & (d < el + 12.0)] = M.ASPHALT
    idx = road.index(s)
    near = np.abs(d) < 40.0
    for line in road.lines:
        kind = line.kind[idx]
        off = np.interp(s, road.s, line.offset)
        dist = np.abs(d - off)
        half = 0.5 * line.width_m
        cand = near & (kind != NONE) & (dist < DOUBLE_GAP_M + 2 * line.width_m)
        if not cand.any():
            continue
        period = line.dash_on_m + line.dash_off_m
        on = np.mod(s + line.dash_phase_m, period) < line.dash_on_m
        paint = cand & (
            ((kind == SOLID) & (dist < half))
            | ((kind == DASHED) & (dist < half) & on)
            | ((kind == DOUBLE) & (np.abs(dist - 0.5 * DOUBLE_GAP_M - half) < half))
        )
        mat[paint] = M.PAINT
        wear[paint] = np.interp(s[paint], road.s, line.wear)
        yellow[paint] = line.yellow
    for mk in road.markings:
        inside = (s >= mk.s0) & (s <= mk.s1) & (d >= mk.d0) & (d <= mk.d1)
        mat[inside] = M.MARKING
    for wp in road.wet:
        inside = (s >= wp.s0) & (s <= wp.s1) & (d >= wp.d0) & (d <= wp.d1)
        mat[inside & (mat == M.ASPHALT)] = M.WET_ASPHALT
        wear[inside] *= M.WET_PAINT_FACTOR
    studs = scene.world.studs
    if len(studs):
        j = np.clip(np.searchsorted(studs[:, 0], s), 1, len(studs) - 1)
        for jj in (j - 1, j):
            hit = (np.abs(s - studs[jj, 0]) < 0.1) & (np.abs(d - studs[jj, 1]) < 0.1)
            mat[hit] = M.STUD
    return mat, wear, yellow


def surface_materials(scene: FrameScene, hits: R.Hits, origin: np.ndarray, dirs: np.ndarray):
    """Material, retro factor and colour hints for every hit.

    Returns:
        (material (N,) int16 with -1 for misses, retro factor (N,), yellow (N,) bool, local z fraction (N,)
        for vehicles: height of the hit above the box bottom divided by the box height, else nan).
    """
    n = len(hits.t)
    mat = np.full(n, -1, np.int16)
    retro = np.ones(n)
    yellow = np.zeros(n, bool)
    zfrac = np.full(n, np.nan)
    g = hits.kind == R.GROUND
    if g.any():
        mat[g], retro[g], yellow[g] = ground_material(scene, hits.s[g], hits.d[g])
    q = hits.kind == R.QUAD
    mat[q] = scene.quads["mat"][hits.obj[q]]
    c = hits.kind == R.CYL
    mat[c] = scene.cylinders["mat"][hits.obj[c]]
    mat[hits.kind == R.SPHERE] = M.FOLIAGE
    b = hits.kind == R.BOX
    if b.any():
        o = hits.obj[b]
        bx = scene.boxes
        p = origin + hits.t[b, None] * dirs[b]
        rel = p[:, :2] - bx["c"][o]
        cy, sy = np.cos(bx["yaw"][o]), np.sin(bx["yaw"][o])
        lx = rel[:, 0] * cy + rel[:, 1] * sy
        ly = -rel[:, 0] * sy + rel[:, 1] * cy
        z0, z1 = bx["z0"][o], bx["z1"][o]
        frac = (p[:, 2] - z0) / np.maximum(z1 - z0, 1e-6)
        hl, hw = bx["half"][o, 0], bx["half"][o, 1]
        part = bx["kind"][o]
        m = np.full(len(o), M.BODY, np.int16)
        side_face = (np.abs(np.abs(lx) - hl) < 0.03) | (np.abs(np.abs(ly) - hw) < 0.03)
        ends = np.abs(np.abs(lx) - hl) < 0.03
        zrel = p[:, 2] - z0
        # Glazing: cabin side/front/rear faces, the upper part of truck cabs and bus sides.
        glass = side_face & (
            ((part == BOX_CABIN) & (frac > 0.08) & (frac < 0.88))
            | ((part == BOX_CAB) & (frac > 0.5) & (frac < 0.9) & (lx > 0))
            | ((part == BOX_BUS) & (frac > 0.45) & (frac < 0.85))
        )
        m[glass] = M.GLASS
        plate = ends & (part != BOX_CABIN) & (part != BOX_SIGN) & (np.abs(ly) < 0.27) & (zrel > 0.18) & (zrel < 0.34)
        m[plate] = M.PLATE
        tail = (
            ends
            & (lx < 0)
            & ((part == BOX_BODY) | (part == BOX_BUS))
            & (np.abs(ly) > hw - 0.35)
            & (zrel > 0.3)
            & (zrel < 0.5)
        )
        m[tail] = M.TAILLIGHT
        head = (
            ends
            & (lx > 0)
            & (part != BOX_CABIN)
            & (part != BOX_SIGN)
            & (np.abs(ly) > hw - 0.35)
            & (zrel > 0.25)
            & (zrel < 0.45)
        )
        m[head] = M.HEADLAMP
        m[part == BOX_SIGN] = M.SIGN
        mat[b] = m
        zfrac[b] = frac
    return mat, retro, yellow, zfrac


def _hash01(i: np.ndarray, j: np.ndarray, salt: int) -> np.ndarray:
    """Deterministic uniform [0, 1) per integer cell (i, j) (a 64-bit mix; no RNG state involved)."""
    h = np.asarray(i, np.int64).view(np.uint64) * np.uint64(0x9E3779B97F4A7C15)
    h ^= np.asarray(j, np.int64).view(np.uint64) * np.uint64(0xC2B2AE3D27D4EB4F)
    h ^= np.uint64(((salt & 0xFFFFFFFF) * 0x165667B19E3779F9) & 0xFFFFFFFFFFFFFFFF)
    h ^= h >> np.uint64(33)
    h *= np.uint64(0xFF51AFD7ED558CCD)
    h ^= h >> np.uint64(29)
    return (h >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def _value_noise(s: np.ndarray, d: np.ndarray, cell_m: float, salt: int) -> np.ndarray:
    """Smooth world-fixed noise in [-1, 1] at road coordinates: hashed cell corners, bilinear in between."""
    fs, fd = s / cell_m, d / cell_m
    i0, j0 = np.floor(fs).astype(np.int64), np.floor(fd).astype(np.int64)
    u, v = fs - i0, fd - j0
    u, v = u * u * (3 - 2 * u), v * v * (3 - 2 * v)
    c00, c10 = _hash01(i0, j0, salt), _hash01(i0 + 1, j0, salt)
    c01, c11 = _hash01(i0, j0 + 1, salt), _hash01(i0 + 1, j0 + 1, salt)
    val = (c00 * (1 - u) + c10 * u) * (1 - v) + (c01 * (1 - u) + c11 * u) * v
    return 2.0 * val - 1.0


def ground_level(mat: np.ndarray, wear: np.ndarray, s: np.ndarray, d: np.ndarray, salt: int) -> np.ndarray:
    """Intensity level (before incidence, beam gain and per-point texture) of ground hits at (s, d).

    Asphalt: 3 with slow patchiness, bright specks (stones) and transverse tar seams; paint: the line's level
    times its wear (0.45-1), slow dirt, and cells worn through to asphalt.
    """
    level = M.INTENSITY[mat].copy()
    asphalt = (mat == M.ASPHALT) | (mat == M.WET_ASPHALT)
    level[asphalt] *= np.exp(0.18 * _value_noise(s[asphalt], d[asphalt], 2.5, salt))
    speck = asphalt & (_hash01(np.floor(s / SPECK_CELL_M), np.floor(d / SPECK_CELL_M), salt + 1) < SPECK_RATE)
    level[speck] = SPECK_LEVEL * (0.6 + 1.2 * _hash01(np.floor(s[speck] / 0.1), np.floor(d[speck] / 0.1), salt + 2))
    k = np.floor(s / SEAM_PERIOD_M)
    seam_s = (k + _hash01(k, np.zeros_like(k), salt + 3)) * SEAM_PERIOD_M
    seam = (
        asphalt
        & (_hash01(k, np.ones_like(k), salt + 3) < SEAM_RATE)
        & (np.abs(s - seam_s) < SEAM_HALF_WIDTH_M)
        & (_hash01(k, np.floor(d / 0.6), salt + 4) < 0.6)
    )
    level[seam] = SEAM_LEVEL
    paint = (mat == M.PAINT) | (mat == M.MARKING)
    sp, dp = s[paint], d[paint]
    lv = level[paint] * (0.45 + 0.55 * np.clip(wear[paint], 0.0, 1.0))
    lv *= np.exp(0.25 * _value_noise(sp, dp, 0.6, salt + 5))
    missing = _hash01(np.floor(sp / 0.4), np.floor(dp / 0.3), salt + 6) < PAINT_MISSING_RATE
    lv[missing] = M.INTENSITY[M.ASPHALT] * 1.4
    level[paint] = lv
    return level


def _correlated_uniform(rng: np.random.Generator, beams: int, columns: int) -> np.ndarray:
    """(beams * columns,) uniforms in [0, 1) correlated along a beam (runs of columns) and across nearby beams."""
    a = rng.standard_normal((beams // 4 + 1, columns // 64 + 1))
    b = rng.standard_normal((beams, columns // 8 + 1))
    w = rng.standard_normal((beams, columns))
    big = np.repeat(np.repeat(a, 4, axis=0)[:beams], 64, axis=1)[:, :columns]
    run = np.repeat(b, 8, axis=1)[:, :columns]
    g = 0.5 * big + 0.6 * run + 0.62 * w  # unit variance
    return ndtr(g).reshape(-1)


def _mixed_pixels(rng: np.random.Generator, r: np.ndarray, hit: np.ndarray, beams: int, columns: int) -> np.ndarray:
    """Ranges with mixed pixels: at a depth edge between neighbouring columns of a beam, the pixel sometimes
    reports a range between the two surfaces (its footprint straddles both)."""
    rr = r.reshape(beams, columns)
    hh = hit.reshape(beams, columns)
    nxt = np.roll(rr, -1, axis=1)
    nxt_hit = np.roll(hh, -1, axis=1)
    prv = np.roll(rr, 1, axis=1)
    prv_hit = np.roll(hh, 1, axis=1)
    jump_n = hh & nxt_hit & (np.abs(nxt - rr) > MIXED_PIXEL_JUMP_M)
    jump_p = hh & prv_hit & (np.abs(prv - rr) > MIXED_PIXEL_JUMP_M)
    other = np.where(jump_n, nxt, prv)
    u = rng.random((beams, columns))
    mix = rng.uniform(0.15, 0.85, (beams, columns))
    edge = (jump_n | jump_p) & (u < MIXED_PIXEL_RATE)
    out = np.where(edge, rr + mix * (other - rr), rr)
    return out.reshape(-1)


def simulate_scan(
    scene: FrameScene,
    sensor: SensorModel,
    rng: np.random.Generator,
    daylight: bool = True,
    ego_speed_mps: float | None = None,
) -> Scan:
    """One revolution of ``sensor`` in ``scene``: the organised cloud of ``sensor.num_points`` points.

    ``ego_speed_mps`` (default: the sequence's ego speed) drives the sweep's motion skew: column c fires
    ``sensor.column_times_s()[c]`` after mid-sweep, when the sensor has moved that far along x; every point is
    written in the sensor frame of its own firing time (the 2021 Ouster driver did not de-skew).

    1. Cast every ray; 2. the motion skew of ground and object hits, and the surface materials; 3. the return
    levels (vehicle paint, grime, ground texture); 4. the physical signal and the intensity; 5. drops;
    6. mixed pixels and range noise; 7. sun noise in daylight; 8. the points.
    """
    dirs_sensor = sensor.ray_directions()
    level_from_sensor = scene.sensor_from_level.T
    dirs = dirs_sensor @ level_from_sensor.T  # (N, 3) level frame
    origin = np.zeros(3)
    hits = R.cast(scene, origin, dirs, max_range_m=sensor.max_range_m)
    hit = hits.kind != R.NONE
    roof = sensor.roof_blocked(dirs_sensor)

    speed = float(scene.world.ego_speed if ego_speed_mps is None else ego_speed_mps)
    t_fire = sensor.column_times_s()  # (N,) s from mid-sweep
    shift, g, hits_shifted = _ground_skew(hits, hit, speed, t_fire)
    mat, wear, _, _ = surface_materials(scene, hits_shifted, origin, dirs)
    r = _skewed_ranges(scene, hits, dirs, hit & ~g, shift, t_fire)

    cos_t = np.clip(np.abs(np.einsum("ij,ij->i", hits.normal, dirs)), 0.02, 1.0)
    mi = np.where(hit, mat, 0)
    rho, level = _return_levels(scene, hits, dirs, r, hit, g, mat, mi, wear, hits_shifted.s)
    phys, inten, gains = _signal(sensor, rng, r, hit, mat, mi, wear, cos_t, rho, level)
    keep = _detections(sensor, rng, phys, mi, hit, roof, r)
    r_meas = _measured_ranges(sensor, rng, r, hit & ~roof, phys)
    if daylight:
        r_meas, inten, keep = _sun_noise(rng, roof, r_meas, inten, keep)
    pts = _points(dirs_sensor, np.where(keep, np.maximum(r_meas, 0.0), 0.0), inten, gains, keep)
    return Scan(points=pts, hits=hits, material=np.where(hit, mat, -1).astype(np.int16), returned=keep, dirs_level=dirs)


def _ground_skew(hits: R.Hits, hit: np.ndarray, speed: float, t_fire: np.ndarray):
    """The sensor's displacement at each ray's firing time (N, 3) (level frame, along the ego's x), the ground-hit
    mask, and the hits with ground road coordinates moved by it (flat ground: the same range from the shifted
    origin, at a world spot shifted by the same amount)."""
    n = len(hits.t)
    shift = np.zeros((n, 3))
    shift[:, 0] = speed * t_fire
    g = hit & (hits.kind == R.GROUND)
    hits_s = hits.s.copy()
    hits_s[g] = hits.s[g] + shift[g, 0]
    hits_shifted = R.Hits(t=hits.t, kind=hits.kind, obj=hits.obj, normal=hits.normal, s=hits_s, d=hits.d)
    return shift, g, hits_shifted


def _skewed_ranges(
    scene: FrameScene, hits: R.Hits, dirs: np.ndarray, obj: np.ndarray, shift: np.ndarray, t_fire: np.ndarray
) -> np.ndarray:
    """(N,) ranges (0 for a miss) with object hits (``obj``) moved along their normal by the sensor's and, for a
    vehicle, its own motion at the firing time."""
    r = np.where(hits.kind != R.NONE, hits.t, 0.0)
    if not obj.any():
        return r
    rel = shift[obj].copy()
    boxes = obj & (hits.kind == R.BOX)
    if boxes.any() and len(scene.world.vehicles):
        o = hits.obj[boxes]
        moving = scene.boxes["kind"][o] != BOX_SIGN
        vidx = scene.boxes["vidx"][o]
        v_speed = np.array([abs(v.speed) for v in scene.world.vehicles])[np.where(moving, vidx, 0)]
        v_speed = np.where(moving, v_speed, 0.0)
        yaw = scene.boxes["yaw"][o]
        tb = t_fire[boxes]
        sub = np.nonzero(boxes[obj])[0]
        rel[sub, 0] -= v_speed * tb * np.cos(yaw)
        rel[sub, 1] -= v_speed * tb * np.sin(yaw)
    dn = np.einsum("ij,ij->i", dirs[obj], hits.normal[obj])
    corr = -np.einsum("ij,ij->i", rel, hits.normal[obj]) / np.where(np.abs(dn) < 0.05, -0.05, dn)
    r[obj] = np.maximum(r[obj] + np.clip(corr, -2.0, 2.0), 0.05)
    return r


def _return_levels(scene, hits, dirs, r, hit, g, mat, mi, wear, hits_s) -> tuple[np.ndarray, np.ndarray]:
    """(rho, level) per ray: the materials' reflectance and intensity level, with each vehicle's body reflectance,
    road grime at the base of barriers and walls, and the textured ground level."""
    rho = M.RHO[mi].copy()
    level = M.INTENSITY[mi].copy()
    body = hit & (hits.kind == R.BOX) & (mat == M.BODY)
    if body.any():
        vidx = scene.boxes["vidx"][hits.obj[body]]
        v_rho = np.array([v.rho for v in scene.world.vehicles])[vidx]
        rho[body] = v_rho
        level[body] *= v_rho / 0.4
    # Road grime darkens the base of barriers and walls (the part inside K-Lane's ground slice). ⚠UNCONFIRMED,
    # calibrated so that "away" ground points stay at 1-6 % I >= 10 as in real frames.
    q = hit & (hits.kind == R.QUAD)
    if q.any():
        zq = (dirs[q, 2] * r[q]) - scene.quads["z0"][hits.obj[q]]
        low = (zq < GRIME_HEIGHT_M) & np.isin(mat[q], (M.BARRIER, M.WALL, M.FACADE))
        level[np.nonzero(q)[0][low]] *= GRIME_FACTOR
    salt = int(scene.world.spec.index) * 7919 + 17
    if g.any():
        level[g] = ground_level(mat[g], wear[g], hits_s[g], hits.d[g], salt)
    return rho, level


def _signal(sensor, rng, r, hit, mat, mi, wear, cos_t, rho, level) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(photons, intensity, beam gains) per ray: Lambertian and retro-reflective signal with surface texture
    (``rng``), the intensity normalised for incidence and range."""
    n = len(r)
    retro = M.RETRO[mi] * np.where((mat == M.PAINT) | (mat == M.MARKING), wear, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        phys = SIGNAL_SCALE * (rho * cos_t + retro * cos_t**PAINT_RETRO_EXP) / np.maximum(r, 0.5) ** 2
    texture = np.exp(M.TEXTURE_SIGMA[mi] * rng.standard_normal(n))  # speckle / surface texture
    phys = np.where(hit, phys * texture, 0.0)
    gains = np.repeat(sensor.beam_gains(), sensor.columns)[:n] if n == sensor.num_points else np.ones(n)
    ang = np.clip((cos_t / COS_REF) ** INTENSITY_ANGLE_EXP, 0.7, 1.4)
    range_gain = (np.maximum(r, 1.0) / RANGE_GAIN_REF_M) ** RANGE_GAIN_EXP
    inten = np.where(hit, level * ang * range_gain * texture * gains, 0.0)
    return phys, inten, gains


def _detections(sensor, rng, phys, mi, hit, roof, r) -> np.ndarray:
    """Which rays return: a base rate, specular / porous surfaces, and low signal (dark, wet, grazing, far). The
    uniforms are correlated along beams and across columns, so drops come in patches, not as independent points."""
    n = len(r)
    p_keep = (1 - sensor.drop_rate) * (1 - M.DROP[mi]) * (1 - np.exp(-phys / DETECT_PHOTONS))
    if n == sensor.num_points:
        u = _correlated_uniform(rng, sensor.beams, sensor.columns)
    else:
        u = rng.random(n)
    return hit & ~roof & (u < p_keep) & (r >= sensor.min_range_m)


def _measured_ranges(sensor, rng, r, seen, phys) -> np.ndarray:
    """Mixed pixels at depth edges, then range noise (grows at low signal), quantised to the millimetre."""
    n = len(r)
    if n == sensor.num_points:
        r = _mixed_pixels(rng, r, seen, sensor.beams, sensor.columns)
    sigma = sensor.range_noise_m * (1.0 + 2.0 / np.sqrt(1.0 + phys))
    return np.round((r + rng.normal(0.0, 1.0, n) * sigma) * 1000.0) / 1000.0


def _sun_noise(rng, roof, r_meas, inten, keep) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sun noise in daylight: a few spurious low-signal returns at random ranges."""
    n = len(r_meas)
    sun = (rng.random(n) < 4e-4) & ~roof
    r_meas = np.where(sun, rng.uniform(2.0, 80.0, n), r_meas)
    inten = np.where(sun, rng.uniform(0.0, 6.0, n), inten)
    return r_meas, inten, keep | sun


def _points(dirs_sensor, r_meas, inten, gains, keep) -> np.ndarray:
    """(N,) POINT_DTYPE points (zeros where nothing returned), reflectivity from the intensity before the gains."""
    n = len(r_meas)
    xyz = dirs_sensor * r_meas[:, None]
    refl = np.clip(np.round(inten / gains * REFLECTIVITY_PER_INTENSITY), 0, 65535)
    pts = np.zeros(n, POINT_DTYPE)
    pts["x"], pts["y"], pts["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    pts["intensity"] = np.where(keep, np.round(inten, 1), 0.0)
    pts["reflectivity"] = np.where(keep, refl, 0).astype(np.uint16)
    return pts
