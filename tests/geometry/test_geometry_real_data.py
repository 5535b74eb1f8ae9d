"""On a real K-Lane tree (KLANE_DATA=/path/to/KLane): our pillar tensor equals the recorder's bev_tensor pickle.

Pillar order is arbitrary in the format, so pillars are compared as a set keyed by their point features.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

pytestmark = pytest.mark.real_data

ROOT = os.environ.get("KLANE_DATA")


def _canonical(pillars: np.ndarray, indices: np.ndarray):
    used = np.flatnonzero(np.abs(pillars).reshape(len(pillars), -1).any(axis=1))
    keys = [tuple(pillars[p, 0].round(5).tolist()) for p in used]
    order = sorted(range(len(used)), key=lambda i: keys[i])
    return pillars[used[order]], indices[used[order]]


@pytest.mark.skipif(not ROOT, reason="set KLANE_DATA to a K-Lane tree")
def test_pillarize_matches_recorded_bev_tensor():
    import klane.io
    from klane import bev

    index = klane.io.DatasetIndex(ROOT)
    frames = [f for f in index.frames if f.has("pc") and f.has("bev_tensor")][:3]
    if not frames:
        pytest.skip("no frame with both pc and bev_tensor")
    for f in frames:
        ours = _canonical(*bev.pillarize(klane.io.read_pcd(f.paths["pc"])))
        theirs = _canonical(*klane.io.read_pillars(f.paths["bev_tensor"]))
        assert ours[0].shape == theirs[0].shape, f"{f.ts}: {len(ours[0])} pillars, recorder has {len(theirs[0])}"
        np.testing.assert_allclose(ours[0], theirs[0], rtol=0, atol=1e-5, err_msg=f.ts)
        np.testing.assert_array_equal(ours[1], theirs[1], err_msg=f.ts)
