"""The Label tab's camera pane (static/camera.js) in headless Chromium: large and resizable, zoomed and panned by
wheel, keys and buttons, a click adds a vertex to the selected lane through the ground plane (the same rule as
klane.geometry.camera.ground_points), and `h` fades / hides the polylines on the BEV and the camera."""

from __future__ import annotations

import numpy as np
import pytest

from klane import constants as C
from klane.geometry.camera import ground_points, project_to_image
from tests.app.test_browser import canvas_sum
from tests.app.test_browser_views import goto, open_app
from tests.app.tree import CALIB, TS

pytestmark = pytest.mark.browser


def label_tab(pg) -> None:
    pg.click("#tabs button[data-view=label]")
    pg.select_option("#l-start-from", "none")
    pg.wait_for_function("() => window.klane.cameraPane.fitted", timeout=10000)


def camera_click(pg, uv) -> list[float]:
    """Click the camera pane where image pixel uv is shown; returns the image position the page received."""
    box = pg.locator("#label-camera").bounding_box()
    sx, sy = pg.evaluate("p => window.klane.cameraPane.toScreen(p)", list(map(float, uv)))
    pg.mouse.click(box["x"] + sx, box["y"] + sy)
    return pg.evaluate("window.klane.cameraPane.lastClick")


def lane_metres(pg, k: int) -> list[list[float]]:
    return pg.evaluate(f"(window.klane.editor.lanes[{k}] || []).map(p => window.klane.editor.toMetres(p))")


@pytest.mark.slow  # ~1 s
def test_js_ground_point_matches_python(browser, tree):
    uv = np.array([[240.0, 200.0], [100.0, 290.0], [400.0, 185.0], [240.0, 100.0]])  # the last: above the horizon
    values = CALIB.as_dict()
    with open_app(browser, tree) as pg:
        js = pg.evaluate(
            """async ([c, uv, z]) => { const m = await import('/static/camera.js');
                 return uv.map(([u, v]) => m.groundPoint(c, u, v, z)); }""",
            [values, uv.tolist(), C.ROAD_Z_M],
        )
    xyz, ok = ground_points(CALIB, uv)
    assert [p is not None for p in js] == ok.tolist() == [True, True, True, False]
    np.testing.assert_allclose(np.array([p for p in js if p is not None]), xyz[ok, :2], atol=1e-6)


@pytest.mark.slow  # ~2 s
def test_a_click_on_the_camera_adds_the_road_point_to_the_selected_lane(browser, tree):
    with open_app(browser, tree) as pg:
        goto(pg, TS["train_a"])
        label_tab(pg)
        pg.keyboard.press("0")  # lane 0: empty in this frame, so the click starts it
        targets = [[12.0, 7.5], [30.0, 8.0]]
        for n, (x, y) in enumerate(targets):
            uv = project_to_image(CALIB, np.array([[x, y, C.ROAD_Z_M]]))[0][0]
            pg.click("#cam-fit")
            pg.evaluate(
                "([u, v]) => window.klane.cameraPane.zoomTo(12, ...window.klane.cameraPane.toScreen([u, v]))", list(uv)
            )
            clicked = camera_click(pg, uv)
            pts = lane_metres(pg, 0)
            assert len(pts) == n + 1, pts
            expect = ground_points(CALIB, np.array([clicked]))[0][0, :2]
            got = min(pts, key=lambda p: abs(p[0] - x))
            # the vertex is the clicked pixel's road point, on the BEV pixel's centre (4 cm pixels)
            assert abs(got[0] - expect[0]) <= 0.03 and abs(got[1] - expect[1]) <= 0.03, (got, expect)
            assert abs(got[0] - x) < 0.3 and abs(got[1] - y) < 0.1, (got, x, y)  # and near the projected point
        assert pg.text_content("#l-save") == "Save label *"
        # above the horizon: nothing added, one line says why
        pg.click("#cam-fit")
        horizon = project_to_image(CALIB, np.array([[1e6, 0.0, C.ROAD_Z_M]]))[0][0]
        camera_click(pg, [horizon[0], horizon[1] - 20])
        assert len(lane_metres(pg, 0)) == 2 and "horizon" in pg.text_content("#status")


@pytest.mark.slow  # ~2 s
def test_the_camera_pane_is_large_zooms_pans_and_resizes(browser, tree):
    with open_app(browser, tree) as pg:
        goto(pg, TS["train_a"])
        label_tab(pg)
        box = pg.locator("#label-camera").bounding_box()
        assert box["width"] >= 600 and box["height"] >= 370, box  # was 440 x 275 at 1600 x 1000
        s0 = pg.evaluate("window.klane.cameraPane.view.s")
        pg.mouse.move(box["x"] + 200, box["y"] + 100)
        pg.mouse.wheel(0, -300)
        pg.wait_for_function(f"() => window.klane.cameraPane.view.s > {s0 * 1.2}")
        pg.click("#cam-one")
        assert pg.evaluate("window.klane.cameraPane.view.s") == 1  # full resolution
        pg.keyboard.press("+")
        assert pg.evaluate("window.klane.cameraPane.view.s") == 1.5
        ox = pg.evaluate("window.klane.cameraPane.view.ox")
        pg.keyboard.press("Shift+ArrowLeft")  # pans, does not change the frame
        assert pg.evaluate("window.klane.cameraPane.view.ox") > ox
        assert pg.evaluate("window.klane.S.frame.ts") == TS["train_a"]
        ox = pg.evaluate("window.klane.cameraPane.view.ox")
        pg.mouse.move(box["x"] + 300, box["y"] + 200)
        pg.mouse.down()
        pg.mouse.move(box["x"] + 340, box["y"] + 230, steps=4)
        pg.mouse.up()
        assert pg.evaluate("window.klane.cameraPane.view.ox") == pytest.approx(ox + 40)
        assert lane_metres(pg, 2) and len(lane_metres(pg, 2)) == 2  # a drag pans: no vertex added
        # the splitter gives the camera more width
        split = pg.locator("#label-split").bounding_box()
        pg.mouse.move(split["x"] + 3, split["y"] + 200)
        pg.mouse.down()
        pg.mouse.move(split["x"] - 150, split["y"] + 200, steps=3)
        pg.mouse.up()
        assert pg.locator("#label-camera").bounding_box()["width"] > box["width"] + 100


@pytest.mark.slow  # ~1.5 s
def test_h_fades_then_hides_the_polylines(browser, tree):
    with open_app(browser, tree) as pg:
        goto(pg, TS["train_a"])
        label_tab(pg)
        bev, cam = canvas_sum(pg, "label-canvas"), canvas_sum(pg, "label-camera")
        pg.keyboard.press("h")
        assert pg.evaluate("window.klane.editor.lineAlpha") == 0.25 and "faded" in pg.text_content("#cam-lines")
        faded = canvas_sum(pg, "label-canvas"), canvas_sum(pg, "label-camera")
        pg.keyboard.press("h")
        hidden = canvas_sum(pg, "label-canvas"), canvas_sum(pg, "label-camera")
        assert len({bev, faded[0], hidden[0]}) == 3 and len({cam, faded[1], hidden[1]}) == 3
        pg.evaluate("window.klane.editor.lanes = {}; window.klane.editor.draw(); window.klane.cameraPane.draw()")
        assert (canvas_sum(pg, "label-canvas"), canvas_sum(pg, "label-camera")) == hidden  # hidden: no line at all
        pg.keyboard.press("?")
        assert "faded" in pg.text_content("#keys-help") and "Backspace" in pg.text_content("#keys-help")
