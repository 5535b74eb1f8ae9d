"""Fixtures of the simulator tests: one small simulated frame per road type, cached for the session."""

from __future__ import annotations

import numpy as np
import pytest

from klane.sim import SENSORS, build_world, plan_dataset, simulate_frame, world_rng


def _frame(seed: int, seq: int, frame: int, preset: str = "klane", frames: int = 60):
    plans = plan_dataset(frames, seed, preset)
    plan = plans[seq]
    world = build_world(world_rng(seed, plan.spec.index), plan.spec)
    return simulate_frame(world, plan, frame, seed, SENSORS["os2-64"], camera=False, keep_scan=True)


@pytest.fixture(scope="session")
def urban_frame():
    return _frame(3, 0, 1)


@pytest.fixture(scope="session")
def highway_frame():
    return _frame(3, 2, 1)


@pytest.fixture(scope="session")
def frames(urban_frame, highway_frame):
    return [urban_frame, highway_frame]


def roi_mask(points: dict, returned: np.ndarray | None = None) -> np.ndarray:
    x, y = points["x"], points["y"]
    m = (x > 0.02) & (x < 46.08) & (np.abs(y) < 11.52)
    return m if returned is None else m & returned
