"""Fixtures of the heuristic tests (helpers live in heuristic_clouds.py)."""

from __future__ import annotations

import numpy as np
import pytest
from heuristic_clouds import line_polylines, paint, ring_ground


@pytest.fixture
def road(rng) -> np.ndarray:
    """A clean straight road: four painted lines on a ring-sampled flat ground."""
    return paint(ring_ground(rng))


@pytest.fixture
def road_label():
    """Label grid (144, 144) of the four lines over the whole ROI length."""
    from klane import labels

    return labels.grid_of(labels.rasterize_polylines(line_polylines()))
