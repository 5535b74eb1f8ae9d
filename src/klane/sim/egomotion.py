"""The ego's true pose per frame of a K-Lane-Sim sequence, written as the ego-motion sidecar (klane.io.poses).

The lidar's level frame (x forward, y left; the frame the sensor's points are placed in before its pitch and
roll, klane.sim.scene) sits at the scene's ``ego_xy`` with heading ``ego_yaw`` in the world's coordinates.
"""

from __future__ import annotations

from pathlib import Path

from klane.io.poses import poses_path, write_poses
from klane.sim.presets import SequencePlan
from klane.sim.scene import _ego_view
from klane.sim.world import World


def sequence_poses(world: World, plan: SequencePlan) -> dict[str, tuple[float, float, float]]:
    """ts -> (x m, y m, yaw rad) of the lidar at every frame of ``plan`` in the world's frame."""
    out = {}
    for frame, ts in enumerate(plan.ts):
        fs = _ego_view(world, frame)
        out[ts] = (float(fs.ego_xy[0]), float(fs.ego_xy[1]), float(fs.ego_yaw))
    return out


def write_sim_poses(root: Path, plan: SequencePlan, world: World) -> Path:
    """Write the sequence's true ego poses beside its frames (``seq_N/.klane-ego-poses.txt``)."""
    return write_poses(poses_path(root, plan.name), sequence_poses(world, plan), "sim")
