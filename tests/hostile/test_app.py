"""Hostile input to the web app: files symlinked out of the root, oversized bodies, values of
the wrong type or size, forged Host headers, odd content types, and calibration backups that must never be lost.

Each case asserts the HTTP status, a one-line message, and that every file of the tree is byte-identical afterwards
(unless the request was a valid save).
"""

from __future__ import annotations

import contextlib
import json
import socket
import time

import numpy as np
import pytest
from fastapi import testclient as fastapi_testclient

import klane.io
from tests.app import conftest as app_fixtures
from tests.app.live import live_server
from tests.app.tree import CALIB, TS

LOCAL = "http://127.0.0.1:8765"

# The app tests' small tree, a fresh copy for each test.
_tree_template, tree = app_fixtures._tree_template, app_fixtures.tree


def client_for(root, **kwargs):
    from klane.app.server import create_app

    return fastapi_testclient.TestClient(create_app(root, **kwargs), base_url=LOCAL)


def one_line(res) -> str:
    detail = res.json()["detail"]
    assert isinstance(detail, str) and "\n" not in detail and "Traceback" not in detail, detail
    return detail


def calib_values(**changes) -> dict:
    values = {k: getattr(CALIB, k) for k in ("fx", "fy", "px", "py", "roll", "pitch", "yaw", "x", "y", "z")}
    values.update(changes)
    return values


# -- files that resolve outside the data root -------------------------------------------------------------------


def test_description_symlinked_out_of_the_root_is_not_served(tree, tmp_path):
    secret = tmp_path / "outside" / "description.txt"
    secret.parent.mkdir()
    secret.write_text("highway,night\n")
    desc = tree / "train" / "seq_1" / "description.txt"
    desc.unlink()
    desc.symlink_to(secret)
    client = client_for(tree)
    body = client.get(f"/api/frames/{TS['train_a']}").json()
    assert body["description"] == []
    assert "outside the data root" in body["problems"][0] and "description.txt" in body["problems"][0]
    # its words do not reach the filters either: seq_1's frames are not "highway" frames
    listed = [f["ts"] for f in client.get("/api/frames?cond=highway").json()["frames"]]
    assert TS["train_a"] not in listed and TS["unlabelled"] not in listed


def test_test_descriptions_symlinked_out_of_the_root_are_refused(tree, tmp_path):
    path = tree / "description_frames_test.txt"
    secret = tmp_path / "secret.txt"
    secret.write_bytes(path.read_bytes())
    path.unlink()
    path.symlink_to(secret)
    client = client_for(tree)
    listed = {f["ts"]: f for f in client.get("/api/frames").json()["frames"]}
    assert listed[TS["test_a"]]["conditions"] == [] and listed[TS["test_a"]]["num_lanes"] is None
    assert "outside the data root" in client.get("/api/info").json()["problems"][0]
    detail = client.get(f"/api/frames/{TS['test_a']}").json()
    assert "description_frames_test.txt" in detail["problems"][0]
    res = client.get(f"/api/frames/{TS['test_a']}/conditions")
    assert res.status_code == 403 and "description_frames_test.txt" in one_line(res)
    before = secret.read_bytes()
    res = client.put(
        f"/api/frames/{TS['test_a']}/conditions",
        json={"num_lanes": 2, "conditions": ["occ1"], "base_version": "absent"},
    )
    assert res.status_code == 403 and secret.read_bytes() == before


class PointsReader:
    """A predictor that reads the frame's point cloud (as the heuristic and the networks do)."""

    name = "points-reader"
    model = None

    def predict(self, record):
        klane.io.read_pcd(record.paths["pc"])
        return {"conf": np.zeros((144, 144), np.float32), "cls": np.full((144, 144), 255, np.uint8)}


def test_model_input_symlinked_out_of_the_root_is_not_read(tree, tmp_path):
    rec = klane.io.DatasetIndex(tree).frame(TS["train_a"])
    secret = tmp_path / "secret.pcd"
    secret.write_bytes(rec.paths["pc"].read_bytes())
    rec.paths["pc"].unlink()
    rec.paths["pc"].symlink_to(secret)
    client = client_for(tree, predictor=PointsReader())
    res = client.get(f"/api/frames/{TS['train_a']}/prediction")
    assert res.status_code == 403 and "outside the data root" in one_line(res)
    assert client.get(f"/api/frames/{TS['train_b']}/prediction").status_code == 200


