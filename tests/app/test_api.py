"""The app's API through FastAPI's TestClient on a small tree: every endpoint, safety, stale and concurrent saves."""

from __future__ import annotations

import io
import json
import re
import threading

import numpy as np
import pytest
from fastapi import testclient as fastapi_testclient
from PIL import Image

import klane.bev
import klane.constants
import klane.io
import klane.labels
from klane.app.palette import recolour_bev
from klane.app.safety import AppError
from klane.app.validate import check_conditions
from klane.io.text import conditions_problem
from tests.app.tree import CALIB, OTHER_LINE, TS, lane_polylines

LOCAL = "http://127.0.0.1:8765"  # the app answers loopback Host names only


def client_for(root, predictor=None):
    from klane.app.server import create_app

    return fastapi_testclient.TestClient(create_app(root, predictor=predictor), base_url=LOCAL)


@pytest.fixture
def client(tree):
    return client_for(tree)


def lanes_json(polylines) -> dict:
    return {str(k): np.asarray(v).tolist() for k, v in polylines.items()}


def assert_index_agrees(client, root) -> None:
    """The app's frame list after saves equals a fresh scan of the tree."""
    fresh = [
        {
            "ts": r.ts,
            "seq": r.seq,
            "split": r.split,
            "conditions": list(r.conditions),
            "num_lanes": r.num_lanes,
            "files": sorted(r.paths),
        }
        for r in klane.io.DatasetIndex(root).frames
    ]
    assert client.get("/api/frames").json()["frames"] == fresh


# -- browsing -----------------------------------------------------------------------------------------------


def test_page_and_static_files(client):
    page = client.get("/")
    assert page.status_code == 200 and "<canvas" in page.text
    for name in ("app.js", "label.js", "viewer3d.js", "app.css"):
        res = client.get(f"/static/{name}")
        assert res.status_code == 200 and len(res.content) > 100, name
    assert client.get("/static/nothing.js").status_code == 404
    # info and the list's first page come inside the page (one round trip less before the first frame)
    boot = page.text.split('<script id="klane-boot" type="application/json">', 1)[1].split("</script>", 1)[0]
    data = json.loads(boot)
    assert data["info"] == client.get("/api/info").json() and data["page"] == client.get("/api/frames").json()
    # the stylesheet comes inside the page; the scripts are ES modules (no inline script: the CSP allows none):
    # util.js from the head, app.js importing the rest, every one of them preloaded from the head
    assert "/static/app.css" not in page.text and "<script>" not in page.text
    assert "/static/camera.css" not in page.text and ".label-cam {" in page.text  # both stylesheets inside the page
    head = page.text.split("</head>", 1)[0]
    assert '<script type="module" src="/static/util.js">' in head
    assert '<script type="module" src="/static/app.js">' in page.text and page.text.count('<script type="module"') == 2
    names = ["app.js", "draw.js", "forms.js", "keys.js", "label.js", "models.js", "motion.js", "review.js", "start.js"]
    names += ["store.js", "testsplit.js", "viewer3d.js"]
    names += ["calibline.js", "camera.js", "urlstate.js"]  # the calibration line; the camera pane; the URL state
    assert [f'<link rel="modulepreload" href="/static/{n}">' in head for n in names] == [True] * len(names)
    imported = set(re.findall(r'from "\./([\w.]+)"', client.get("/static/app.js").text))
    assert imported == set(names) - {"app.js"} | {"util.js"}
    res = client.get("/static/app.js")
    assert res.status_code == 200 and res.headers["content-type"].startswith("text/javascript")
    # static files are revalidated, not sent again
    res = client.get("/static/app.js")
    assert client.get("/static/app.js", headers={"If-None-Match": res.headers["etag"]}).status_code == 304


def test_info_counts(client):
    info = client.get("/api/info").json()
    assert info["frames"] == 5
    assert info["splits"] == {"train": 2, "test": 2, "unlabelled": 1}
    assert info["sequences"] == ["seq_1", "seq_2"]
    assert info["model"] is None
    assert len(info["lane_colours"]) == 6
    assert info["grid"]["road_z_m"] == klane.constants.ROAD_Z_M  # the page draws lanes where klane.vis does


