"""K-Lane-Sim's ego-motion sidecar: every frame has the simulator's true pose, and it registers the frames."""

from __future__ import annotations

import numpy as np

import klane.io
from klane.io.poses import poses_path, read_poses, relative_pose, transform_xy
from klane.sim import build_world, plan_dataset, world_rng
from klane.sim.egomotion import sequence_poses
from klane.sim.scene import frame_scene


def test_sim_tree_has_a_pose_per_frame(sim_tree):
    index = klane.io.DatasetIndex(sim_tree)
    assert not index.problems
    seqs = {rec.seq for rec in index.frames}
    for seq in seqs:
        poses = read_poses(poses_path(sim_tree, seq))
        assert poses.source == "sim"
        assert set(poses) == {rec.ts for rec in index.frames if rec.seq == seq}


def test_poses_register_the_scene_between_frames():
    """World points seen from frame 0, moved by the poses, land where frame k's scene places them."""
    plan = plan_dataset(12, 3, "small")[0]
    world = build_world(world_rng(3, plan.spec.index), plan.spec)
    poses = sequence_poses(world, plan)
    rng = np.random.default_rng(1)
    scenes = [frame_scene(world, k, rng) for k in (0, 5)]
    pts = world.road.xy[:: max(len(world.road.xy) // 50, 1)]
    m = relative_pose(poses[plan.ts[5]], poses[plan.ts[0]])
    np.testing.assert_allclose(transform_xy(m, scenes[0].to_local(pts)), scenes[1].to_local(pts), atol=1e-6)
    assert np.abs(m[:2, 2]).max() > 1.0  # the car moved: an identity transform would fail this
