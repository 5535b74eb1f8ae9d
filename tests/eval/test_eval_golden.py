"""Golden score on a seeded synthetic split, cross-checked frame by frame against the per-cell reference loop.

Ledger of changes to the pinned numbers (keep one line per change, with the reason):
- initial: conf 74.1724..., cls 60.3233... (12 frames, seed 1234, lanes jittered by -1..1 cells, 2 % noise cells).
- labels rasterised by the published labelling tool's rule (cv2.line LINE_8 and its counting): other cells
  in a few rows, so other predictions: conf 73.6039..., cls 60.1792...
"""

from __future__ import annotations

import numpy as np
import pytest
from test_eval_metrics import reference_counts

from klane import labels as L
from klane import metrics as M


class _Rec:
    def __init__(self, ts, conditions):
        self.ts, self.conditions = ts, conditions


def _split(seed: int = 1234, frames: int = 12):
    rng = np.random.default_rng(seed)
    conds = [("daylight", "urban", "occ0"), ("night", "highway", "curve", "occ1"), ("daylight", "merging", "occ5")]
    items = []
    for f in range(frames):
        lanes = {}
        for k in range(6):
            if rng.random() < 0.2:
                continue
            y0 = 9.0 - 3.6 * k + rng.normal(0, 0.2)
            x = np.linspace(rng.uniform(0, 10), rng.uniform(30, 46), 30)
            lanes[k] = np.stack([x, y0 + rng.normal(0, 0.02) * x + 0.002 * x**2 * rng.choice([-1, 1])], axis=1)
        label = L.rasterize_polylines(lanes)
        grid = L.grid_of(label)
        pred = np.full((144, 144), 255, np.uint8)
        rows, cols = np.nonzero(grid != 255)
        keep = rng.random(len(rows)) < 0.85
        shifted = np.clip(cols[keep] + rng.integers(-1, 2, keep.sum()), 0, 143)
        pred[rows[keep], shifted] = grid[rows[keep], cols[keep]]
        noise = rng.random((144, 144)) < 0.02
        pred[noise] = rng.integers(0, 6, noise.sum())
        conf = np.where(pred != 255, 0.9, 0.1).astype(np.float32)
        items.append((_Rec(f"{f:015d}", conds[f % 3]), label, {"conf": conf, "cls": pred}))
    return items


@pytest.mark.slow  # ~1.0 s
def test_golden_split_score():
    items = _split()
    result = M.score_frames(items)
    for rec, label, pred in items:
        grid = L.grid_of(label)
        for kind, lab, prd in (
            ("conf", (grid != 255).astype(np.uint8), (pred["conf"] > 0.5).astype(np.uint8)),
            ("cls", grid, pred["cls"]),
        ):
            for offset, key in ((True, kind), (False, f"{kind}_strict")):
                tp, fp, fn = reference_counts(lab, prd, kind, offset)
                assert result.per_frame[rec.ts][key] == 2 * tp / (2 * tp + fp + fn + 1e-16)
    assert result.frames == 12
    assert result.total["conf"] == pytest.approx(GOLDEN_CONF, abs=1e-9)
    assert result.total["cls"] == pytest.approx(GOLDEN_CLS, abs=1e-9)
    assert set(result.conditions) == {
        "daylight",
        "night",
        "urban",
        "highway",
        "normal",
        "curve",
        "merging",
        "occ0",
        "occ1",
        "occ5",
        "occ4-6",
    }


# Pinned numbers (see the ledger in the module docstring).
GOLDEN_CONF = 73.60399479451524
GOLDEN_CLS = 60.179265258611416