def test_info_serves_the_one_placeholder_calibration(client):
    """The calibration form starts from the calibration klane import-bag writes without --calib for K-Lane's
    camera: a 90 degree field of view (fx = width / 2), principal point at the centre, camera at the lidar."""
    from klane.bag.tree import nominal_calibration

    served = client.get("/api/info").json()["calib_placeholder"]
    assert served == nominal_calibration(None).as_dict()
    assert served == {
        "fx": 960.0,
        "fy": 960.0,
        "px": 960.0,
        "py": 600.0,
        "roll": 0.0,
        "pitch": 0.0,
        "yaw": 0.0,
        "x": 0.0,
        "y": 0.0,
        "z": 0.0,
    }


@pytest.mark.parametrize(
    "query, expected",
    [
        ("", list(TS.values())),
        ("split=test", [TS["test_a"], TS["test_b"]]),
        ("split=unlabelled", [TS["unlabelled"]]),
        ("seq=seq_1", [TS["train_a"], TS["train_b"], TS["unlabelled"]]),
        ("cond=night", [TS["test_b"]]),  # test frames by their own line, not by seq_2's description
        ("cond=urban", [TS["train_a"], TS["train_b"], TS["unlabelled"]]),  # train frames by description.txt
        ("cond=highway,normal", [TS["test_a"]]),
        ("cond=curve,occ2", [TS["test_b"]]),
        ("split=test&cond=occ0", [TS["test_a"]]),
    ],
)
def test_frame_filters(client, query, expected):
    body = client.get(f"/api/frames?{query}").json()
    assert [f["ts"] for f in body["frames"]] == expected
    assert body["total"] == len(expected)


def test_normal_filter_follows_the_benchmark_rule(tree):
    """The "normal" filter is klane.constants.condition_groups' group: a frame without any condition word (seq_1 loses its
    description.txt) counts in no group, so it is not "normal" (the filter once said it was)."""
    (tree / "train" / "seq_1" / "description.txt").unlink()
    body = client_for(tree).get("/api/frames?cond=normal").json()
    assert [f["ts"] for f in body["frames"]] == [TS["test_a"]]


def test_frame_paging(client):
    page = client.get("/api/frames?offset=3&limit=2").json()
    assert page["total"] == 5 and [f["ts"] for f in page["frames"]] == [TS["test_a"], TS["test_b"]]
    assert client.get("/api/frames?offset=5").json()["frames"] == []
    assert client.get("/api/frames?limit=0").status_code == 422
    assert client.get("/api/frames?limit=100000").status_code == 422


@pytest.mark.parametrize(
    "query, status, words",
    [("cond=sunny", 400, "sunny"), ("split=val", 400, "val"), ("seq=seq_9", 404, "seq_9")],
)
def test_frame_filter_errors(client, query, status, words):
    res = client.get(f"/api/frames?{query}")
    assert res.status_code == status and words in res.json()["detail"]


def test_frame_detail(client):
    body = client.get(f"/api/frames/{TS['test_b']}").json()
    assert body["split"] == "test" and body["seq"] == "seq_2"
    assert body["conditions"] == ["night", "highway", "curve", "occ2"] and body["num_lanes"] == 3
    assert body["description"] == ["highway", "night"]
    assert body["calibration"] == pytest.approx({k: getattr(CALIB, k) for k in body["calibration"]})
    assert set(body["versions"]) == {"label", "calib", "conditions"}
    assert body["label_target"] == f"test/bev_tensor_label_{TS['test_b']}.pickle"
    assert "frontal_img" not in body["files"] and "pc" in body["files"]
    assert client.get("/api/frames/000000000000001").status_code == 404


def decode_png(content: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(content)).convert("RGB"))


def test_bev_png_is_the_labelling_tools_view(client, tree):
    """Default: the published tool's view drawn from the cloud; "grey": its grey levels; a frame without a cloud:
    drawn from its released bev_image raster (approximate); an older klane RGB bev_image: shown as it is."""
    rec = klane.io.DatasetIndex(tree).frame(TS["train_a"])
    res = client.get(f"/api/frames/{TS['train_a']}/bev.png")
    assert res.headers["content-type"] == "image/png"
    view = klane.bev.render_bev_image(klane.io.read_pcd(rec.paths["pc"]))
    np.testing.assert_array_equal(decode_png(res.content), view)
    green_disc = (view[..., 1] > 0) & (view[..., 0] == 0)
    assert green_disc.sum() > 500 and (view[..., 0] > 0).any()  # paint as green discs, faint grey asphalt
    grey = decode_png(client.get(f"/api/frames/{TS['train_a']}/bev.png?style=grey").content)
    np.testing.assert_array_equal(grey, recolour_bev(view))
    bad = client.get(f"/api/frames/{TS['train_a']}/bev.png?style=pink")
    assert bad.status_code == 400 and "style 'pink'; choose from tool, grey" in bad.json()["detail"]
    raster = klane.io.read_bev_image(rec.paths["bev_image"]).image
    rec.paths["pc"].unlink()  # no cloud: the raster is all there is
    nocloud = client_for(tree)
    img = decode_png(nocloud.get(f"/api/frames/{TS['train_a']}/bev.png").content)
    np.testing.assert_array_equal(img, klane.bev.render_bev_view_from_raster(raster))
    old = np.zeros((1152, 576, 3), np.uint8)
    old[100:110, 200:210] = (0, 255, 0)  # an older klane picture: flat band colours
    rec.paths["bev_image"].write_bytes(__import__("pickle").dumps(old))
    img = decode_png(client_for(tree).get(f"/api/frames/{TS['train_a']}/bev.png").content)
    np.testing.assert_array_equal(img, old)


