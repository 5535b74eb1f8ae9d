"""Ego motion of an imported drive: read from the bag (``/tf`` or an odometry topic), or estimated from the clouds.

The poses go into the sequence's ego-motion sidecar (klane.io.poses). Estimation is 2D scan matching between
consecutive clouds on what stays put beside the road (:func:`scan_features`: kerb faces, walls, poles, trunks,
signs; flat road and paint are left out, their ring pattern moves with the sensor). A coarse search along the
direction of travel (around the previous step's motion, or forward steps of 20 cm up to 4 m, each start's sideways
offset and yaw fitted, scored by features within 20 cm) finds the start; a point-to-line ICP (kerbs, walls and
rails constrain only across themselves) refines it on the pairs within 50, 30 and then 15 cm (other cars, moving
against the road, fall out of the tight radius). Where the features leave the motion along the road free (long
walls or rails alone), the previous step's is kept. The steps are chained from the first frame, the origin.
No ROS, no torch: numpy and scipy's KD-tree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from klane.bag.reader import stamp_ns
from klane.io.poses import relative_pose

__all__ = [
    "EgoMotion",
    "MotionEstimator",
    "PoseTrack",
    "compose",
    "match_scans",
    "scan_features",
]

CELL_M = 0.1
RANGE_M = (2.0, 60.0)
HEIGHT_BAND_M = (-0.3, 8.0)
STRUCTURE_CELL_M = 0.2
SPAN_M = 0.1
MAX_FEATURES = 12000
COARSE_M = 0.2
COARSE_RADIUS_M = 0.8
FLAT = 0.03
ICP_RADII_M = (0.5, 0.3, 0.15)
LINEAR_RATIO = 0.05  # smaller / larger spread of a line's neighbourhood
PRIOR_WEIGHT = 1e-3  # of the features' own weight: only what they leave free follows the guess


def compose(pose: tuple[float, float, float], step: np.ndarray) -> tuple[float, float, float]:
    """The pose reached from ``pose`` by ``step``, a (3, 3) transform taking the next frame's points into this
    frame's (what :func:`match_scans` returns)."""
    x, y, a = pose
    c, s = math.cos(a), math.sin(a)
    tx, ty = step[0, 2], step[1, 2]
    return (x + c * tx - s * ty, y + s * tx + c * ty, a + math.atan2(step[1, 0], step[0, 0]))


def _road_height(x, y, z) -> float | None:
    """The road's height under the car: the densest 5 cm z bin of the returns within 4-20 m ahead, |y| < 6 m."""
    near = (x > 4) & (x < 20) & (np.abs(y) < 6)
    if near.sum() < 50:
        return None
    zs = z[near]
    hist, edges = np.histogram(zs, bins=np.arange(zs.min(), zs.max() + 0.1, 0.05))
    k = int(np.argmax(hist))
    band = zs[(zs >= edges[k] - 0.05) & (zs < edges[k + 1] + 0.05)]
    return float(np.median(band))


def scan_features(points) -> np.ndarray:
    """(N, 2) xy of a cloud's world-fixed features, thinned to one point per 10 cm cell.

    The features are the returns of 20 cm cells whose heights span more than 10 cm, from 0.3 m below to 8 m above
    the road: kerb faces, walls, poles, trunks, signs, vehicles. Flat surfaces (the road, its paint, pavements)
    are left out: a lidar's rings draw the same circles on them wherever the car is, which pulls a match towards
    no motion. ``points``: a structured array or mapping with x, y, z.
    """
    x, y, z = (np.asarray(points[k], dtype=np.float64) for k in ("x", "y", "z"))
    r = np.hypot(x, y)
    ok = np.isfinite(r) & np.isfinite(z) & (r > RANGE_M[0]) & (r < RANGE_M[1])
    x, y, z = x[ok], y[ok], z[ok]
    ground = _road_height(x, y, z)
    if ground is None:
        return np.zeros((0, 2))
    h = z - ground
    keep = (h > HEIGHT_BAND_M[0]) & (h < HEIGHT_BAND_M[1])
    xy, h = np.stack([x[keep], y[keep]], axis=1), h[keep]
    if not len(xy):
        return xy
    _, inv = np.unique(_cell_keys(xy, STRUCTURE_CELL_M), return_inverse=True)
    lo = np.full(inv.max() + 1, np.inf)
    hi = np.full(inv.max() + 1, -np.inf)
    np.minimum.at(lo, inv, h)
    np.maximum.at(hi, inv, h)
    xy = xy[(hi - lo)[inv] > SPAN_M]
    if not len(xy):
        return xy
    _, first = np.unique(_cell_keys(xy, CELL_M), return_index=True)
    xy = xy[np.sort(first)]
    if len(xy) > MAX_FEATURES:
        xy = xy[np.linspace(0, len(xy) - 1, MAX_FEATURES).astype(np.int64)]
    return xy


