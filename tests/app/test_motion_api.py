"""The ego-motion endpoints: the transform between two frames and the accumulated BEV (klane.app.motion)."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from klane.io.poses import poses_path
from tests.app.drive_tree import SEQ, build_drive, lanes_in_frame, pose, ts_of
from tests.app.test_api import client_for


@pytest.fixture
def drive(tmp_path):
    return build_drive(tmp_path / "KLane")


def _green(png: bytes) -> np.ndarray:
    """(row, col) of the labelling view's paint discs (green)."""
    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    return np.argwhere((rgb[..., 1] > 100) & (rgb[..., 0] < 60))


def _off_lines(cells: np.ndarray, k: int) -> float:
    """The share of paint pixels farther than 3 px (12 cm) from frame k's lines."""
    lines = lanes_in_frame(pose(k))
    x = (1151 - cells[:, 0] + 0.5) * 0.04
    y = (575 - cells[:, 1] + 0.5) * 0.04 - 11.52
    dist = np.full(len(cells), np.inf)
    for pts in lines.values():
        dist = np.minimum(dist, np.abs(y - np.interp(x, pts[:, 0], pts[:, 1])))
    return float(np.mean(dist > 0.12))


def test_ego_transform_between_two_frames(drive):
    client = client_for(drive)
    r = client.get(f"/api/frames/{ts_of(3)}/ego", params={"from": ts_of(1)})
    assert r.status_code == 200, r.text
    m = np.array(r.json()["matrix"])
    # a world point seen from frame 1, moved by the matrix, is where frame 3 sees it
    p1, p3 = pose(1), pose(3)
    world = np.array([30.0, 2.0])

    def local(p, w):
        c, s = np.cos(p[2]), np.sin(p[2])
        d = w - np.array(p[:2])
        return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])

    np.testing.assert_allclose(m[:2, :2] @ local(p1, world) + m[:2, 2], local(p3, world), atol=1e-6)


def test_accumulated_bev_draws_the_far_paint_as_lines(drive):
    client = client_for(drive)
    one = client.get(f"/api/frames/{ts_of(2)}/bev_accum.png", params={"n": 0})
    many = client.get(f"/api/frames/{ts_of(2)}/bev_accum.png", params={"n": 2})
    assert one.status_code == many.status_code == 200
    assert one.headers["X-Frames"] == "1" and many.headers["X-Frames"] == "5"
    g1, g5 = _green(one.content), _green(many.content)
    assert len(g5) > 2.5 * len(g1)  # the neighbours' dashes fill the gaps
    assert _off_lines(g5, 2) < 0.02  # registered: on the frame's own lines (unregistered: 0.3 m a frame sideways)
    plain = client.get(f"/api/frames/{ts_of(2)}/bev.png").content
    assert len(_green(plain)) == len(g1)  # n=0 is the frame's own view


def test_without_poses_and_bad_requests_one_line(tmp_path):
    root = build_drive(tmp_path / "KLane", poses=False)
    client = client_for(root)
    r = client.get(f"/api/frames/{ts_of(1)}/bev_accum.png")
    assert r.status_code == 404 and "no ego motion" in r.json()["detail"]
    assert "train/seq_1/.klane-ego-poses.txt" in r.json()["detail"]
    poses_path(root, SEQ).write_text("# klane-ego-poses-1 sim\n000010000000000 1 2\n")
    r = client.get(f"/api/frames/{ts_of(1)}/bev_accum.png")
    assert r.status_code == 422 and "line 2" in r.json()["detail"]
    build_drive(tmp_path / "K2")
    client = client_for(tmp_path / "K2")
    for params in ({"n": 11}, {"n": -1}, {"style": "pink"}):
        r = client.get(f"/api/frames/{ts_of(1)}/bev_accum.png", params=params)
        assert r.status_code == 400 and "\n" not in r.json()["detail"], params