@pytest.mark.slow  # ~1.1 s
def test_grey_style_cannot_be_mistaken_for_lanes(client, tree):
    """The tool's view paints intensity red and green, the colours of lanes 0 and 3: the grey style shows grey
    levels only, and the legend of each style names its bands."""
    lane_colours = {tuple(c) for c in klane.constants.LANE_COLOURS}
    img = decode_png(client.get(f"/api/frames/{TS['train_a']}/bev.png?style=grey").content)
    shown = {tuple(int(v) for v in c) for c in np.unique(img.reshape(-1, 3), axis=0)}
    assert not shown & lane_colours and all(r == g == b for r, g, b in shown)
    styles = client.get("/api/info").json()["palette"]["bev_styles"]
    assert {tuple(b["to"]) for b in styles["grey"]["bands"]} >= shown - {(0, 0, 0)}
    tool = styles["tool"]["bands"]
    assert [b["label"] for b in tool] == [
        "I < 10: grey pixel (asphalt)",
        "10 \u2264 I < 30: red disc, radius 2 px",
        "I \u2265 30: green disc, radius 1 px (paint)",
    ]
    assert tool[1]["to"] == [76, 0, 0] and tool[2]["to"] == [0, 255, 0]  # v = floor(2.56 I) at I = 30 and 100


def test_camera_image(client, tree):
    rec = klane.io.DatasetIndex(tree).frame(TS["train_a"])
    res = client.get(f"/api/frames/{TS['train_a']}/camera.jpg")
    assert res.status_code == 200 and res.content == rec.paths["frontal_img"].read_bytes()
    missing = client.get(f"/api/frames/{TS['train_b']}/camera.jpg")
    assert missing.status_code == 404 and "frontal_img" in missing.json()["detail"]


def test_points_binary(client, tree):
    rec = klane.io.DatasetIndex(tree).frame(TS["train_a"])
    pts = klane.io.read_pcd(rec.paths["pc"])
    keep = (pts["x"] != 0) | (pts["y"] != 0) | (pts["z"] != 0)
    res = client.get(f"/api/frames/{TS['train_a']}/points.bin")
    arr = np.frombuffer(res.content, "<f4").reshape(-1, 4)
    assert int(res.headers["X-Point-Count"]) == len(arr) == keep.sum()
    np.testing.assert_allclose(arr[:, 0], pts["x"][keep], rtol=1e-6)
    np.testing.assert_allclose(arr[:, 3], pts["intensity"][keep], rtol=1e-6)
    few = client.get(f"/api/frames/{TS['train_a']}/points.bin?max_points=100")
    assert len(few.content) == 100 * 16


# -- labels -------------------------------------------------------------------------------------------------


def test_label_get(client, tree):
    rec = klane.io.DatasetIndex(tree).frame(TS["train_a"])
    body = client.get(f"/api/frames/{TS['train_a']}/label").json()
    label = klane.io.read_label(rec.paths["label"])
    assert body["exists"] and body["version"] != "absent"
    np.testing.assert_array_equal(np.array(body["label"]).reshape(144, 150), label)
    assert sorted(body["polylines"]) == ["1", "2", "3", "4"]
    # the polylines are editable: rasterising them again gives the same label
    again = klane.labels.rasterize_polylines({int(k): np.array(v) for k, v in body["polylines"].items()})
    np.testing.assert_array_equal(again, label)
    none = client.get(f"/api/frames/{TS['unlabelled']}/label").json()
    assert not none["exists"] and none["version"] == "absent" and none["polylines"] == {}


