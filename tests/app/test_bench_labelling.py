"""bench/bench_labelling.py's sighted labeller and its measure: lanes from paint points alone, numbered by the K-Lane
rule, and the saved labels' conf F1 split near (x <= 20 m) and far."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from klane.geometry import labels as L

BENCH = Path(__file__).resolve().parents[2] / "bench" / "bench_labelling.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_labelling", BENCH)
    module = importlib.util.module_from_spec(spec)
    sys.modules["bench_labelling"] = module  # its dataclasses look their module up
    try:
        spec.loader.exec_module(module)
        yield module
    finally:
        sys.modules.pop("bench_labelling", None)


def _paint(ys, rng, x_from=8.0, ring_far=20.0):
    """Dots of painted lines at lateral offsets ``ys``: dense near, on rings every 3 m beyond ``ring_far``; plus
    scattered bright dots."""
    pts = []
    for y in ys:
        x = np.concatenate([np.arange(x_from, ring_far, 0.1), np.arange(ring_far, 46.0, 3.0)])
        pts.append(np.stack([x, y + 0.01 * x + rng.normal(0, 0.02, len(x))], axis=1))
    pts.append(np.stack([rng.uniform(1, 46, 40), rng.uniform(-11, 11, 40)], axis=1))
    return np.concatenate(pts)


def test_the_sighted_labeller_sees_the_painted_lines_and_numbers_them(bench):
    seen = bench.seen_lanes(_paint([5.2, 1.7, -1.8, -5.3], np.random.default_rng(0)))
    assert sorted(seen) == [1, 2, 3, 4]  # 2 / 3: the ego lane's left / right line, then outwards
    for k, y in ((1, 5.2), (2, 1.7), (3, -1.8), (4, -5.3)):
        v = seen[k]
        assert v[:, 0].min() < 1.0 and v[:, 0].max() > 45.0  # on to the near edge; followed over the far rings
        assert np.allclose(np.interp([10, 30, 44], v[:, 0], v[:, 1]), y + 0.01 * np.array([10, 30, 44]), atol=0.1)
    assert bench.seen_lanes(np.random.default_rng(1).uniform([1, -11], [46, 11], (60, 2))) == {}  # noise: no lane


def test_range_counts_split_near_and_far(bench):
    truth = L.rasterize_polylines({2: np.array([[0.5, 1.7], [45.5, 1.7]])})
    near_only = L.rasterize_polylines({2: np.array([[0.5, 1.7], [20.3, 1.7]])})
    counts = bench.range_counts(truth, near_only)
    assert bench.f1_of([counts["near"]]) > 0.99
    tp, _, fn = counts["far"]
    assert tp <= 2 and fn > 60 and bench.f1_of([counts["far"]]) < 0.1  # the far range: missed
    assert bench.f1_of([bench.range_counts(truth, truth)["far"]]) == 1.0
