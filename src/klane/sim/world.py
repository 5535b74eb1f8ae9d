"""A sequence's world: its road, static surroundings and traffic plan in world coordinates, and the ego's pose
along it at each frame (klane.sim.scene places it all in the sensor frame of one frame)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from klane.sim import materials as M
from klane.sim.road import Road, RoadSpec, build_road
from klane.sim.traffic import Vehicle, build_traffic

FRAME_DT_S = 0.1


@dataclass(frozen=True)
class SequenceSpec:
    """What a sequence is: its conditions, length and sensor mounting."""

    index: int  # 1-based sequence number (seq_<index>)
    urban: bool
    night: bool
    frames: int
    ts_start_s: float
    traffic: str = ""  # a traffic.TRAFFIC_STATES name, or "" to draw free / platoons
    frame_dt_s: float = FRAME_DT_S  # time between consecutive frames (--frame-gap)
    road: str = "steady"  # "changing": a drive through changing road (--road, klane.sim.road.RoadSpec.changing)


@dataclass
class World:
    """Static, sequence-level content in world coordinates."""

    road: Road
    ego_lane: int
    ego_s0: float
    ego_speed: float
    sensor_height_m: float
    pitch_deg: float
    roll_deg: float
    lateral_amp: float
    lateral_period_s: float
    lateral_phase: float
    yaw_noise_deg: float
    # Static primitives in world XY; z relative to the local ground.
    quads: dict[str, np.ndarray]  # p0 (Q,2), p1 (Q,2), z0, z1, mat
    cylinders: dict[str, np.ndarray]  # c (C,2), r, z0, z1, mat
    spheres: dict[str, np.ndarray]  # c (K,2), zc (centre height above ground), r: tree crowns
    signs: dict[str, np.ndarray]  # c (G,2), yaw, half (G,2), z0, z1
    vehicles: list[Vehicle]
    studs: np.ndarray  # (K, 2) road stud positions in (s, d)
    spec: SequenceSpec
    traffic_state: str = ""  # traffic.TRAFFIC_STATES
    kdtree: cKDTree = field(repr=False, default=None)


def _offset_curve(road: Road, d: np.ndarray | float, s_lo: float, s_hi: float, step: float) -> np.ndarray:
    s = np.arange(max(s_lo, 0.0), min(s_hi, road.length_m), step)
    d_s = np.interp(s, road.s, np.broadcast_to(np.asarray(d, dtype=np.float64), road.s.shape))
    pos, _ = road.pose(s, d_s)
    return pos


def _add_wall(quads: list, road: Road, d, z0: float, z1, mat: int, s_lo=0.0, s_hi=1e9, step=2.0) -> None:
    pts = _offset_curve(road, d, s_lo, s_hi, step)
    if len(pts) < 2:
        return
    n = len(pts) - 1
    z1 = np.broadcast_to(np.asarray(z1, dtype=np.float64), (n,))
    quads.append((pts[:-1], pts[1:], np.full(n, z0), z1, np.full(n, mat)))


# Urban buildings: shares of glass curtain walls and of glazed shop fronts (assumed, not sourced).
GLASS_TOWER_P = 0.25
SHOP_FRONT_P = 0.35
# Tree crowns are porous: a crown of radius R is a cloud of small leaf clusters (spheres of LEAF_R_M) in its
# volume, about LEAF_DENSITY * R^2 of them, so that roughly 60 % of the rays through a crown hit a cluster
# (1 - exp(-N a / (pi R^2)) with N a = 0.2 * 14 R^2) and the rest pass to what lies behind it; a scan shows
# the speckled, partial crowns of real foliage instead of solid balls.
LEAF_R_M = (0.18, 0.34)
LEAF_DENSITY = 14.0


def _add_crown(sph: list, rng: np.random.Generator, pos: np.ndarray, zc: float, r: float) -> None:
    """Append a porous crown (centre ``pos``, height ``zc`` above the ground, radius ``r``) as leaf clusters."""
    n = max(round(LEAF_DENSITY * r * r), 4)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    rad = r * rng.random(n) ** (1 / 3) * 0.92  # uniform in the ball, kept inside the crown
    off = u * rad[:, None] * np.array([1.0, 1.0, 0.85])
    for k in range(n):
        sph.append((np.asarray(pos) + off[k, :2], zc + off[k, 2], float(rng.uniform(*LEAF_R_M))))


@dataclass
class _Primitives:
    """Static primitives being drawn, as lists of tuples (packed into arrays by ``_pack``)."""

    quads: list = field(default_factory=list)  # (p0 (n, 2), p1 (n, 2), z0 (n,), z1 (n,), mat (n,))
    cylinders: list = field(default_factory=list)  # (xy, r, z0, z1, mat)
    spheres: list = field(default_factory=list)  # tree crowns: (xy, centre height above ground, radius)
    signs: list = field(default_factory=list)  # (xy, yaw, half (2,), z0, z1)


def build_world(rng: np.random.Generator, spec: SequenceSpec) -> World:
    """Draw the sequence's road, surroundings, traffic and ego motion.

    1. The ego's speed and the road it drives (``rng``).
    2. Independent streams: the mounting and ego motion, the traffic and the leaf clusters do not shift each
       other's draws (or the surroundings') when one of them changes.
    3. The surroundings (urban: kerbs, buildings, lights, trees, signs; highway: rails, barrier, wall or trees,
       poles, signs) and 4. road studs, from ``rng``; 5. the traffic; 6. the mounting and ego motion.
    """
    ego_speed, drive, ego_s0, road, ego_lane = _ego_and_road(rng, spec)
    pose_rng, traffic_rng, leaf_rng = rng.spawn(3)
    prims = _Primitives()
    if spec.urban:
        _urban_surroundings(rng, leaf_rng, road, prims)
    else:
        _highway_surroundings(rng, leaf_rng, road, prims)
    studs = _road_studs(rng, road) if not spec.urban else np.zeros((0, 2))
    q, c, sp, g = _pack(prims)
    traffic_state, vehicles = build_traffic(traffic_rng, road, ego_lane, ego_s0, ego_speed, drive, spec.traffic)
    world = World(
        road=road,
        ego_lane=ego_lane,
        ego_s0=ego_s0,
        ego_speed=ego_speed,
        **_mounting_and_motion(pose_rng),
        quads=q,
        cylinders=c,
        spheres=sp,
        signs=g,
        vehicles=vehicles,
        traffic_state=traffic_state,
        studs=studs,
        spec=spec,
    )
    world.kdtree = cKDTree(road.xy)
    return world


def ego_speed_draw(rng: np.random.Generator, spec: SequenceSpec) -> float:
    """The ego's speed (m/s): the first draw of a world's stream."""
    ego_speed = rng.uniform(7.0, 14.0) if spec.urban else rng.uniform(19.0, 27.0)
    if spec.traffic == "congested":
        ego_speed = rng.uniform(6.0, 9.0) if spec.urban else rng.uniform(8.0, 14.0)  # closing in on a queue
    return float(ego_speed)


def _ego_and_road(rng: np.random.Generator, spec: SequenceSpec) -> tuple[float, float, float, Road, int]:
    """(ego speed m/s, distance driven m, start s m, road, ego lane): the road is long enough for the drive."""
    urban = spec.urban
    ego_speed = ego_speed_draw(rng, spec)
    drive = ego_speed * spec.frame_dt_s * max(spec.frames - 1, 0)
    ego_s0 = 100.0
    length = ego_s0 + drive + 300.0
    road, ego_lane = build_road(
        rng,
        RoadSpec(
            urban,
            length,
            (ego_s0, ego_s0 + drive + 46.0),
            ego_s0,
            wide=spec.traffic == "congested",
            changing=spec.road == "changing",
        ),
    )
    return ego_speed, drive, ego_s0, road, ego_lane


def _urban_surroundings(rng: np.random.Generator, leaf_rng: np.random.Generator, road: Road, prims: _Primitives):
    """Kerbs, then per side (right, left) buildings, street lights, trees and signs behind a sidewalk."""
    right, left = road.edge_right, road.edge_left
    sw_r, sw_l = rng.uniform(2.0, 4.5), rng.uniform(2.0, 4.5)
    _add_wall(prims.quads, road, right, -0.05, 0.15, M.CURB)
    _add_wall(prims.quads, road, left, -0.05, 0.15, M.CURB)
    for side, edge, sw in ((-1, right, sw_r), (1, left, sw_l)):
        _buildings(rng, road, prims, side, edge, sw)
        _street_furniture(rng, leaf_rng, road, prims, side, edge)


def _buildings(rng: np.random.Generator, road: Road, prims: _Primitives, side: int, edge, sw: float) -> None:
    """Facades with gaps, heights 6-40 m, a setback behind the sidewalk."""
    s = 0.0
    while s < road.length_m:
        seg = rng.uniform(8, 40)
        if rng.random() < 0.8:
            setback = rng.uniform(0.0, 4.0)
            front = edge + side * (sw + setback)
            style = rng.random()
            # A glass curtain wall (office towers), a glazed shop front below an opaque facade, or
            # an opaque facade (GLASS: the lidar model decides what glass returns, materials.py).
            _add_wall(
                prims.quads,
                road,
                front,
                0.0,
                rng.uniform(6, 40),
                M.GLASS if style < GLASS_TOWER_P else M.FACADE,
                s,
                s + seg,
                step=2.0,
            )
            if GLASS_TOWER_P <= style < GLASS_TOWER_P + SHOP_FRONT_P:
                _add_wall(prims.quads, road, front - side * 0.05, 0.3, rng.uniform(2.6, 3.4), M.GLASS, s, s + seg)
        s += seg + rng.uniform(0, 12)


def _street_furniture(
    rng: np.random.Generator, leaf_rng: np.random.Generator, road: Road, prims: _Primitives, side: int, edge
) -> None:
    """Street lights and trees on the sidewalk, and traffic signs: retro-reflective plates on poles."""
    cyl = prims.cylinders
    for s_pole in np.arange(rng.uniform(0, 30), road.length_m, rng.uniform(25, 35)):
        pos, _ = road.pose(s_pole, road.interp(np.broadcast_to(edge, road.s.shape), s_pole) + side * 0.5)
        cyl.append((pos, 0.12, 0.0, rng.uniform(7, 9), M.POLE))
    for s_tree in np.arange(rng.uniform(0, 15), road.length_m, rng.uniform(8, 15)):
        if rng.random() < 0.6:
            d_tree = road.interp(np.broadcast_to(edge, road.s.shape), s_tree) + side * rng.uniform(0.8, 1.5)
            pos, _ = road.pose(s_tree, d_tree)
            cyl.append((pos, 0.15, 0.0, 2.8, M.TRUNK))
            r = rng.uniform(1.2, 2.2)
            _add_crown(prims.spheres, leaf_rng, pos, 2.3 + 0.9 * r, r)
    for s_sign in np.arange(rng.uniform(10, 60), road.length_m, rng.uniform(60, 140)):
        d_sign = road.interp(np.broadcast_to(edge, road.s.shape), s_sign) + side * 0.6
        pos, h = road.pose(s_sign, d_sign)
        cyl.append((pos, 0.05, 0.0, 2.2, M.POLE))
        prims.signs.append((pos, h, (0.04, 0.45), 2.2, 3.0))


def _highway_surroundings(rng: np.random.Generator, leaf_rng: np.random.Generator, road: Road, prims: _Primitives):
    """Guardrail and median barrier, a noise wall or a tree line on the right, light poles and gantry signs."""
    right, left = road.edge_right, road.edge_left
    quads, cyl = prims.quads, prims.cylinders
    _add_wall(quads, road, right - 0.3, 0.5, 0.85, M.GUARDRAIL)
    _add_wall(quads, road, left + 0.4, 0.0, 0.85 + rng.uniform(0.0, 0.4), M.BARRIER)
    if rng.random() < 0.5:
        _add_wall(quads, road, right - rng.uniform(3, 8), 0.0, rng.uniform(3, 6), M.WALL)
    else:
        for s_tree in np.arange(rng.uniform(0, 10), road.length_m, rng.uniform(6, 12)):
            d_tree = road.interp(np.broadcast_to(right, road.s.shape), s_tree) - rng.uniform(3, 10)
            pos, _ = road.pose(s_tree, d_tree)
            r = rng.uniform(1.5, 3.0)
            cyl.append((pos, 0.2, 0.0, 1.5, M.TRUNK))
            _add_crown(prims.spheres, leaf_rng, pos, 1.0 + 0.9 * r, r)
    for s_pole in np.arange(rng.uniform(0, 40), road.length_m, rng.uniform(40, 60)):
        pos, _ = road.pose(s_pole, road.interp(np.broadcast_to(left, road.s.shape), s_pole) + 0.4)
        cyl.append((pos, 0.15, 0.9, rng.uniform(10, 12), M.POLE))
    for s_sign in np.arange(rng.uniform(30, 120), road.length_m, rng.uniform(150, 300)):
        d_sign = road.interp(np.broadcast_to(right, road.s.shape), s_sign) - 1.0
        pos, h = road.pose(s_sign, d_sign)
        cyl.append((pos, 0.1, 0.0, 3.0, M.POLE))
        prims.signs.append((pos, h, (0.05, 1.2), 3.0, 4.6))


def _road_studs(rng: np.random.Generator, road: Road) -> np.ndarray:
    """(K, 2) (s, d) of road studs along one line (retro-reflective clutter right on it), on 60 % of highways."""
    studs = np.zeros((0, 2))
    if rng.random() < 0.6:
        k = int(rng.integers(0, len(road.lines)))
        s_st = np.arange(rng.uniform(0, 10), road.length_m, rng.uniform(8, 20))
        studs = np.stack([s_st, road.interp(road.lines[k].offset, s_st)], axis=-1)
    return studs


def _pack(prims: _Primitives) -> tuple[dict, dict, dict, dict]:
    """The primitives as World's column arrays: quads, cylinders, spheres, signs."""
    quads, cyl, sph, signs = prims.quads, prims.cylinders, prims.spheres, prims.signs
    q = {
        "p0": np.concatenate([a[0] for a in quads]) if quads else np.zeros((0, 2)),
        "p1": np.concatenate([a[1] for a in quads]) if quads else np.zeros((0, 2)),
        "z0": np.concatenate([a[2] for a in quads]) if quads else np.zeros(0),
        "z1": np.concatenate([a[3] for a in quads]) if quads else np.zeros(0),
        "mat": np.concatenate([a[4] for a in quads]).astype(np.int16) if quads else np.zeros(0, np.int16),
    }
    c = {
        "c": np.array([a[0] for a in cyl]).reshape(-1, 2),
        "r": np.array([a[1] for a in cyl], dtype=np.float64),
        "z0": np.array([a[2] for a in cyl], dtype=np.float64),
        "z1": np.array([a[3] for a in cyl], dtype=np.float64),
        "mat": np.array([a[4] for a in cyl], dtype=np.int16),
    }
    sp = {
        "c": np.array([a[0] for a in sph]).reshape(-1, 2),
        "zc": np.array([a[1] for a in sph], dtype=np.float64),
        "r": np.array([a[2] for a in sph], dtype=np.float64),
    }
    g = {
        "c": np.array([a[0] for a in signs]).reshape(-1, 2),
        "yaw": np.array([a[1] for a in signs], dtype=np.float64),
        "half": np.array([a[2] for a in signs]).reshape(-1, 2),
        "z0": np.array([a[3] for a in signs], dtype=np.float64),
        "z1": np.array([a[4] for a in signs], dtype=np.float64),
    }
    return q, c, sp, g