def test_label_preview_writes_nothing(snapshot, client, tree):
    before = snapshot(tree)
    lanes = {2: np.array([[3.0, 1.0], [40.0, 2.0]]), 5: np.array([[10.0, -8.0], [30.0, -9.0], [45.0, -9.5]])}
    body = client.post("/api/label/preview", json={"lanes": lanes_json(lanes)}).json()
    np.testing.assert_array_equal(np.array(body["label"]).reshape(144, 150), klane.labels.rasterize_polylines(lanes))
    assert body["problems"] == []
    assert snapshot(tree) == before


def test_save_new_label_on_unlabelled_frame(client, tree):
    ts = TS["unlabelled"]
    lanes = {0: np.array([[5.0, 9.0], [40.0, 9.5]]), 3: np.array([[2.0, -1.0], [20.0, -1.2], [45.0, -1.6]])}
    res = client.put(f"/api/frames/{ts}/label", json={"lanes": lanes_json(lanes), "base_version": "absent"})
    assert res.status_code == 200, res.text
    paths = klane.io.frame_paths(tree, "seq_1", ts, "train")
    assert res.json()["written"] == [
        str(paths["label"].relative_to(tree)),
        str(paths["bev_image_label"].relative_to(tree)),
    ]
    np.testing.assert_array_equal(klane.io.read_label(paths["label"]), klane.labels.rasterize_polylines(lanes))
    np.testing.assert_array_equal(
        klane.io.read_bev_image_label(paths["bev_image_label"]), klane.labels.render_label_image(lanes)
    )
    detail = client.get(f"/api/frames/{ts}").json()
    assert detail["split"] == "train" and detail["versions"]["label"] == res.json()["version"]
    assert_index_agrees(client, tree)
    # a second save based on "absent" is now stale: the label exists
    again = client.put(f"/api/frames/{ts}/label", json={"lanes": {}, "base_version": "absent"})
    assert again.status_code == 409 and "created" in again.json()["detail"]


def test_save_test_label_goes_to_test_folder(client, tree):
    ts = TS["test_b"]
    version = client.get(f"/api/frames/{ts}/label").json()["version"]
    lanes = lane_polylines(0.3)
    res = client.put(f"/api/frames/{ts}/label", json={"lanes": lanes_json(lanes), "base_version": version})
    assert res.status_code == 200, res.text
    assert res.json()["written"][0] == f"test/bev_tensor_label_{ts}.pickle"
    assert_index_agrees(client, tree)
    np.testing.assert_array_equal(
        klane.io.read_label(tree / "test" / f"bev_tensor_label_{ts}.pickle"), klane.labels.rasterize_polylines(lanes)
    )
    assert not (tree / "train" / "seq_2" / "bev_tensor_label" / f"bev_tensor_label_{ts}.pickle").exists()


def test_overwrite_label_needs_the_current_version(snapshot, client, tree):
    ts = TS["train_a"]
    first = client.get(f"/api/frames/{ts}/label").json()["version"]
    before = snapshot(tree)
    stale = client.put(f"/api/frames/{ts}/label", json={"lanes": {}, "base_version": "0" * 24})
    assert stale.status_code == 409 and "changed since you loaded it" in stale.json()["detail"]
    assert snapshot(tree) == before
    lanes = {2: np.array([[3.0, 1.5], [44.0, 1.5]])}
    ok = client.put(f"/api/frames/{ts}/label", json={"lanes": lanes_json(lanes), "base_version": first})
    assert ok.status_code == 200
    # the first version is stale now (e.g. a second tab that loaded the frame before)
    late = client.put(f"/api/frames/{ts}/label", json={"lanes": {}, "base_version": first})
    assert late.status_code == 409
    rec = klane.io.DatasetIndex(tree).frame(ts)
    np.testing.assert_array_equal(klane.io.read_label(rec.paths["label"]), klane.labels.rasterize_polylines(lanes))


@pytest.mark.parametrize(
    "lanes, words",
    [
        ({"6": [[3.0, 1.0], [40.0, 1.0]]}, "out of range"),
        ({"-1": [[3.0, 1.0], [40.0, 1.0]]}, "out of range"),
        ({"left": [[3.0, 1.0], [40.0, 1.0]]}, "not an integer"),
        ({"2": [[3.0, 1.0]]}, "at least 2 points"),
        ({"2": [[3.0, 1.0], [60.0, 1.0]]}, "outside the ROI"),
        ({"2": [[3.0, 1.0, 0.0], [40.0, 1.0, 0.0]]}, "[x, y]"),
    ],
)
def test_invalid_label_input_writes_nothing(snapshot, client, tree, lanes, words):
    before = snapshot(tree)
    res = client.put(f"/api/frames/{TS['unlabelled']}/label", json={"lanes": lanes, "base_version": "absent"})
    assert res.status_code == 400 and words in res.json()["detail"]
    assert client.post("/api/label/preview", json={"lanes": lanes}).status_code == 400
    assert snapshot(tree) == before