# -- oversized bodies ---------------------------------------------------------------------------------------------


def test_oversized_body_gets_413_and_writes_nothing(snapshot, tree):
    from klane.app.server import MAX_BODY_BYTES

    client = client_for(tree)
    before = snapshot(tree)
    lanes = {"2": [[3.0, 1.0]] * (MAX_BODY_BYTES // 8)}
    res = client.put(f"/api/frames/{TS['unlabelled']}/label", json={"lanes": lanes, "base_version": "absent"})
    assert res.status_code == 413 and "MiB" in one_line(res)

    def chunks():  # no Content-Length: chunked transfer, counted as it arrives
        for _ in range(MAX_BODY_BYTES // 65536 + 2):
            yield b" " * 65536

    res = client.put(
        f"/api/frames/{TS['unlabelled']}/label", content=chunks(), headers={"content-type": "application/json"}
    )
    assert res.status_code == 413
    assert snapshot(tree) == before


def test_oversized_body_is_refused_at_once_and_others_are_served(snapshot, tree):
    """A client announces 50 MB and sends it slowly: the answer (413) comes before the body, and other requests
    are answered meanwhile."""
    import httpx

    from klane.app.server import create_app

    before = snapshot(tree)
    with live_server(create_app(tree)) as url:
        host, port = url.removeprefix("http://").split(":")
        with socket.create_connection((host, int(port)), timeout=10) as sock:
            head = (
                f"PUT /api/sequences/seq_1/calib HTTP/1.1\r\nHost: {host}:{port}\r\n"
                f"Content-Type: application/json\r\nContent-Length: {50 * 1024 * 1024}\r\n\r\n"
            )
            sock.sendall(head.encode() + b'{"values": {')
            assert httpx.get(f"{url}/api/info", timeout=5).status_code == 200
            sock.settimeout(5)
            start = time.monotonic()
            reply = sock.recv(4096).decode("latin-1")
            assert reply.startswith("HTTP/1.1 413"), reply[:200]
            assert time.monotonic() - start < 5
        assert httpx.get(f"{url}/api/info", timeout=5).status_code == 200
    assert snapshot(tree) == before


# -- values of the wrong type or size ------------------------------------------------------------------------------


@pytest.mark.slow  # ~0.6 s
@pytest.mark.parametrize(
    "point",
    [["3.0", 1.0], [3.0, "1.0"], [True, 1.0], [3.0, False], [None, 1.0], [{"x": 3}, 1.0]],
    ids=["x-string", "y-string", "x-true", "y-false", "null", "object"],
)
def test_lane_coordinates_must_be_numbers(snapshot, tree, point):
    client = client_for(tree)
    before = snapshot(tree)
    lanes = {"2": [point, [40.0, 1.0]]}
    res = client.put(f"/api/frames/{TS['unlabelled']}/label", json={"lanes": lanes, "base_version": "absent"})
    assert res.status_code == 422 and "lanes.2" in one_line(res)
    assert client.post("/api/label/preview", json={"lanes": lanes}).status_code == 422
    assert snapshot(tree) == before


def test_integer_coordinates_are_numbers(tree):
    client = client_for(tree)
    res = client.post("/api/label/preview", json={"lanes": {"2": [[3, 1], [40, 1]]}})
    assert res.status_code == 200


@pytest.mark.slow  # ~0.7 s
@pytest.mark.parametrize(
    "changes, words",
    [
        ({"fx": True}, "fx"),
        ({"yaw": "1.5"}, "yaw"),
        ({"x": 1e300}, "x = 1e+300"),
        ({"fx": 1e300}, "fx = 1e+300"),
        ({"pitch": -1e6}, "pitch"),
        ({"px": None}, "px"),
    ],
)
def test_calibration_values_must_be_plausible_numbers(snapshot, tree, changes, words):
    client = client_for(tree)
    before = snapshot(tree)
    version = client.get("/api/sequences/seq_1/calib").json()["version"]
    res = client.put("/api/sequences/seq_1/calib", json={"values": calib_values(**changes), "base_version": version})
    assert res.status_code in (400, 422) and words in one_line(res)
    assert snapshot(tree) == before


@pytest.mark.parametrize("num_lanes", [True, "3", 2.5])
def test_lane_count_must_be_an_integer(snapshot, tree, num_lanes):
    client = client_for(tree)
    before = snapshot(tree)
    version = client.get(f"/api/frames/{TS['test_a']}/conditions").json()["version"]
    body = {"num_lanes": num_lanes, "conditions": ["occ1"], "base_version": version}
    res = client.put(f"/api/frames/{TS['test_a']}/conditions", json=body)
    assert res.status_code == 422 and "num_lanes" in one_line(res)
    assert snapshot(tree) == before


# -- Host and content type ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "host",
    [
        "127.0.0.1:8765@evil.example",
        "evil.example",
        "127.0.0.1.evil.example:8765",
        "localhost:8765:80",
        "127.0.0.1:99999",
        "[::1]evil:8765",
        "",
    ],
)
def test_forged_host_headers_are_refused(tree, host):
    client = client_for(tree)
    res = client.get("/api/info", headers={"Host": host})
    assert res.status_code in (400, 403) and "Host" in one_line(res)


def test_host_check_stays_on_when_listening_on_every_address(tree, monkeypatch):
    from klane.cli import main

    served = []
    monkeypatch.setattr("klane.app.server.bind", lambda host, port: contextlib.nullcontext())
    monkeypatch.setattr("klane.app.server.serve", lambda app, host, port, sock=None: served.append(app))
    assert main(["app", "--data-root", str(tree), "--host", "0.0.0.0", "--allow-host", "lab-pc.example"]) == 0
    app = served[0]
    for base, status in (
        ("http://evil.example:8765", 403),
        ("http://lab-pc.example:8765", 200),
        ("http://LAB-PC.example:8765", 200),
        ("http://127.0.0.1:8765", 200),
    ):
        res = fastapi_testclient.TestClient(app, base_url=base).get("/api/info")
        assert res.status_code == status, base


@pytest.mark.parametrize("allow", ["", "evil.example@x", "a b", "*"])
def test_bad_allow_host_is_a_clear_error(tree, monkeypatch, capsys, allow):
    from klane.cli import main

    monkeypatch.setattr("klane.app.server.bind", lambda host, port: contextlib.nullcontext())
    monkeypatch.setattr("klane.app.server.serve", lambda app, host, port, sock=None: None)
    assert main(["app", "--data-root", str(tree), "--allow-host", allow]) == 2
    err = capsys.readouterr().err
    assert "--allow-host" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "ctype", ["Application/JSON", "APPLICATION/JSON; charset=UTF-8", "application/json;charset=utf-8"]
)
def test_content_type_is_matched_case_insensitively(tree, ctype):
    client = client_for(tree)
    version = client.get("/api/sequences/seq_1/calib").json()["version"]
    body = json.dumps({"values": calib_values(yaw=1.0), "base_version": version})
    res = client.put("/api/sequences/seq_1/calib", content=body, headers={"content-type": ctype})
    assert res.status_code == 200, res.text


# -- calibration backups ----------------------------------------------------------------------------------------


def test_calibration_backups_are_numbered_and_never_overwritten(tree):
    client = client_for(tree)
    path = tree / "train" / "seq_1" / "calib_seq.txt"
    legacy = path.with_name("calib_seq.txt.bak")
    legacy.write_text("an older tool's backup\n")
    texts = [path.read_text()]
    for yaw in (1.0, 2.0, 3.0):
        version = client.get("/api/sequences/seq_1/calib").json()["version"]
        res = client.put("/api/sequences/seq_1/calib", json={"values": calib_values(yaw=yaw), "base_version": version})
        assert res.status_code == 200, res.text
        assert res.json()["backup"] == f"train/seq_1/calib_seq.txt.{len(texts)}.bak"
        texts.append(path.read_text())
    for n in (1, 2, 3):
        assert path.with_name(f"calib_seq.txt.{n}.bak").read_text() == texts[n - 1]
    assert legacy.read_text() == "an older tool's backup\n"
    assert klane.io.read_calib(path).yaw == pytest.approx(3.0)
    # the index does not take the backups for stray files
    assert not [p for p in klane.io.DatasetIndex(tree).problems if "bak" in p.message]
    np.testing.assert_allclose(klane.io.read_calib(path.with_name("calib_seq.txt.1.bak")).as_list(), CALIB.as_list())