def _cell_keys(xy: np.ndarray, cell: float) -> np.ndarray:
    """One int64 per cell of a grid of ``cell`` metres (|x|, |y| < 2^20 cells)."""
    ij = np.floor(xy / cell).astype(np.int64) + (1 << 20)
    return ij[:, 0] << 21 | ij[:, 1]


def _apply(m: np.ndarray, xy: np.ndarray) -> np.ndarray:
    return xy @ m[:2, :2].T + m[:2, 2]


def _inliers(tree: cKDTree, xy: np.ndarray, radius: float) -> int:
    d, _ = tree.query(xy, distance_upper_bound=radius)
    return int(np.isfinite(d).sum())


def _translation(dx: float, dy: float = 0.0, a: float = 0.0) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, dx], [s, c, dy], [0.0, 0.0, 1.0]])


def _directions(prev: np.ndarray, tree: cKDTree) -> np.ndarray:
    """(N, 2) unit normals of ``prev``'s features along a line (a kerb, a wall, a rail), zero where the
    neighbourhood is a blob (a pole, a trunk): local PCA of the 8 nearest features."""
    k = min(8, len(prev))
    _, j = tree.query(prev, k=k)
    nb = prev[j] - prev[j].mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", nb, nb) / k
    w, v = np.linalg.eigh(cov)  # ascending
    normal = v[:, :, 0]
    linear = w[:, 0] < LINEAR_RATIO * np.maximum(w[:, 1], 1e-12)
    return normal * linear[:, None]


def _solve_step(
    moved: np.ndarray, target: np.ndarray, normal: np.ndarray, prior: np.ndarray, hold_x: bool = False
) -> np.ndarray:
    """The small motion (tx, ty, theta) that best moves ``moved`` onto ``target``: point to line where the
    target lies on a line (its normal), point to point elsewhere; ``prior`` (the motion still wanted to reach
    the guess) fills the directions the features leave free (a straight wall says nothing along itself);
    ``hold_x`` keeps the motion along x at the prior's."""
    jac = np.stack([-moved[:, 1], moved[:, 0]], axis=1)  # d(point)/d(theta)
    res = target - moved
    on_line = np.any(normal != 0, axis=1)
    rows, rhs = [], []
    n = normal[on_line]
    rows.append(np.column_stack([n, np.einsum("ni,ni->n", n, jac[on_line])]))
    rhs.append(np.einsum("ni,ni->n", n, res[on_line]))
    for axis in (0, 1):
        e = np.zeros((int((~on_line).sum()), 2))
        e[:, axis] = 1.0
        rows.append(np.column_stack([e, jac[~on_line][:, axis]]))
        rhs.append(res[~on_line][:, axis])
    a, b = np.concatenate(rows), np.concatenate(rhs)
    h, g = a.T @ a, a.T @ b
    mu = PRIOR_WEIGHT * max(np.trace(h[:2, :2]), 1.0)
    weight = np.array([mu * (1e6 if hold_x else 1.0), mu, mu * 100.0])
    h = h + np.diag(weight)
    g = g + weight * prior
    tx, ty, th = np.linalg.solve(h, g)
    return _translation(tx, ty, th)


def match_scans(prev: np.ndarray, cur: np.ndarray, guess: np.ndarray | None = None, tree=None) -> np.ndarray | None:
    """The (3, 3) transform taking ``cur``'s features into ``prev``'s frame (the motion between the frames);
    None when the clouds have too few features to match.

    Args:
        prev, cur: (N, 2) features (:func:`scan_features`) of the earlier and the later cloud.
        guess: the expected motion (e.g. the previous step's): the coarse search starts there, and directions
            the features leave free keep it.
        tree: a KD-tree of ``prev`` (reused by the caller).
    """
    return _match(prev, cur, guess, tree)[0]