def test_nan_coordinates_refused(snapshot, client, tree):
    before = snapshot(tree)
    body = '{"lanes": {"2": [[NaN, 1.0], [30.0, 1.0]]}, "base_version": "absent"}'
    res = client.put(
        f"/api/frames/{TS['unlabelled']}/label", content=body, headers={"content-type": "application/json"}
    )
    assert res.status_code in (400, 422) and "finite" in res.json()["detail"]
    assert snapshot(tree) == before


def test_missing_base_version_refused(snapshot, client, tree):
    before = snapshot(tree)
    res = client.put(f"/api/frames/{TS['unlabelled']}/label", json={"lanes": {}})
    assert res.status_code == 422 and "base_version" in res.json()["detail"]
    assert snapshot(tree) == before


# -- calibration --------------------------------------------------------------------------------------------


def calib_values(**changes) -> dict:
    values = {k: getattr(CALIB, k) for k in ("fx", "fy", "px", "py", "roll", "pitch", "yaw", "x", "y", "z")}
    values.update(changes)
    return values


def test_calibration_get_and_save_with_backup(client, tree):
    path = tree / "train" / "seq_1" / "calib_seq.txt"
    old_text = path.read_text()
    got = client.get("/api/sequences/seq_1/calib").json()
    assert got["exists"] and got["values"] == pytest.approx(calib_values())
    res = client.put(
        "/api/sequences/seq_1/calib", json={"values": calib_values(yaw=1.25, z=-0.5), "base_version": got["version"]}
    )
    assert res.status_code == 200, res.text
    calib = klane.io.read_calib(path)
    assert calib.yaw == pytest.approx(1.25) and calib.z == pytest.approx(-0.5) and calib.fx == pytest.approx(300)
    assert (path.parent / "calib_seq.txt.1.bak").read_text() == old_text
    assert client.get("/api/sequences/seq_1/calib").json()["version"] == res.json()["version"]
    stale = client.put("/api/sequences/seq_1/calib", json={"values": calib_values(), "base_version": got["version"]})
    assert stale.status_code == 409
    assert klane.io.read_calib(path).yaw == pytest.approx(1.25)
    # the other sequence is untouched
    assert klane.io.read_calib(tree / "train" / "seq_2" / "calib_seq.txt") == CALIB


@pytest.mark.parametrize(
    "values, words",
    [
        (calib_values(fx=-5.0), "positive"),
        ({k: v for k, v in calib_values().items() if k != "yaw"}, "missing ['yaw']"),
        (dict(calib_values(), skew=0.0), "unknown ['skew']"),
    ],
)
def test_invalid_calibration_writes_nothing(snapshot, client, tree, values, words):
    before = snapshot(tree)
    version = client.get("/api/sequences/seq_1/calib").json()["version"]
    res = client.put("/api/sequences/seq_1/calib", json={"values": values, "base_version": version})
    assert res.status_code == 400 and words in res.json()["detail"]
    assert snapshot(tree) == before


def test_nan_calibration_refused(snapshot, client, tree):
    before = snapshot(tree)
    version = client.get("/api/sequences/seq_1/calib").json()["version"]
    text = json.dumps({"values": calib_values(), "base_version": version}).replace('"pitch": 2.0', '"pitch": NaN')
    assert "NaN" in text
    res = client.put("/api/sequences/seq_1/calib", content=text, headers={"content-type": "application/json"})
    assert res.status_code == 400 and "pitch" in res.json()["detail"]
    # JSON.stringify(NaN) is null in a browser
    res = client.put(
        "/api/sequences/seq_1/calib", content=text.replace("NaN", "null"), headers={"content-type": "application/json"}
    )
    assert res.status_code == 422
    assert snapshot(tree) == before
    assert client.get("/api/sequences/seq_9/calib").status_code == 404


# -- conditions ---------------------------------------------------------------------------------------------


