"""The lidar scan: ray casting, surface lookup (paint in road coordinates), intensity, noise and drops."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from klane.sim import materials as M
from klane.sim import raycast as R
from klane.sim.road import DASHED, DOUBLE, DOUBLE_GAP_M, NONE, SOLID
from klane.sim.scene import BOX_BODY, BOX_BUS, BOX_CAB, BOX_CABIN, BOX_SIGN, FrameScene
from klane.sim.sensor import SensorModel

SIGNAL_SCALE = 20000.0  # photons * m^2 for a unit Lambertian target at normal incidence
REFLECTIVITY_SCALE = 0.5  # reflectivity = signal * r^2 * scale (range-compensated, 16-bit)
DETECT_PHOTONS = 0.03  # detection probability 1 - exp(-signal / this): ~90 % for a 10 % target at 240 m (OS2 spec)
PAINT_RETRO_EXP = 0.2  # retro-reflection barely depends on incidence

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


def simulate_scan(scene: FrameScene, sensor: SensorModel, rng: np.random.Generator, daylight: bool = True) -> Scan:
    """One revolution of ``sensor`` in ``scene``: the organised cloud of ``sensor.num_points`` points."""
    dirs_sensor = sensor.ray_directions()
    level_from_sensor = scene.sensor_from_level.T
    dirs = dirs_sensor @ level_from_sensor.T  # (N, 3) level frame
    origin = np.zeros(3)
    hits = R.cast(scene, origin, dirs, max_range_m=sensor.max_range_m)
    mat, wear, _, _ = surface_materials(scene, hits, origin, dirs)

    n = len(dirs)
    hit = hits.kind != R.NONE
    r = np.where(hit, hits.t, 0.0)
    cos_t = np.clip(np.abs(np.einsum("ij,ij->i", hits.normal, dirs)), 0.02, 1.0)
    mi = np.where(hit, mat, 0)
    rho = M.RHO[mi].copy()
    # Per-vehicle body reflectance.
    body = hit & (hits.kind == R.BOX) & (mat == M.BODY)
    if body.any():
        vidx = scene.boxes["vidx"][hits.obj[body]]
        rho[body] = np.array([v.rho for v in scene.world.vehicles])[vidx]
    retro = M.RETRO[mi] * np.where((mat == M.PAINT) | (mat == M.MARKING), wear, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        signal = SIGNAL_SCALE * (rho * cos_t + retro * cos_t**PAINT_RETRO_EXP) / np.maximum(r, 0.5) ** 2
    signal *= rng.lognormal(0.0, 0.25, n)  # speckle / surface texture
    signal = np.where(hit, signal, 0.0)

    # Drops: a base rate, specular / porous surfaces, and low signal (dark or grazing).
    p_keep = (1 - sensor.drop_rate) * (1 - M.DROP[mi]) * (1 - np.exp(-signal / DETECT_PHOTONS))
    keep = hit & (rng.random(n) < p_keep) & (r >= sensor.min_range_m)

    # Range noise grows at low signal; range quantised to the millimetre as the sensor reports it.
    sigma = sensor.range_noise_m * (1.0 + 2.0 / np.sqrt(1.0 + signal))
    r_meas = np.round((r + rng.normal(0.0, 1.0, n) * sigma) * 1000.0) / 1000.0

    # Sun noise in daylight: a few spurious low-signal returns at random ranges.
    if daylight:
        sun = rng.random(n) < 4e-4
        r_meas = np.where(sun, rng.uniform(2.0, 80.0, n), r_meas)
        signal = np.where(sun, rng.uniform(0.0, 6.0, n), signal)
        keep |= sun
    r_meas = np.where(keep, np.maximum(r_meas, 0.0), 0.0)
    xyz = dirs_sensor * r_meas[:, None]
    refl = np.clip(np.round(signal * r_meas**2 * REFLECTIVITY_SCALE), 0, 65535)
    pts = np.zeros(n, POINT_DTYPE)
    pts["x"], pts["y"], pts["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    pts["intensity"] = np.where(keep, np.round(signal, 1), 0.0)
    pts["reflectivity"] = np.where(keep, refl, 0).astype(np.uint16)
    return Scan(points=pts, hits=hits, material=np.where(hit, mat, -1).astype(np.int16), returned=keep, dirs_level=dirs)
