"""The ego-motion sidecar (klane.io.poses): round trip, absence, one-line errors, the 2D transforms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from klane.errors import InputError
from klane.io import poses as P


def test_round_trip_and_absent(tmp_path):
    path = tmp_path / P.FILE
    assert P.read_poses(path) is None
    poses = {"000000000100000": (1.5, -2.25, 0.1), "000000000000000": (0.0, 0.0, -3.0)}
    P.write_poses(path, poses, "estimated")
    back = P.read_poses(path)
    assert back.source == "estimated"
    assert list(back) == sorted(poses)  # written in time order
    for ts, pose in poses.items():
        assert back[ts] == pytest.approx(pose, abs=1e-6)


@pytest.mark.parametrize(
    "text, expected",
    [
        ("", "line 1: expected '# klane-ego-poses-1 <source>'"),
        ("# klane-ego-poses-2 sim\n", "line 1"),
        ("# klane-ego-poses-1 sim\n000000000000000 1 2\n", "line 2: expected '<15-digit ts>"),
        ("# klane-ego-poses-1 sim\n00000000000000x 1 2 3\n", "line 2: expected"),
        ("# klane-ego-poses-1 sim\n000000000000000 1 a 3\n", "line 2: x, y, yaw must be numbers"),
        ("# klane-ego-poses-1 sim\n000000000000000 1 nan 3\n", "line 2: x, y, yaw must be finite"),
        ("# klane-ego-poses-1 sim\n000000000000000 1 2 3\n\n000000000000000 1 2 3\n", "line 4: frame"),
    ],
)
def test_bad_file_is_one_line_naming_it(tmp_path, text, expected):
    path = tmp_path / P.FILE
    path.write_text(text)
    with pytest.raises(InputError) as err:
        P.read_poses(path)
    msg = str(err.value)
    assert "\n" not in msg and str(path) in msg and expected in msg


def test_binary_and_folder_are_one_line(tmp_path):
    path = tmp_path / P.FILE
    path.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(InputError, match="not UTF-8"):
        P.read_poses(path)
    path.unlink()
    path.mkdir()
    with pytest.raises(InputError, match=str(path)):
        P.read_poses(path)


def test_relative_pose_moves_points_between_frames():
    rng = np.random.default_rng(0)
    world = rng.uniform(-50, 50, (20, 2))
    a, b = (3.0, -4.0, 0.7), (10.0, 2.0, -2.5)

    def local(pose, xy):  # world -> the lidar frame at ``pose``
        c, s = math.cos(pose[2]), math.sin(pose[2])
        rel = xy - pose[:2]
        return np.stack([rel[:, 0] * c + rel[:, 1] * s, -rel[:, 0] * s + rel[:, 1] * c], axis=1)

    got = P.transform_xy(P.relative_pose(b, a), local(np.array(a), world))
    np.testing.assert_allclose(got, local(np.array(b), world), atol=1e-9)
    np.testing.assert_allclose(P.relative_pose(a, a), np.eye(3), atol=1e-12)
    there_and_back = P.relative_pose(a, b) @ P.relative_pose(b, a)
    np.testing.assert_allclose(there_and_back, np.eye(3), atol=1e-12)