def test_conditions_update_one_line(client, tree):
    path = tree / "description_frames_test.txt"
    before = path.read_text().splitlines()
    ts = TS["test_a"]
    got = client.get(f"/api/frames/{ts}/conditions").json()
    assert got["is_test"] and got["exists"] and got["conditions"] == ["daylight", "highway", "occ0"]
    res = client.put(
        f"/api/frames/{ts}/conditions",
        json={"num_lanes": 5, "conditions": ["merging", "night", "occ3", "urban"], "base_version": got["version"]},
    )
    assert res.status_code == 200, res.text
    after = path.read_text().splitlines()
    assert after[1:] == before[1:] and after[1] == OTHER_LINE
    desc = klane.io.read_test_descriptions(path)[ts]
    assert desc.num_lanes == 5 and set(desc.conditions) == {"night", "urban", "merging", "occ3"}
    detail = client.get(f"/api/frames/{ts}").json()
    assert detail["num_lanes"] == 5 and "merging" in detail["conditions"]
    assert [f["ts"] for f in client.get("/api/frames?cond=merging").json()["frames"]] == [ts]
    assert_index_agrees(client, tree)
    stale = client.put(
        f"/api/frames/{ts}/conditions", json={"num_lanes": 4, "conditions": ["occ0"], "base_version": got["version"]}
    )
    assert stale.status_code == 409


@pytest.mark.parametrize(
    "words, lanes, editing_problem",
    [
        (("daylight", "night", "occ0"), 4, "conditions daylight and night exclude each other; choose one"),
        (("urban", "highway", "occ1"), 4, "conditions urban and highway exclude each other; choose one"),
        (("lightcurve", "curve", "occ2"), 4, "conditions lightcurve and curve exclude each other; choose one"),
        (("urban", "occ0"), 13, "number of lanes 13 out of range; expected 0..12"),
    ],
)
def test_conditions_rule_is_klane_io_s_read_and_edit(tmp_path, words, lanes, editing_problem):
    """One rule: a file may hold what the published tool's check boxes allowed (klane reads it), klane's editor
    writes at most one word of each exclusive group and at most 12 lanes (the app answers with the same text)."""
    path = tmp_path / "description_frames_test.txt"
    path.write_text(f"{TS['test_a']}, {lanes}, {', '.join(words)}")
    assert klane.io.read_test_descriptions(path)[TS["test_a"]].conditions == words
    assert conditions_problem(words, lanes) is None
    assert conditions_problem(words, lanes, editing=True) == editing_problem
    with pytest.raises(AppError) as err:
        check_conditions(list(words), lanes)
    assert err.value.message == editing_problem


@pytest.mark.slow  # ~0.8 s
@pytest.mark.parametrize(
    "conditions, num_lanes, words",
    [
        (["daylight", "foggy", "occ0"], 4, "foggy"),
        (["daylight", "occ0", "occ1"], 4, "occ0..occ6"),
        (["daylight", "highway"], 4, "occ0..occ6"),
        (["daylight", "night", "occ0"], 4, "exclude"),
        (["lightcurve", "curve", "occ0"], 4, "exclude"),
        (["occ0", "occ0"], 4, "repeated"),
        (["occ0"], -1, "number of lanes"),
        (["occ0"], 13, "expected 0..12"),
    ],
)
def test_invalid_conditions_write_nothing(snapshot, client, tree, conditions, num_lanes, words):
    before = snapshot(tree)
    version = client.get(f"/api/frames/{TS['test_a']}/conditions").json()["version"]
    res = client.put(
        f"/api/frames/{TS['test_a']}/conditions",
        json={"num_lanes": num_lanes, "conditions": conditions, "base_version": version},
    )
    assert res.status_code == 400 and words in res.json()["detail"]
    assert snapshot(tree) == before


def test_conditions_only_for_test_frames(snapshot, client, tree):
    before = snapshot(tree)
    res = client.put(
        f"/api/frames/{TS['train_a']}/conditions",
        json={"num_lanes": 4, "conditions": ["occ0"], "base_version": "absent"},
    )
    assert res.status_code == 400 and "test frames" in res.json()["detail"]
    assert snapshot(tree) == before
    res = client.put(
        f"/api/frames/{TS['unlabelled']}/conditions",
        json={"num_lanes": 4, "conditions": ["occ0"], "base_version": "absent"},
    )
    assert res.status_code == 400 and "is an unlabelled frame" in res.json()["detail"]


# -- safety -------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "url",
    [
        "/api/frames/..%2F..%2Fetc%2Fpasswd/bev.png",
        "/api/frames/%2Fetc%2Fpasswd/label",
        "/api/frames/../../etc/passwd",
        "/api/sequences/..%2Fseq_1/calib",
        "/api/sequences/%2Fetc/calib",
        "/static/..%2Fapi.py",
        "/static/%2Fetc%2Fpasswd",
    ],
)
def test_traversal_refused(client, url):
    res = client.get(url)
    assert 400 <= res.status_code < 500 and "root:" not in res.text


