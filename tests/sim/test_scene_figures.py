"""Issue 11's scene figures, measured like on real K-Lane: from written files, not from generator internals.

Real K-Lane (about 7.7k test frames): occ4/occ5/occ6 in 128/41/3 frames (about 2 % with occ4 or more), and
urban frames without a vehicle in the ROI are rare.
"""

from __future__ import annotations

import numpy as np
import pytest

from klane import io as kio
from klane.geometry.labels import rasterize_polylines
from klane.measure.scenes import occlusion_counts, scene_stats, vehicle_in_roi
from klane.sim import SENSORS, build_world, generate, plan_dataset, planned_test_descriptions, simulate_frame, world_rng
from klane.sim.traffic import Vehicle


@pytest.fixture(scope="module")
def planned_1000(tmp_path_factory):
    """description_frames_test.txt of a 1000-frame klane plan (the lines generate writes, without scans)."""
    path = tmp_path_factory.mktemp("plan") / "description_frames_test.txt"
    kio.write_test_descriptions(path, planned_test_descriptions(1000, 0, "klane"))
    return path


@pytest.fixture(scope="module")
def small_tree(tmp_path_factory):
    """A written 30-frame klane tree: two frames of each of the 15 sequences."""
    return generate(tmp_path_factory.mktemp("sim") / "data", frames=30, seed=0, preset="klane", camera=False)


@pytest.fixture(scope="module")
def small_stats(small_tree):
    return scene_stats(small_tree)


@pytest.mark.slow  # ~10.8 s
def test_planned_descriptions_are_what_generate_writes(small_tree):
    written = kio.read_test_descriptions(small_tree / "description_frames_test.txt")
    assert list(written.values()) == planned_test_descriptions(30, 0, "klane")


@pytest.mark.slow  # ~5.9 s
def test_occ4_or_more_in_1_to_5_percent_of_test_frames(planned_1000):
    occ = occlusion_counts(planned_1000)
    test = sum(occ.values())
    assert test >= 450
    share = (occ["occ4"] + occ["occ5"] + occ["occ6"]) / test
    assert 0.01 <= share <= 0.05, occ


@pytest.mark.slow  # a 30-frame klane-preset tree or a 1000-frame plan
def test_occ5_and_occ6_present_in_a_1000_frame_tree(planned_1000):
    occ = occlusion_counts(planned_1000)
    assert occ["occ5"] > 0 and occ["occ6"] > 0, occ
    # Rare, as in K-Lane: most test frames have at most three occluded lines.
    assert occ["occ0"] + occ["occ1"] + occ["occ2"] + occ["occ3"] > 0.9 * sum(occ.values())


@pytest.mark.slow  # ~3.3 s
def test_urban_frames_nearly_always_show_a_vehicle_in_the_roi(small_stats):
    stats = small_stats
    assert stats["urban"]["frames"] >= 15
    assert stats["urban"]["without_vehicle_share"] <= 0.1, stats["urban"]


@pytest.mark.slow  # a 30-frame klane-preset tree or a 1000-frame plan
def test_highway_frames_mostly_show_a_vehicle_in_the_roi(small_stats):
    stats = small_stats
    assert stats["highway"]["frames"] >= 10
    assert stats["highway"]["without_vehicle_share"] <= 0.35, stats["highway"]


@pytest.mark.slow  # ~4.1 s
def test_small_klane_tree_passes_deep_check(small_tree):
    from klane.cli import main

    assert main(["check", str(small_tree), "--deep", "--no-progress"]) == 0


@pytest.mark.slow  # ~0.6 s: renders two scenes
def test_vehicle_detector_sees_a_car_and_nothing_on_an_empty_road():
    """The point-cloud measure behind the vehicle-free shares: a car 25 m ahead counts, an empty road does not."""
    plan = next(p for p in plan_dataset(60, 2, "klane") if p.spec.urban)
    world = build_world(world_rng(2, plan.spec.index), plan.spec)
    world.vehicles = []
    empty = simulate_frame(world, plan, 0, 2, SENSORS["os2-64"], camera=False)
    label = rasterize_polylines(empty.truth.polylines)
    assert not vehicle_in_roi(empty.points, label)
    colour = np.array([0.5, 0.5, 0.52])
    car = Vehicle("car", world.ego_lane, world.ego_s0 + 27.0, world.ego_speed, 4.6, 1.9, 1.5, 0.0, colour, 0.4)
    world.vehicles = [car]
    ahead = simulate_frame(world, plan, 0, 2, SENSORS["os2-64"], camera=False)
    assert vehicle_in_roi(ahead.points, rasterize_polylines(ahead.truth.polylines))
