"""A tree from ``klane import-bag``, labelled in the app: every save leaves a bev_image_label in the tool's colours
whose counting by the published tool gives the saved bev_tensor_label, and the published loaders load the frame."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

import klane.io as kio
from klane import constants as C
from klane.bag import ImportConfig, import_bag
from klane.geometry import labels as L
from klane.geometry.bev import bev_image_raster
from tests.app.test_api import client_for, lanes_json
from tests.bag.bags import drive, write_bag
from tests.io.published_loaders import load_every_frame

LANES = {
    1: np.array([[2.0, 5.3], [20.0, 5.2], [44.0, 4.9]]),
    2: np.array([[2.0, 1.8], [23.0, 1.7], [45.0, 1.9]]),
    3: np.array([[2.0, -1.7], [45.0, -1.75]]),
    4: np.array([[2.0, -1.9], [30.0, -1.6], [45.0, -2.2]]),  # 4 cm to 40 cm beside lane 3: shared cells, a crossing
}


@pytest.fixture
def bag_tree(tmp_path):
    bag = write_bag(tmp_path / "d.bag", "ros1", drive(2, n=3000, seed=3))
    import_bag(bag, tmp_path / "KLane", ImportConfig(conditions=("urban", "daylight")))
    return tmp_path / "KLane"


def saved(rec_paths) -> tuple[np.ndarray, np.ndarray]:
    return kio.read_label(rec_paths["label"]), kio.read_bev_image_label(rec_paths["bev_image_label"])


def edit_lane_1(tree, ts: str) -> tuple[np.ndarray, np.ndarray]:
    """Reload the frame in a new app, move lane 1 and save with lanes 2, 3, 4 left as loaded: what was saved."""
    client = client_for(tree)
    body = client.get(f"/api/frames/{ts}/label").json()
    lanes = dict(body["polylines"], **{"1": [[3.0, 6.0], [40.0, 6.5]]})
    res = client.put(
        f"/api/frames/{ts}/label", json={"lanes": lanes, "base_version": body["version"], "unchanged": [2, 3, 4]}
    )
    assert res.status_code == 200, res.text
    return saved(kio.DatasetIndex(tree).frame(ts).paths)


@pytest.mark.slow  # ~0.6 s
def test_import_bag_then_app_saves_keep_label_and_label_image_in_step(bag_tree):
    frames = kio.DatasetIndex(bag_tree).frames
    assert len(frames) == 2 and all(r.split == "unlabelled" for r in frames)
    for rec in frames:  # import-bag writes the released raster of the cloud it wrote
        image, form = kio.read_bev_image(rec.paths["bev_image"])
        assert form == "released" and np.array_equal(image, bev_image_raster(kio.read_pcd(rec.paths["pc"])))
    ts = frames[0].ts
    client = client_for(bag_tree)
    body = client.get(f"/api/frames/{ts}/label").json()
    res = client.put(f"/api/frames/{ts}/label", json={"lanes": lanes_json(LANES), "base_version": body["version"]})
    assert res.status_code == 200, res.text
    paths = kio.DatasetIndex(bag_tree).frame(ts).paths
    label, image = saved(paths)
    assert kio.label_image_form(image) == "released"
    np.testing.assert_array_equal(L.count_label_image(image), label)
    np.testing.assert_array_equal(label, L.rasterize_polylines(LANES))
    assert (label[:, 144 + 3] == 255).sum() > (label[:, :144] == 3).any(axis=1).sum()  # lane 4 took cells of 3
    # Edit lane 1 only; lanes 2, 3, 4 are left as loaded: their pixels stay, the label follows the image.
    new_label, new_image = edit_lane_1(bag_tree, ts)
    np.testing.assert_array_equal(L.count_label_image(new_image), new_label)
    for k in (2, 3, 4):
        colour = C.TOOL_LANE_COLOURS_BGR[k]
        np.testing.assert_array_equal(np.all(new_image == colour, axis=2), np.all(image == colour, axis=2))
    assert len(load_every_frame(bag_tree, "train")) == 1


@pytest.mark.slow  # ~0.6 s
def test_a_save_over_an_older_klane_label_image_writes_the_released_colours(bag_tree):
    ts = kio.DatasetIndex(bag_tree).frames[0].ts
    client = client_for(bag_tree)
    body = client.get(f"/api/frames/{ts}/label").json()
    res = client.put(f"/api/frames/{ts}/label", json={"lanes": lanes_json(LANES), "base_version": body["version"]})
    assert res.status_code == 200, res.text
    paths = kio.DatasetIndex(bag_tree).frame(ts).paths
    image = kio.read_bev_image_label(paths["bev_image_label"])
    old = np.zeros_like(image)  # the same drawing in older klane's colours
    for k in range(6):
        old[np.all(image == C.TOOL_LANE_COLOURS_BGR[k], axis=2)] = C.LEGACY_LABEL_IMAGE_COLOURS_RGB[k]
    paths["bev_image_label"].write_bytes(pickle.dumps(old))
    new_label, new_image = edit_lane_1(bag_tree, ts)
    assert kio.label_image_form(new_image) == "released"
    np.testing.assert_array_equal(L.count_label_image(new_image), new_label)
    for k in (2, 3, 4):  # the older drawing's pixels, remapped
        np.testing.assert_array_equal(
            np.all(new_image == C.TOOL_LANE_COLOURS_BGR[k], axis=2),
            np.all(old == C.LEGACY_LABEL_IMAGE_COLOURS_RGB[k], axis=2),
        )
