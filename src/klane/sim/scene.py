"""A sequence's world (klane.sim.world) seen at one frame: everything placed in the level sensor frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from klane.sim.road import DS_M
from klane.sim.world import World, ego_pose

# Box kinds of the per-frame scene.
BOX_BODY, BOX_CABIN, BOX_CAB, BOX_BUS, BOX_SIGN = 0, 1, 2, 3, 4


@dataclass
class FrameScene:
    """The world seen from the sensor at one instant; XY in the level sensor frame (x forward, y left)."""

    world: World
    t_s: float
    ego_s: float
    ego_d: float
    ego_xy: np.ndarray
    ego_yaw: float
    centre_xy: np.ndarray  # (S, 2) centreline in the sensor frame
    tangent: np.ndarray  # (S, 2)
    normal: np.ndarray  # (S, 2) left normal
    kdtree: cKDTree
    quads: dict[str, np.ndarray]
    cylinders: dict[str, np.ndarray]
    spheres: dict[str, np.ndarray]  # c (K, 2), z (K,) centre, r
    boxes: dict[str, np.ndarray]  # c, yaw, half (B,2), z0, z1, kind (0 vehicle, 1 sign), vidx
    sensor_from_level: np.ndarray  # (3, 3) rotation: sensor pitch/roll
    height_m: float
    _coarse: np.ndarray | None = None

    def to_local(self, xy_world: np.ndarray) -> np.ndarray:
        c, s = np.cos(self.ego_yaw), np.sin(self.ego_yaw)
        rel = np.asarray(xy_world) - self.ego_xy
        return np.stack([rel[..., 0] * c + rel[..., 1] * s, -rel[..., 0] * s + rel[..., 1] * c], axis=-1)

    def road_coords(self, xy: np.ndarray, hint: np.ndarray | None = None, return_index: bool = False):
        """(s, d) of sensor-frame points (N, 2); ``hint`` = centreline sample indices of nearby points.

        Without a hint the nearest centreline sample comes from a KD-tree; one refinement step then re-centres on
        the sample nearest the projected s, so the local (tangent, normal) frame is accurate on tight curves.
        """
        if hint is None:
            i = self._coarse_nearest(xy)
            iterations = 3
        else:
            i = hint
            iterations = 2
        road_s = self.world.road.s
        last = len(road_s) - 1
        for _ in range(iterations):
            rel = xy - self.centre_xy[i]
            s = road_s[i] + rel[:, 0] * self.tangent[i, 0] + rel[:, 1] * self.tangent[i, 1]
            i = np.clip(np.rint(s / DS_M).astype(np.int64), 0, last)
        rel = xy - self.centre_xy[i]
        s = road_s[i] + rel[:, 0] * self.tangent[i, 0] + rel[:, 1] * self.tangent[i, 1]
        d = rel[:, 0] * self.normal[i, 0] + rel[:, 1] * self.normal[i, 1]
        if return_index:
            return s, d, i
        return s, d

    def _coarse_nearest(self, xy: np.ndarray) -> np.ndarray:
        """Index of the nearest centreline sample among samples 10 m apart (brute force beats a KD-tree here)."""
        if self._coarse is None:
            step = round(10.0 / DS_M)
            cand = np.arange(0, len(self.centre_xy), step)
            near = np.hypot(self.centre_xy[cand, 0], self.centre_xy[cand, 1]) < 400.0
            self._coarse = cand[near] if near.any() else cand
        c = self.centre_xy[self._coarse]  # (K, 2)
        out = np.empty(len(xy), np.int64)
        for a in range(0, len(xy), 16384):
            p = xy[a : a + 16384]
            d2 = (p[:, 0:1] - c[None, :, 0]) ** 2 + (p[:, 1:2] - c[None, :, 1]) ** 2  # (n, K)
            out[a : a + 16384] = self._coarse[np.argmin(d2, axis=1)]
        return out

    def ground_z(self, s: np.ndarray, d: np.ndarray, kerb: bool = True) -> np.ndarray:
        """Surface height (sensor frame, level) at road coordinates: crown, sidewalks."""
        road = self.world.road
        crown = road.interp(np.broadcast_to(road.crown_d, road.s.shape), s)
        crown_e = road.interp(np.broadcast_to(road.crown_d, road.s.shape), self.ego_s)
        z = -self.height_m - road.cross_slope * (np.abs(d - crown) - abs(self.ego_d - crown_e))
        if road.urban and kerb:
            er = road.interp(np.broadcast_to(road.edge_right, road.s.shape), s)
            el = road.interp(np.broadcast_to(road.edge_left, road.s.shape), s)
            kerb = (d < er) | (d > el)
            z = np.where(kerb, z + 0.15, z)
        return z


def frame_scene(world: World, frame: int, rng: np.random.Generator) -> FrameScene:
    """Place everything in the sensor frame of ``frame``: 1. the ego pose and the centreline, 2. the static
    primitives, 3. the vehicles at this instant and the sign plates as boxes, 4. the sensor attitude (``rng``)."""
    fs = _ego_view(world, frame)
    _place_static(fs)
    _place_boxes(fs)
    fs.sensor_from_level = _sensor_attitude(world, rng)
    return fs


def _ego_view(world: World, frame: int) -> FrameScene:
    """The frame's scene with the ego pose and the centreline (points, tangents, normals) in the sensor frame."""
    road = world.road
    t = frame * world.spec.frame_dt_s
    s_e, d_e, yaw_off = ego_pose(world, frame)
    pos, heading = road.pose(s_e, d_e)
    yaw = float(heading) + yaw_off
    fs = FrameScene(
        world=world,
        t_s=t,
        ego_s=s_e,
        ego_d=d_e,
        ego_xy=np.asarray(pos),
        ego_yaw=yaw,
        centre_xy=None,
        tangent=None,
        normal=None,
        kdtree=None,
        quads={},
        cylinders={},
        spheres={},
        boxes={},
        sensor_from_level=np.eye(3),
        height_m=world.sensor_height_m,
    )
    fs.centre_xy = fs.to_local(road.xy)
    rel_h = np.unwrap(road.heading) - yaw
    fs.tangent = np.stack([np.cos(rel_h), np.sin(rel_h)], axis=-1)
    fs.normal = np.stack([-np.sin(rel_h), np.cos(rel_h)], axis=-1)
    fs.kdtree = cKDTree(fs.centre_xy)
    return fs


