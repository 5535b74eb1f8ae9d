"""Ego motion of a sequence: the lidar's pose per frame, a sidecar the published loaders never read.

K-Lane's files carry no ego motion, but the app registers neighbouring frames into one (the accumulated BEV)
and moves propagated lanes with the car. klane keeps the poses in one hidden text file per sequence:

    train/seq_N/.klane-ego-poses.txt

The published loaders (baseline/datasets/klane.py, avelane_vis.py) list the six data folders of a sequence by
name, so they never see it; klane's index skips hidden entries of a sequence folder. ``klane synth`` writes the
simulator's true poses, ``klane import-bag`` the bag's ``/tf`` or odometry, or poses estimated from the clouds.
Format ``klane-ego-poses-1``, one line per frame::

    # klane-ego-poses-1 <source>
    <ts> <x> <y> <yaw>

``x, y`` (metres) and ``yaw`` (radians, counter-clockwise) place the lidar's level frame (x forward, y left) in
one fixed frame of the drive (the first frame's, the bag's odometry frame, the simulator's world: only
differences between frames mean anything). ``<source>`` says where the poses came from (``sim``, ``tf``,
``odometry``, ``estimated``). The file is optional: :func:`read_poses` gives None without it.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from klane.atomic import atomic_write_text
from klane.errors import InputError
from klane.io.files import read_regular
from klane.io.index import sequence_paths

__all__ = ["FILE", "FORMAT", "Poses", "poses_path", "read_poses", "relative_pose", "transform_xy", "write_poses"]

FORMAT = "klane-ego-poses-1"
FILE = ".klane-ego-poses.txt"
MAX_BYTES = 8 << 20  # 64 bytes a line: 100k frames


class Poses(dict):
    """ts -> (x, y, yaw) of a sequence, with ``source`` (where the poses came from)."""

    source: str = ""


def poses_path(root: str | os.PathLike, seq: str) -> Path:
    """Where the ego poses of sequence ``seq`` are kept."""
    return sequence_paths(root, seq).dir / FILE


def write_poses(path: str | os.PathLike, poses: dict[str, tuple[float, float, float]], source: str) -> Path:
    """Write ``poses`` (ts -> x, y, yaw) atomically, replacing an older file; frames in time order."""
    if not source or any(c.isspace() for c in source):
        raise ValueError(f"pose source {source!r}: expected one word")
    lines = [f"# {FORMAT} {source}"]
    for ts in sorted(poses):
        x, y, yaw = (float(v) for v in poses[ts])
        if not all(math.isfinite(v) for v in (x, y, yaw)):
            raise ValueError(f"{path}: pose of {ts} is not finite: {x}, {y}, {yaw}")
        lines.append(f"{ts} {x:.6f} {y:.6f} {yaw:.8f}")
    return atomic_write_text(path, "\n".join(lines) + "\n", overwrite=True)


def read_poses(path: str | os.PathLike) -> Poses | None:
    """The poses of a sidecar file; None when there is none.

    Raises:
        InputError: a file that is not a klane-ego-poses-1 file (one line naming the file, the line and what was
            expected).
    """
    path = Path(path)
    try:
        data = read_regular(path, MAX_BYTES)
    except FileNotFoundError:
        return None
    except ValueError as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(msg if str(path) in msg else f"{path}: {msg}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not UTF-8 text; expected a {FORMAT} file") from None
    lines = text.splitlines()
    head = lines[0].split() if lines else []
    if len(head) != 3 or head[:2] != ["#", FORMAT]:
        raise InputError(f"{path}: line 1: expected '# {FORMAT} <source>'")
    poses = Poses()
    poses.source = head[2]
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        parts = line.split()
        if len(parts) != 4 or len(parts[0]) != 15 or not parts[0].isdigit():
            raise InputError(f"{path}: line {n}: expected '<15-digit ts> <x m> <y m> <yaw rad>'")
        try:
            values = tuple(float(v) for v in parts[1:])
        except ValueError:
            raise InputError(f"{path}: line {n}: x, y, yaw must be numbers") from None
        if not all(math.isfinite(v) for v in values):
            raise InputError(f"{path}: line {n}: x, y, yaw must be finite")
        if parts[0] in poses:
            raise InputError(f"{path}: line {n}: frame {parts[0]} appears twice")
        poses[parts[0]] = values
    return poses


def relative_pose(target: tuple[float, float, float], source: tuple[float, float, float]) -> np.ndarray:
    """The (3, 3) homogeneous 2D transform taking points of the ``source`` frame's lidar into the ``target``
    frame's (both poses in one fixed frame): p_target = R(-yaw_t) (R(yaw_s) p_source + t_s - t_t)."""
    xt, yt, at = target
    xs, ys, as_ = source
    da = as_ - at
    c, s = math.cos(at), math.sin(at)
    dx, dy = xs - xt, ys - yt
    tx, ty = c * dx + s * dy, -s * dx + c * dy
    cd, sd = math.cos(da), math.sin(da)
    return np.array([[cd, -sd, tx], [sd, cd, ty], [0.0, 0.0, 1.0]])


def transform_xy(matrix: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Points (N, 2) moved by a (3, 3) transform of :func:`relative_pose`."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    return xy @ matrix[:2, :2].T + matrix[:2, 2]
