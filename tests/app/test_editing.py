"""Existing labels open as few-point polylines; lanes left as loaded keep their cells when the label is saved."""

from __future__ import annotations

import numpy as np
import pytest

import klane.constants
import klane.io
import klane.labels
from klane.app.editing import editable_polylines, fit_lane, simplify
from klane.geometry import labels as L
from tests.app.test_api import client_for, lanes_json
from tests.app.tree import TS


def curved_lanes() -> dict[int, np.ndarray]:
    x = np.linspace(1.0, 45.0, 200)
    return {
        1: np.stack([x, 5.0 + 0.004 * (x - 10) ** 2], axis=1),
        2: np.stack([x, 1.6 + 2.0 * np.sin(x / 9.0)], axis=1),
        3: np.stack([x, -1.8 - 0.05 * x], axis=1),
        5: np.stack([x[:120], -9.0 + 0.3 * np.cos(x[:120] / 3.0)], axis=1),
    }


def test_lanes_open_with_few_points_close_to_the_cells():
    label = L.rasterize_polylines(curved_lanes())
    polylines, _ = editable_polylines(label)
    full = L.label_to_polylines(label)
    assert sorted(polylines) == sorted(full)
    assert all(len(polylines[k]) <= 16 for k in polylines) and len(polylines[3]) == 2  # lane 3 is straight
    for k, chain in full.items():  # every cell centre within 0.12 m of the polyline
        y = np.interp(chain[:, 0], polylines[k][:, 0], polylines[k][:, 1])
        assert np.abs(y - chain[:, 1]).max() <= 0.12 + 1e-9


def test_straight_chain_gives_two_points():
    xy = np.stack([np.linspace(0.5, 40, 50), np.full(50, 1.76)], axis=1)
    np.testing.assert_allclose(fit_lane(xy), xy[[0, -1]])
    np.testing.assert_array_equal(simplify(xy, 0.04), xy[[0, -1]])


# Lane 4 of a K-Lane-Sim frame (synth seed 11, small preset): its column in each grid row, as steps from column 75.
_STALL_STEPS = (
    "01010101010101001010010100100101001000100100100100010001000100001000100001000010000000000000000000000"
    "000000000000000000000000000001000000000000"
)


def test_a_fitted_knot_off_its_centre_does_not_stall_the_fit():
    # Its least-squares knots miss their own cell centres by more than the tolerance; the fit used to stop refining
    # there and hand back all 144 centres as vertices.
    cols = 75 + np.concatenate([[0], np.cumsum([int(c) for c in _STALL_STEPS])])
    grid = np.full((klane.constants.GRID_ROWS, klane.constants.GRID_COLS), klane.constants.BACKGROUND, np.uint8)
    grid[np.arange(len(cols)), cols] = 4
    chain = L.label_to_polylines(L.label_from_grid(grid))[4]
    vertices = fit_lane(chain)
    assert len(vertices) < 40
    y = np.interp(chain[:, 0], vertices[:, 0], vertices[:, 1])
    assert np.abs(y - chain[:, 1]).max() <= 0.12 + 1e-9


def save(client, ts, body, lanes, unchanged):
    return client.put(
        f"/api/frames/{ts}/label", json={"lanes": lanes, "base_version": body["version"], "unchanged": unchanged}
    )


@pytest.mark.slow  # ~0.6 s
def test_lanes_left_as_loaded_keep_their_cells(tree):
    """A curved label drawn by another tool: the user moves lane 2 only; lanes 1, 3 and 5 keep every cell."""
    ts = TS["train_a"]
    rec = klane.io.DatasetIndex(tree).frame(ts)
    old = L.rasterize_polylines(curved_lanes())
    klane.io.write_label(rec.paths["label"], old, overwrite=True)
    klane.io.write_bev_image_label(rec.paths["bev_image_label"], L.render_label_image(curved_lanes()), overwrite=True)
    client = client_for(tree)
    body = client.get(f"/api/frames/{ts}/label").json()
    assert sorted(body["polylines"]) == ["1", "2", "3", "5"] and body["exact_lanes"] != [1, 2, 3, 5]
    lanes = dict(body["polylines"], **{"2": [[3.0, 0.5], [44.0, 0.5]]})
    res = save(client, ts, body, lanes, [1, 3, 5])
    assert res.status_code == 200, res.text
    new = L.grid_of(klane.io.read_label(rec.paths["label"]))
    for k in (1, 3, 5):
        np.testing.assert_array_equal(new == k, L.grid_of(old) == k)
    np.testing.assert_array_equal(new == 2, L.grid_of(L.rasterize_polylines({2: np.array(lanes["2"])})) == 2)
    image = klane.io.read_bev_image_label(rec.paths["bev_image_label"])
    old_image = L.render_label_image(curved_lanes())
    for k in (1, 3, 5):
        colour = np.array(klane.constants.TOOL_LANE_COLOURS_BGR[k])
        kept = np.all(old_image == colour, axis=2)
        assert kept.sum() > 100  # the lane's pixels, in the tool's colour
        np.testing.assert_array_equal(np.all(image == colour, axis=2), kept)
    np.testing.assert_array_equal(klane.labels.count_label_image(image), klane.io.read_label(rec.paths["label"]))


@pytest.mark.parametrize(
    "unchanged, words", [([4], "not in the current label"), ([7], "out of range"), ([1, 1], "repeated")]
)
def test_bad_unchanged_lanes_are_refused(snapshot, tree, unchanged, words):

    client = client_for(tree)
    ts = TS["test_b"]  # lanes 1, 2, 3
    body = client.get(f"/api/frames/{ts}/label").json()
    before = snapshot(tree)
    res = save(client, ts, body, body["polylines"], unchanged)
    assert res.status_code == 400 and words in res.json()["detail"]
    assert snapshot(tree) == before
    new = client.get(f"/api/frames/{TS['unlabelled']}/label").json()
    res = save(client, TS["unlabelled"], new, lanes_json({2: np.array([[3.0, 1.0], [40.0, 1.0]])}), [2])
    assert res.status_code == 400 and "no label yet" in res.json()["detail"]


def test_label_endpoint_serves_few_points(tree):
    client = client_for(tree)
    body = client.get(f"/api/frames/{TS['train_a']}/label").json()
    label = np.array(body["label"], np.uint8).reshape(144, 150)
    polylines = {int(k): np.array(v) for k, v in body["polylines"].items()}
    assert all(len(v) == 2 for v in polylines.values())  # the tree's lanes are straight
    res = save(client, TS["train_a"], body, body["polylines"], sorted(polylines))
    assert res.status_code == 200
    rec = klane.io.DatasetIndex(tree).frame(TS["train_a"])
    np.testing.assert_array_equal(klane.io.read_label(rec.paths["label"]), label)
