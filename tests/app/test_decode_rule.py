"""The app decodes predictions with the benchmark's rule (klane.io.prediction): conf > 0.5, so a cell at exactly 0.5
is no lane in the shown polylines nor in the per-frame F1 (the app used >= 0.5 before)."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi import testclient as fastapi_testclient

import klane.io
from klane.app.server import create_app
from klane.geometry import labels
from tests.app.tree import TS


class _ConstantPredictor:
    """Predicts the frame's own label with one confidence everywhere on the lanes."""

    name = "constant"
    model = None

    def __init__(self, root, conf: float):
        self.root, self.conf = root, conf

    def predict(self, record) -> dict:
        grid = labels.grid_of(klane.io.read_label(record.paths["label"]))
        return {"conf": np.where(grid != 255, self.conf, 0.0).astype(np.float32), "cls": grid.copy()}


@pytest.mark.parametrize(("conf", "lanes"), [(0.5, False), (np.nextafter(np.float32(0.5), np.float32(1)), True)])
def test_exactly_one_half_is_not_a_lane(tree, conf, lanes):
    client = fastapi_testclient.TestClient(
        create_app(tree, predictor=_ConstantPredictor(tree, conf)), base_url="http://127.0.0.1:8765"
    )
    data = client.get(f"/api/frames/{TS['test_a']}/prediction").json()
    assert bool(data["polylines"]) is lanes
    assert (data["f1"]["conf"] > 0.99) is lanes  # the cls score compares the class maps themselves