def _place_static(fs: FrameScene) -> None:
    """Static primitives: XY to the sensor frame, z from the local ground height (at ego ~ -h)."""
    world = fs.world
    q = world.quads
    p0, p1 = fs.to_local(q["p0"]), fs.to_local(q["p1"])
    mid = 0.5 * (p0 + p1)
    keep = np.hypot(mid[:, 0], mid[:, 1]) < 260.0
    p0, p1, mid = p0[keep], p1[keep], mid[keep]
    gz = fs.ground_z(*fs.road_coords(mid), kerb=False) if len(mid) else np.zeros(0)
    fs.quads = {"p0": p0, "p1": p1, "z0": gz + q["z0"][keep], "z1": gz + q["z1"][keep], "mat": q["mat"][keep]}

    c = world.cylinders
    cc = fs.to_local(c["c"]) if len(c["c"]) else np.zeros((0, 2))
    cgz = fs.ground_z(*fs.road_coords(cc)) if len(cc) else np.zeros(0)
    fs.cylinders = {"c": cc, "r": c["r"], "z0": cgz + c["z0"], "z1": cgz + c["z1"], "mat": c["mat"]}

    sp = world.spheres
    sc = fs.to_local(sp["c"]) if len(sp["c"]) else np.zeros((0, 2))
    sgz = fs.ground_z(*fs.road_coords(sc)) if len(sc) else np.zeros(0)
    fs.spheres = {"c": sc, "z": sgz + sp["zc"], "r": sp["r"]}


