"""The camera pane's click rule (klane.geometry.camera.ground_points): a pixel's ray meets the road plane where
project_to_image put the road point, for tilted, rolled and offset cameras; pixels at or above the horizon do not
reach the road."""

from __future__ import annotations

import numpy as np
import pytest

from klane import constants as C
from klane.geometry.camera import Calibration, ground_points, project_to_image

CALIBS = [
    Calibration(fx=300.0, fy=300.0, px=240.0, py=150.0, roll=0.0, pitch=2.0, yaw=0.0, x=0.0, y=0.0, z=-0.3),
    Calibration(fx=1250.0, fy=1240.0, px=960.0, py=600.0, roll=1.5, pitch=-3.0, yaw=2.5, x=-0.4, y=0.2, z=-0.6),
]


@pytest.mark.parametrize("calib", CALIBS)
def test_a_road_point_comes_back_from_its_pixel(calib):
    rng = np.random.default_rng(3)
    xyz = np.stack([rng.uniform(3, 46, 200), rng.uniform(-11.5, 11.5, 200), np.full(200, C.ROAD_Z_M)], axis=1)
    uv, valid = project_to_image(calib, xyz)
    assert valid.all()
    back, ok = ground_points(calib, uv)
    assert ok.all()
    np.testing.assert_allclose(back, xyz, atol=1e-6)


def test_pixels_above_the_horizon_miss_the_road():
    calib = CALIBS[0]
    far = project_to_image(calib, np.array([[1e6, 0.0, C.ROAD_Z_M]]))[0][0]  # the horizon's row at the centre
    uv = np.array([[far[0], far[1] - 5.0], [far[0], far[1] + 5.0], [far[0], -400.0]])
    xyz, ok = ground_points(calib, uv)
    assert ok.tolist() == [False, True, False]
    assert np.isnan(xyz[0]).all() and xyz[1, 0] > 46  # just below the horizon: far ahead
    with pytest.raises(ValueError, match="expected"):
        ground_points(calib, np.zeros((3, 3)))


def test_another_road_height():
    calib = CALIBS[1]
    xyz = np.array([[20.0, 1.0, -1.2]])
    back, ok = ground_points(calib, project_to_image(calib, xyz)[0], z=-1.2)
    assert ok.all() and np.allclose(back, xyz)
    assert not np.allclose(ground_points(calib, project_to_image(calib, xyz)[0])[0], xyz, atol=0.1)