def test_symlink_out_of_root_refused(tree, tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    secret = outside / "secret.pcd"
    rec = klane.io.DatasetIndex(tree).frame(TS["train_a"])
    secret.write_bytes(rec.paths["pc"].read_bytes())
    rec.paths["pc"].unlink()
    rec.paths["pc"].symlink_to(secret)
    # a whole sequence folder that lives outside the root
    (outside / "seq_3").mkdir()
    (tree / "train" / "seq_3").symlink_to(outside / "seq_3", target_is_directory=True)
    client = client_for(tree)
    res = client.get(f"/api/frames/{TS['train_a']}/points.bin")
    assert res.status_code == 403 and "outside the data root" in res.json()["detail"]
    bev = client.get(f"/api/frames/{TS['train_a']}/bev.png")  # the view is drawn from the cloud
    assert bev.status_code == 403 and "outside the data root" in bev.json()["detail"]
    body = client.get("/api/sequences/seq_3/calib")
    assert body.status_code == 403
    res = client.put("/api/sequences/seq_3/calib", json={"values": calib_values(), "base_version": "absent"})
    assert res.status_code == 403 and list(outside.glob("seq_3/*")) == []


def test_writes_need_json_from_the_same_origin(snapshot, client, tree):
    before = snapshot(tree)
    version = client.get("/api/sequences/seq_1/calib").json()["version"]
    body = {"values": calib_values(yaw=3.0), "base_version": version}
    res = client.put("/api/sequences/seq_1/calib", json=body, headers={"Origin": "http://evil.example"})
    assert res.status_code == 403
    res = client.put("/api/sequences/seq_1/calib", content=json.dumps(body), headers={"content-type": "text/plain"})
    assert res.status_code == 415
    assert snapshot(tree) == before
    ok = client.put("/api/sequences/seq_1/calib", json=body, headers={"Origin": LOCAL})
    assert ok.status_code == 200


@pytest.mark.parametrize("kind", ["label", "calib", "conditions"])
def test_concurrent_saves_exactly_one_wins(tree, kind):
    client = client_for(tree)
    ts = TS["test_a"]
    if kind == "label":
        url, version = f"/api/frames/{ts}/label", client.get(f"/api/frames/{ts}/label").json()["version"]
        bodies = [{"lanes": lanes_json({2: np.array([[3.0, y], [40.0, y]])}), "base_version": version} for y in (1, 2)]
    elif kind == "calib":
        url, version = "/api/sequences/seq_2/calib", client.get("/api/sequences/seq_2/calib").json()["version"]
        bodies = [{"values": calib_values(yaw=y), "base_version": version} for y in (1.0, 2.0)]
    else:
        url, version = f"/api/frames/{ts}/conditions", client.get(f"/api/frames/{ts}/conditions").json()["version"]
        bodies = [{"num_lanes": n, "conditions": ["occ1"], "base_version": version} for n in (2, 3)]
    for round_ in range(3):
        if kind == "conditions":  # a line's version is its text: each round writes new text
            for i, b in enumerate(bodies):
                b["num_lanes"] = 2 * round_ + i + 1
        barrier = threading.Barrier(2)
        results = [None, None]

        def save(i, barrier=barrier, results=results):
            barrier.wait()
            results[i] = client.put(url, json=bodies[i])

        threads = [threading.Thread(target=save, args=(i,)) for i in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        codes = sorted(r.status_code for r in results)
        assert codes == [200, 409], [r.text for r in results]
        winner = next(r for r in results if r.status_code == 200).json()
        for b in bodies:
            b["base_version"] = winner["version"]


# -- prediction and explain ---------------------------------------------------------------------------------


class LabelEcho:
    """A fake predictor that predicts the frame's label (cls shifted one column right when ``shift``)."""

    name = "label-echo"
    model = None

    def __init__(self, shift: int = 0):
        self.shift = shift
        self.calls = 0

    def predict(self, record):
        self.calls += 1
        if not record.has("label"):
            raise FileNotFoundError(f"frame {record.ts}: no label to echo")
        label = klane.io.read_label(record.paths["label"])
        grid = np.roll(klane.labels.grid_of(label), self.shift, axis=1)
        return {"conf": (grid != 255).astype(np.float32), "cls": grid}


def test_prediction_and_f1(tree):
    import klane.metrics

    perfect = client_for(tree, LabelEcho()).get(f"/api/frames/{TS['train_a']}/prediction").json()
    assert perfect["f1"] == {"conf": pytest.approx(1.0), "cls": pytest.approx(1.0)}
    assert sorted(perfect["polylines"]) == ["1", "2", "3", "4"]
    echo = LabelEcho(shift=3)
    client = client_for(tree, echo)
    body = client.get(f"/api/frames/{TS['train_a']}/prediction").json()
    label = klane.io.read_label(klane.io.DatasetIndex(tree).frame(TS["train_a"]).paths["label"])
    pred = np.roll(klane.labels.grid_of(label), 3, axis=1)
    expected = klane.metrics.frame_f1(klane.labels.conf_of(label), (pred != 255).astype(np.uint8), "conf", True)
    assert body["f1"]["conf"] == pytest.approx(expected) and body["f1"]["conf"] < 1.0
    assert np.array_equal(np.array(body["cls"]).reshape(144, 144), pred)
    assert body["model"] == "label-echo" and client.get("/api/info").json()["model"]["name"] == "label-echo"
    client.get(f"/api/frames/{TS['train_a']}/prediction")
    assert echo.calls == 1  # cached
    assert client.get(f"/api/frames/{TS['unlabelled']}/prediction").status_code == 422  # no label to echo


def test_no_model(client):
    res = client.get(f"/api/frames/{TS['train_a']}/prediction")
    assert res.status_code == 404 and "--ckpt" in res.json()["detail"]
    res = client.get(f"/api/frames/{TS['train_a']}/explain?row=10&col=20")
    assert res.status_code == 404 and "--ckpt" in res.json()["detail"]
    assert client.get(f"/api/frames/{TS['train_a']}/explain?row=500&col=20").status_code == 422


@pytest.mark.slow
def test_heuristic_predictor(tree):
    pytest.importorskip("klane.heuristic")
    from klane.app.predict import heuristic_predictor

    client = client_for(tree, heuristic_predictor())
    body = client.get(f"/api/frames/{TS['train_a']}/prediction").json()
    assert len(body["conf"]) == len(body["cls"]) == 144 * 144
    assert 0.0 <= body["f1"]["conf"] <= 1.0


def test_allowed_hosts(tree):
    from klane.app.server import LOOPBACK_HOSTS, create_app

    app = create_app(tree, allowed_hosts=LOOPBACK_HOSTS)
    for base in ("http://127.0.0.1:8765", "http://localhost:8765", "http://[::1]:8765"):
        assert fastapi_testclient.TestClient(app, base_url=base).get("/api/info").status_code == 200, base
    res = fastapi_testclient.TestClient(app, base_url="http://evil.example:8765").get("/api/info")
    assert res.status_code == 403 and "Host" in res.json()["detail"]


def test_new_calibration_file(tree):
    path = tree / "train" / "seq_2" / "calib_seq.txt"
    path.unlink()
    client = client_for(tree)
    got = client.get("/api/sequences/seq_2/calib").json()
    assert not got["exists"] and got["version"] == "absent" and got["values"] is None
    assert client.get(f"/api/frames/{TS['test_a']}").json()["calibration"] is None
    res = client.put("/api/sequences/seq_2/calib", json={"values": calib_values(), "base_version": "absent"})
    assert res.status_code == 200
    assert klane.io.read_calib(path) == CALIB and not path.with_name("calib_seq.txt.1.bak").exists()


def test_test_label_without_raw_files(snapshot, tree):
    ts = "000003000000000"
    label = klane.labels.rasterize_polylines(lane_polylines())
    klane.io.write_label(tree / "test" / f"bev_tensor_label_{ts}.pickle", label)
    client = client_for(tree)
    detail = client.get(f"/api/frames/{ts}").json()
    assert detail["seq"] == "" and detail["calibration"] is None and detail["files"] == ["label"]
    assert client.get(f"/api/frames/{ts}/bev.png").status_code == 404
    assert client.get(f"/api/frames/{ts}/points.bin").status_code == 404
    body = client.get(f"/api/frames/{ts}/label").json()
    np.testing.assert_array_equal(np.array(body["label"]).reshape(144, 150), label)
    before = snapshot(tree)
    res = client.put(f"/api/frames/{ts}/label", json={"lanes": body["polylines"], "base_version": body["version"]})
    assert res.status_code == 400 and "no sequence" in res.json()["detail"]
    assert snapshot(tree) == before