# One box of the frame: (centre xy (world), yaw, half extents (2,), z0, z1 above the ground, kind, vehicle or sign).
_Box = tuple


def _vehicle_boxes(v, i: int, p: np.ndarray, h: float) -> list[_Box]:
    """The boxes of vehicle ``i`` at world position ``p``, heading ``h``: body + glazed cabin (car, SUV), cab +
    cargo box (truck), one box (bus)."""
    fwd = np.array([np.cos(h), np.sin(h)])
    hl, hw = v.length / 2, v.width / 2
    if v.kind in ("car", "suv"):
        clearance = 0.22
        belt = clearance + 0.5 * (v.height - clearance)
        cab_hl = 0.27 * v.length if v.kind == "car" else 0.33 * v.length
        cab_off = -0.06 * v.length if v.kind == "car" else -0.1 * v.length
        return [
            (p, h, (hl, hw), clearance, belt, BOX_BODY, i),
            (p + cab_off * fwd, h, (cab_hl, hw - 0.06), belt, v.height, BOX_CABIN, i),
        ]
    if v.kind == "truck":
        cab_len = 2.0
        return [
            (p + (hl - cab_len / 2) * fwd, h, (cab_len / 2, hw), 0.45, 0.82 * v.height, BOX_CAB, i),
            (p - (cab_len / 2 + 0.1) * fwd, h, (hl - cab_len / 2 - 0.1, hw), 0.45, v.height, BOX_BODY, i),
        ]
    return [(p, h, (hl, hw), 0.35, v.height, BOX_BUS, i)]


def _place_boxes(fs: FrameScene) -> None:
    """Boxes: the vehicles within 250 m at this instant, then the sign plates."""
    world, road, t, s_e = fs.world, fs.world.road, fs.t_s, fs.ego_s
    boxes: list[_Box] = []
    for i, v in enumerate(world.vehicles):
        s_v = v.s_at(t)
        if abs(s_v - s_e) > 250 or s_v < 0 or s_v > road.length_m:
            continue
        if v.fixed_d is not None:
            d_v = float(road.interp(road.lines[v.fixed_d[0]].offset, s_v)) + v.fixed_d[1]
        else:
            d_v = float(road.lane_centre(v.lane, s_v)) + v.d_offset
        p, h = road.pose(s_v, d_v)
        boxes += _vehicle_boxes(v, i, p, float(h) + (np.pi if v.speed < 0 else 0.0))
    g = world.signs
    for j in range(len(g["c"])):
        boxes.append((g["c"][j], g["yaw"][j], g["half"][j], g["z0"][j], g["z1"][j], BOX_SIGN, j))
    if not boxes:
        fs.boxes = {
            "c": np.zeros((0, 2)),
            "yaw": np.zeros(0),
            "half": np.zeros((0, 2)),
            "z0": np.zeros(0),
            "z1": np.zeros(0),
            "kind": np.zeros(0, int),
            "vidx": np.zeros(0, int),
        }
        return
    centres, yaws, halves, z0s, z1s, kinds, vidx = (list(column) for column in zip(*boxes))
    bc = fs.to_local(np.asarray(centres))
    bgz = fs.ground_z(*fs.road_coords(bc))
    fs.boxes = {
        "c": bc,
        "yaw": np.asarray(yaws) - fs.ego_yaw,
        "half": np.asarray(halves, dtype=np.float64),
        "z0": bgz + np.asarray(z0s),
        "z1": bgz + np.asarray(z1s),
        "kind": np.asarray(kinds),
        "vidx": np.asarray(vidx),
    }


def _sensor_attitude(world: World, rng: np.random.Generator) -> np.ndarray:
    """(3, 3) sensor_from_level: per-sequence mounting pitch/roll plus a little suspension jitter."""
    pitch = np.deg2rad(world.pitch_deg + rng.normal(0, 0.05))
    roll = np.deg2rad(world.roll_deg + rng.normal(0, 0.05))
    cp, sp, cr, sr = np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return (ry @ rx).T