def _mounting_and_motion(pose_rng: np.random.Generator) -> dict[str, float]:
    """World's sensor mounting and ego-motion fields, drawn in this order."""
    return {
        # A tight mount spread keeps the first ground ring (roof-limited, see lidar.py) at 8.4-8.9 m in every
        # sequence; 0.3 deg of pitch put a tenth of the frames below 8.4 m.
        "sensor_height_m": float(pose_rng.uniform(1.53, 1.58)),
        "pitch_deg": float(pose_rng.normal(0, 0.1)),
        "roll_deg": float(pose_rng.normal(0, 0.3)),
        "lateral_amp": float(pose_rng.uniform(0.0, 0.45)),
        "lateral_period_s": float(pose_rng.uniform(4, 12)),
        "lateral_phase": float(pose_rng.uniform(0, 2 * np.pi)),
        "yaw_noise_deg": float(pose_rng.uniform(0.0, 0.8)),
    }


def ego_pose(world: World, frame: int) -> tuple[float, float, float]:
    """(s, d, yaw offset rad) of the ego at a frame."""
    t = frame * world.spec.frame_dt_s
    s = world.ego_s0 + world.ego_speed * t
    phase = 2 * np.pi * t / world.lateral_period_s + world.lateral_phase
    d = float(world.road.lane_centre(world.ego_lane, s)) + world.lateral_amp * np.sin(phase)
    d_rate = world.lateral_amp * np.cos(phase) * 2 * np.pi / world.lateral_period_s / max(world.ego_speed, 1.0)
    yaw = np.arctan(d_rate) + np.deg2rad(world.yaw_noise_deg) * np.sin(0.7 * phase + 1.3)
    return s, d, float(yaw)
