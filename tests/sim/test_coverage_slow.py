"""Slow: a 200-frame klane-preset tree covers every condition word and passes klane check."""

from __future__ import annotations

import collections

import pytest


@pytest.mark.slow
def test_200_frames_cover_every_condition(tmp_path):
    from klane.cli import main
    from klane.io import DatasetIndex
    from klane.sim import generate

    out = generate(tmp_path / "sim", frames=200, seed=0, preset="klane", camera=False, workers=2)
    assert main(["check", str(out), "--no-progress"]) == 0
    index = DatasetIndex(out)
    assert len(index.frames) == 200
    assert len(index.sequences) == 15
    test = index.split("test")
    assert 80 <= len(test) <= 120
    words = collections.Counter(w for rec in test for w in rec.conditions)
    for w in ("daylight", "night", "urban", "highway", "lightcurve", "curve", "merging", "occ0", "occ1", "occ2"):
        assert words[w] > 0, (w, words)
    assert sum(words[f"occ{i}"] for i in range(1, 7)) >= 20
    normal = sum(1 for rec in test if not {"lightcurve", "curve", "merging"} & set(rec.conditions))
    assert normal > 0