def _match(prev, cur, guess, tree) -> tuple[np.ndarray | None, bool]:
    """:func:`match_scans` and whether the features left the motion along the road free (every start matched
    within 3 % as well: a road between long walls or rails); then the start nearest the guess is taken."""
    if len(prev) < 30 or len(cur) < 30:
        return None, False
    tree = tree if tree is not None else cKDTree(prev)
    normals = _directions(prev, tree)
    sample = cur[np.linspace(0, len(cur) - 1, min(len(cur), 1500)).astype(np.int64)]
    if guess is None:  # forward steps of 20 cm up to 4 m
        starts = [_translation(dx) for dx in np.arange(-0.4, 4.01, 0.2)]
    else:  # around the guess: +-0.5 m along the direction of travel
        starts = [_translation(dx) @ guess for dx in np.arange(-0.5, 0.51, 0.1)]
    fitted, scores = [], []
    for start in starts:  # each start's sideways offset and yaw fitted, its along-track motion held
        m = _icp(start, sample, prev, tree, normals, start, (COARSE_RADIUS_M,), 2, hold_x=True)
        fitted.append(m)
        scores.append(-1 if m is None else _inliers(tree, _apply(m, sample), COARSE_M))
    top = max(scores)
    if top < 20:
        return None, False
    flat = min(scores) >= (1 - FLAT) * top
    pick = len(starts) // 2 if flat and guess is not None else int(np.argmax(scores))
    best = fitted[pick] if fitted[pick] is not None else fitted[int(np.argmax(scores))]
    if flat:  # the features say nothing along the road: keep the chosen start's along-track motion
        return _icp(best, cur, prev, tree, normals, best, ICP_RADII_M, 8, hold_x=True), True
    return _icp(best, cur, prev, tree, normals, best if guess is None else guess, ICP_RADII_M, 8), False


def _icp(m, cur, prev, tree, normals, target, radii, rounds, hold_x=False):
    """ICP from ``m`` (:func:`_solve_step` at each neighbour radius in turn); None when too few pairs."""
    for radius in radii:
        for _ in range(rounds):
            moved = _apply(m, cur)
            d, j = tree.query(moved, distance_upper_bound=radius)
            ok = np.isfinite(d)
            if ok.sum() < 20:
                return None
            want = target @ np.linalg.inv(m)
            prior = np.array([want[0, 2], want[1, 2], math.atan2(want[1, 0], want[0, 0])])
            step = _solve_step(moved[ok], prev[j[ok]], normals[j[ok]], prior, hold_x)
            m = step @ m
            if abs(step[0, 2]) + abs(step[1, 2]) < 1e-4 and abs(step[1, 0]) < 1e-5:
                break
    return m


@dataclass
class MotionEstimator:
    """Chains :func:`match_scans` over the clouds of a drive, one at a time (bounded memory: one cloud's
    features). ``add(ts, points)`` in time order; ``poses`` is ts -> (x, y, yaw), the first frame at the origin."""

    poses: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    failed: int = 0
    along_free: int = 0  # steps whose features left the motion along the road free (it kept the step before)
    _prev: np.ndarray | None = None
    _tree: object = None
    _pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    _step: np.ndarray | None = None

    def add(self, ts: str, points) -> None:
        feats = scan_features(points)
        if self._prev is not None:
            step, flat = _match(self._prev, feats, self._step, self._tree) if self._tree else (None, False)
            self.along_free += flat
            if step is None:  # too little to match: keep the last motion (a failed match is counted)
                self.failed += 1
                step = self._step if self._step is not None else np.eye(3)
            self._pose = compose(self._pose, step)
            self._step = step
        self.poses[ts] = self._pose
        self._prev, self._tree = feats, cKDTree(feats) if len(feats) else None


@dataclass
class PoseTrack:
    """Poses of a frame read from the bag (``/tf`` or an odometry topic): stamp -> (x, y, yaw), interpolated at
    the clouds' stamps."""

    stamps: list[int] = field(default_factory=list)
    values: list[tuple[float, float, float]] = field(default_factory=list)

    def add(self, stamp_ns: int, x: float, y: float, yaw: float) -> None:
        self.stamps.append(int(stamp_ns))
        self.values.append((float(x), float(y), float(yaw)))

    def at(self, stamps_ns: dict[str, int], tolerance_ns: int = 200_000_000) -> dict[str, tuple[float, float, float]]:
        """ts -> pose at each cloud stamp (linear between the two nearest poses; yaw unwrapped); a cloud more than
        ``tolerance_ns`` outside the track's time span gets none."""
        if not self.stamps:
            return {}
        order = np.argsort(self.stamps, kind="stable")
        t = np.asarray(self.stamps, dtype=np.int64)[order]
        v = np.asarray(self.values, dtype=np.float64)[order]
        v[:, 2] = np.unwrap(v[:, 2])
        out = {}
        for ts, s in stamps_ns.items():
            if s < t[0] - tolerance_ns or s > t[-1] + tolerance_ns:
                continue
            out[ts] = tuple(float(np.interp(s, t, v[:, k])) for k in range(3))
        return out


