"""klane.geometry.camera (hand-computed projections) and klane.vis renderers."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from klane.geometry.camera import project_to_image, rotation_from_rpy
from klane.io import Calibration
from klane.vis import draw_lanes_on_camera, lane_colour, overlay_grid, save_png


def calib(**kw):
    values = {"fx": 1000.0, "fy": 1000.0, "px": 960.0, "py": 600.0, "roll": 0.0, "pitch": 0.0, "yaw": 0.0, "x": 0.0}
    values |= {"y": 0.0, "z": 0.0}
    values.update(kw)
    return Calibration(**values)


def test_project_identity_hand_computed():
    uv, valid = project_to_image(calib(), np.array([[10.0, 1.0, -1.5], [-5.0, 0.0, 0.0]]))
    # u = px - fx * y / x = 960 - 100; v = py - fy * z / x = 600 + 150
    np.testing.assert_allclose(uv[0], [860.0, 750.0])
    assert valid.tolist() == [True, False] and np.isnan(uv[1]).all()


def test_project_translation_and_rotation_order():
    uv, _ = project_to_image(calib(x=1.0, y=0.5), np.array([[9.0, 0.0, 0.0]]))
    np.testing.assert_allclose(uv[0], [910.0, 600.0])  # p_c = (10, 0.5, 0)
    # R = Rz(yaw) Ry(pitch) Rx(roll): roll 90 takes (0, 1, 0) to (0, 0, 1), yaw 90 keeps it there.
    # (The other order, Rx Rz, would give (-1, 0, 0).)
    uv, _ = project_to_image(calib(roll=90.0, yaw=90.0, x=10.0), np.array([[0.0, 1.0, 0.0]]))
    np.testing.assert_allclose(uv[0], [960.0, 500.0], atol=1e-9)  # p_c = (10, 0, 1)
    # pitch 90 takes (0, 0, 10) to (10, 0, 0): the image centre.
    uv, _ = project_to_image(calib(pitch=90.0), np.array([[0.0, 0.0, 10.0]]))
    np.testing.assert_allclose(uv[0], [960.0, 600.0], atol=1e-9)
    r = rotation_from_rpy(10, 20, 30)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)


def test_project_image_bounds_and_shape_errors():
    pts = np.array([[10.0, 0.0, 0.0], [10.0, 20.0, 0.0]])  # the second lands at u = -1040
    _, valid = project_to_image(calib(), pts, image_size=(1920, 1200))
    assert valid.tolist() == [True, False]
    with pytest.raises(ValueError, match=r"shape \(3,\), expected \(N, 3\)"):
        project_to_image(calib(), np.zeros(3))


def test_overlay_grid_blocks_and_alpha():
    grid = np.full((144, 144), 255, np.uint8)
    grid[0, 0] = 0
    grid[143, 143] = 3
    bev = np.full((1152, 576, 3), 100, np.uint8)
    out = overlay_grid(bev, grid, alpha=1.0)
    assert (out[:8, :4] == lane_colour(0)).all() and (out[8, 0] == 100).all() and (out[0, 4] == 100).all()
    assert (out[-8:, -4:] == (0, 255, 0)).all()
    half = overlay_grid(bev, grid, alpha=0.5)
    assert tuple(half[0, 0]) == (178, 50, 50)  # (100 + 255) / 2 rounded, 100 / 2
    label = np.concatenate([grid, np.zeros((144, 6), np.uint8)], axis=1)
    np.testing.assert_array_equal(overlay_grid(bev, label), out)
    with pytest.raises(ValueError, match="multiples of 144"):
        overlay_grid(np.zeros((100, 144, 3), np.uint8), grid)


def test_draw_lanes_on_camera_line_and_dots(tmp_path):
    img = np.zeros((1200, 1920, 3), np.uint8)
    # Lane 2 straight ahead at y = 0 on the road (z = -1.5): u = 960, v = 600 + 1500 / x.
    polylines = {2: np.array([[5.0, 0.0], [50.0, 0.0]]), 3: np.array([[-10.0, -1.0], [-5.0, -1.0]])}
    out = draw_lanes_on_camera(img, calib(), polylines, style="line")
    assert tuple(out[700, 960]) == lane_colour(2)  # x = 15 m
    assert tuple(out[500, 960]) == (0, 0, 0)  # above the horizon: nothing
    assert not (out == lane_colour(3)).all(axis=2).any()  # lane 3 is behind the camera
    dots = draw_lanes_on_camera(Image.fromarray(img), calib(), {2: np.array([[10.0, 0.0]])}, style="dots", width=6)
    assert tuple(dots[750, 960]) == lane_colour(2) and tuple(dots[750, 980]) == (0, 0, 0)
    # A segment crossing behind the camera is clipped, not wrapped around.
    crossing = draw_lanes_on_camera(img, calib(), {4: np.array([[-5.0, 0.0], [10.0, 0.0]])})
    assert tuple(crossing[750, 960]) == lane_colour(4)
    path = save_png(tmp_path / "a.png", out)
    np.testing.assert_array_equal(np.asarray(Image.open(path)), out)
    with pytest.raises(ValueError, match="style 'zigzag'"):
        draw_lanes_on_camera(img, calib(), polylines, style="zigzag")


def test_no_torch_import():
    code = "import sys, klane.vis, klane.geometry.camera; assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_lanes_are_drawn_at_the_one_road_height():
    """klane.constants.ROAD_Z_M (the published devkit's z_fix_label, -1.5 m) is the road height every camera drawing
    and the app's page (tests/app) use: a polyline drawn at the default lands where a point at that height projects."""
    import klane.constants as C
    from klane.vis import draw_grid_on_camera

    assert C.ROAD_Z_M == -1.5
    img = np.zeros((1200, 1920, 3), np.uint8)
    line = {2: np.array([[10.0, 1.0], [20.0, 1.0]])}
    drawn = draw_lanes_on_camera(img, calib(), line, style="line")
    assert np.array_equal(drawn, draw_lanes_on_camera(img, calib(), line, z=C.ROAD_Z_M, style="line"))
    assert not np.array_equal(drawn, draw_lanes_on_camera(img, calib(), line, z=-1.55, style="line"))
    grid = np.full((C.GRID_ROWS, C.GRID_COLS), C.BACKGROUND, np.uint8)
    grid[60:100, 60] = 2
    assert np.array_equal(draw_grid_on_camera(img, calib(), grid), draw_grid_on_camera(img, calib(), grid, z=-1.5))