def yaw_of(q) -> float:
    """The yaw (rad) of a geometry_msgs Quaternion (x, y, z, w)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def lidar_in_base(static: dict[tuple[str, str], tuple[float, float, float]], base: str, lidar: str):
    """The lidar's 2D pose in ``base`` from /tf_static (parent, child) -> (x, y, yaw), following a chain of up to
    4 links; identity when ``base`` is the lidar frame; None when no chain links them."""
    if base == lidar:
        return (0.0, 0.0, 0.0)
    chain = []
    frame = lidar
    parents = {child: (parent, pose) for (parent, child), pose in static.items()}
    for _ in range(4):
        if frame not in parents:
            return None
        parent, pose = parents[frame]
        chain.append(pose)
        frame = parent
        if frame == base:
            out = (0.0, 0.0, 0.0)
            for pose in reversed(chain):
                out = compose(out, relative_pose((0.0, 0.0, 0.0), pose))
            return out
    return None


TF_TYPE = "tf2_msgs/msg/TFMessage"
ODOMETRY_TYPE = "nav_msgs/msg/Odometry"
POSE_TYPES = (TF_TYPE, ODOMETRY_TYPE)
TF_TOPIC = "/tf"
TF_STATIC_TOPIC = "/tf_static"
BASE_FRAMES = ("base_link", "base_footprint")  # a vehicle frame taken as the lidar's when /tf_static has no mount


def _pose_2d(translation, rotation) -> tuple[float, float, float]:
    return (float(translation.x), float(translation.y), yaw_of(rotation))


class EgoMotion:
    """The ego motion of one import: from the bag's pose topic when it has one (``/tf`` by default,
    ``--pose-topic``), else estimated from the clouds (:class:`MotionEstimator`); written as the sequence's
    sidecar (klane.io.poses) when the import commits.

    Feed it every message of :attr:`topics` (:meth:`on_message`) and every imported frame (:meth:`on_frame`).
    """

    def __init__(self, pose_topic: str | None, estimate: bool, topics: dict[str, str]):
        """``topics``: the bag's topic -> message type."""
        self.pose_topic = pose_topic
        self.kind = topics.get(pose_topic) if pose_topic else None
        self.static_topic = TF_STATIC_TOPIC if TF_STATIC_TOPIC in topics else None
        self.estimator = MotionEstimator() if estimate and pose_topic is None else None
        self.tracks: dict[tuple[str, str], PoseTrack] = {}  # (parent, child) -> track
        self.static: dict[tuple[str, str], tuple[float, float, float]] = {}
        self.stamps: dict[str, int] = {}
        self.lidar_frame = ""
        self._kept: dict[str, bool] = {}

    @classmethod
    def for_bag(cls, source, pose_topic: str | None, estimate: bool) -> EgoMotion:
        """Check ``--pose-topic`` against the bag (one line naming it and what was expected) and pick the source:
        the given topic, else ``/tf`` when the bag has it, else estimation (when ``estimate``)."""
        topics = {t: i.msgtype for t, i in source.topics.items()}
        if pose_topic is not None:
            if pose_topic not in topics:
                found = [f"{t} ({m})" for t, m in sorted(topics.items()) if m in POSE_TYPES]
                hint = f"pose topics in the bag: {', '.join(found)}" if found else "it has no /tf or Odometry topic"
                raise ValueError(f"{source.path}: no topic {pose_topic!r} (--pose-topic); {hint}")
            if topics[pose_topic] not in POSE_TYPES:
                raise ValueError(
                    f"{source.path}: --pose-topic {pose_topic} has type {topics[pose_topic]}, expected "
                    f"{' or '.join(POSE_TYPES)}"
                )
        elif topics.get(TF_TOPIC) == TF_TYPE:
            pose_topic = TF_TOPIC
        if pose_topic is not None or TF_STATIC_TOPIC in topics:
            _register_tf(source.typestore)
        return cls(pose_topic, estimate, topics)

    @property
    def topics(self) -> list[str]:
        return [t for t in (self.pose_topic, self.static_topic) if t]

    def on_message(self, topic: str, msg) -> None:
        if topic == self.static_topic and topic != self.pose_topic:
            for tr in msg.transforms:
                self.static[(tr.header.frame_id, tr.child_frame_id)] = _pose_2d(
                    tr.transform.translation, tr.transform.rotation
                )
            return
        if self.kind == ODOMETRY_TYPE:
            key = (msg.header.frame_id, msg.child_frame_id)
            stamp = stamp_ns(msg)
            pose = msg.pose.pose
            self.tracks.setdefault(key, PoseTrack()).add(stamp, *_pose_2d(pose.position, pose.orientation))
            return
        for tr in msg.transforms:
            key = (tr.header.frame_id, tr.child_frame_id)
            if not self._wanted(key[1]):  # a long /tf of many frames: keep only what can place the lidar
                continue
            stamp = stamp_ns(tr)
            self.tracks.setdefault(key, PoseTrack()).add(
                stamp, *_pose_2d(tr.transform.translation, tr.transform.rotation)
            )

    def _wanted(self, child: str) -> bool:
        """Whether ``child``'s track can give the lidar's pose (all are kept until the first cloud names the lidar
        frame; then the others are dropped)."""
        if not self.lidar_frame:
            return True
        if child not in self._kept:
            self._kept[child] = (
                child == self.lidar_frame
                or child in BASE_FRAMES
                or lidar_in_base(self.static, child, self.lidar_frame) is not None
            )
        return self._kept[child]

    def on_frame(self, ts: str, stamp_ns: int, frame_id: str, points) -> None:
        self.stamps[ts] = stamp_ns
        if not self.lidar_frame and frame_id:
            self.lidar_frame = frame_id
            self.tracks = {key: track for key, track in self.tracks.items() if self._wanted(key[1])}
        if self.estimator is not None:
            self.estimator.add(ts, points)

    def poses(self) -> tuple[dict[str, tuple[float, float, float]], str, str]:
        """(ts -> pose, source word, a note for the summary)."""
        if self.estimator is not None:
            failed = self.estimator.failed
            note = "ego motion estimated from the clouds (scan matching)"
            if failed:
                note += f"; {failed} step(s) too featureless to match kept the motion before them"
            if self.estimator.along_free:
                note += (
                    f"; {self.estimator.along_free} step(s) along featureless walls or rails, where only the motion "
                    "across the road is measured"
                )
            return self.estimator.poses, "estimated", note
        if self.pose_topic is None:
            return {}, "", ""
        word = "odometry" if self.kind == ODOMETRY_TYPE else "tf"
        lidar = self.lidar_frame
        # the track of the lidar frame itself, else of a frame the static transforms tie the lidar to
        for (parent, child), track in sorted(self.tracks.items(), key=lambda kv: kv[0][1] != lidar):
            mount = lidar_in_base(self.static, child, lidar) if lidar else (0.0, 0.0, 0.0)
            if mount is None and child not in BASE_FRAMES:
                continue
            mount = mount or (0.0, 0.0, 0.0)
            found = {ts: compose(p, relative_pose((0.0, 0.0, 0.0), mount)) for ts, p in track.at(self.stamps).items()}
            if not found:
                continue
            note = f"ego motion from {self.pose_topic} ({parent} -> {child}"
            note += f" -> {lidar})" if child != lidar and mount != (0.0, 0.0, 0.0) else ")"
            missing = len(self.stamps) - len(found)
            if missing:
                note += f"; {missing} frame(s) outside its time span have no pose"
            return found, word, note
        return (
            {},
            word,
            f"{self.pose_topic} has no pose of the lidar frame {lidar!r} at the clouds' stamps; no ego motion written",
        )

    def write(self, root, seq: str) -> str:
        """Write the sidecar into the sequence ``seq`` of ``root`` (when there are poses); the summary's note."""
        from klane.io.poses import poses_path, write_poses

        poses, word, note = self.poses()
        if poses:
            write_poses(poses_path(root, seq), poses, word)
        return note


def _register_tf(typestore) -> None:
    """ROS1 type stores lack tf2_msgs (a ROS1 bag's TFMessage is read through the ROS2 definition, which has the
    same fields)."""
    if TF_TYPE not in typestore.types:
        from rosbags.typesys import get_types_from_msg

        typestore.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF_TYPE))
