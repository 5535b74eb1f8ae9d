"""End-to-end tests of the app in headless Chromium (Debian's package, driven by Playwright; no download).

Skipped when /usr/bin/chromium or playwright is missing, unless CI is set (then they fail).
"""

from __future__ import annotations

import contextlib

import numpy as np
import pytest

import klane.io
import klane.labels
from tests.app.live import live_server
from tests.app.tree import CALIB, OTHER_LINE, TS

pytestmark = pytest.mark.browser

ORDER = list(TS.values())  # index order of the small tree


@contextlib.contextmanager
def app_page(browser, root, first_ts: str):
    """The app on ``root`` in a 1400 x 900 page, at frame ``first_ts``; no page error may occur."""
    from klane.app.server import create_app

    errors: list[str] = []
    with live_server(create_app(root)) as url:
        ctx = browser.new_context(viewport={"width": 1400, "height": 900})
        pg = ctx.new_page()
        pg.on("pageerror", lambda e: errors.append(str(e)))
        pg.goto(url)
        pg.wait_for_selector("body[data-ready='1']", timeout=15000)
        wait_frame(pg, first_ts)
        yield pg
        ctx.close()
    assert errors == [], errors


@pytest.fixture
def page(browser, tree):
    with app_page(browser, tree, ORDER[0]) as pg:
        yield pg


def wait_frame(pg, ts: str) -> None:
    pg.wait_for_function(
        "ts => window.klane.S.frame && window.klane.S.frame.ts === ts && !window.klane.S.camPending",
        arg=ts,
        timeout=10000,
    )


def canvas_sum(pg, cid: str) -> int:
    return pg.evaluate(
        """id => { const c = document.getElementById(id), g = c.getContext('2d');
                   const d = g.getImageData(0, 0, c.width, c.height).data; let s = 0;
                   for (let i = 0; i < d.length; i += 4) s += d[i] * 3 + d[i + 1] * 5 + d[i + 2] * 7; return s; }""",
        cid,
    )


def wait_status(pg, text: str) -> str:
    pg.wait_for_function("t => document.getElementById('status').textContent.includes(t)", arg=text, timeout=10000)
    return pg.text_content("#status")


@pytest.mark.slow  # ~2.5 s
def test_browse_keyboard_filters_and_overlays(page):
    assert page.locator("#frame-list li").count() == 5
    page.keyboard.press("ArrowRight")
    wait_frame(page, ORDER[1])
    page.keyboard.press("j")
    wait_frame(page, ORDER[2])
    page.keyboard.press("ArrowLeft")
    wait_frame(page, ORDER[1])
    assert "train" in page.text_content("#frame-info") and "bev_image" in page.text_content("#frame-info")
    page.keyboard.press("ArrowLeft")
    wait_frame(page, ORDER[0])
    # label overlay on the BEV: toggling it changes the picture
    with_label = canvas_sum(page, "bev")
    page.uncheck("#t-label")
    without = canvas_sum(page, "bev")
    assert with_label != without
    page.check("#t-label")
    assert canvas_sum(page, "bev") == with_label
    # camera: lines vs dots differ, both draw something over the image
    lines = canvas_sum(page, "camera")
    page.select_option("#t-style", "dots")
    assert canvas_sum(page, "camera") != lines
    # 3D view: every returned point is uploaded and drawn
    page.wait_for_function("() => window.klane.viewer.count > 0", timeout=10000)
    assert page.evaluate("window.klane.viewer.count") > 3000
    frames = page.evaluate("window.klane.viewer.frames")
    box = page.locator("#three").bounding_box()
    page.mouse.move(box["x"] + 200, box["y"] + 100)
    page.mouse.down()
    page.mouse.move(box["x"] + 260, box["y"] + 130)
    page.mouse.up()
    page.mouse.wheel(0, -200)
    page.wait_for_function(f"() => window.klane.viewer.frames > {frames}")
    # filter by a condition word
    page.click("#chip-night")
    page.wait_for_function("() => document.querySelectorAll('#frame-list li').length === 1")
    wait_frame(page, TS["test_b"])
    page.click("#chip-night")
    page.wait_for_function("() => document.querySelectorAll('#frame-list li').length === 5")


@pytest.mark.slow  # ~0.8 s
def test_js_projection_matches_python(page):
    camera = pytest.importorskip("klane.geometry.camera")
    xyz = np.array([[10.0, 1.75, -1.5], [25.0, -5.0, -1.5], [40.0, 3.0, 0.5], [-3.0, 0.0, -1.5]])
    calib = klane.io.Calibration(
        fx=1000.0, fy=990.0, px=960.0, py=600.0, roll=1.5, pitch=-2.0, yaw=3.0, x=0.1, y=-0.2, z=-0.3
    )
    values = {k: getattr(calib, k) for k in ("fx", "fy", "px", "py", "roll", "pitch", "yaw", "x", "y", "z")}
    js = page.evaluate("([c, p]) => window.klane.projectPoints(c, p)", [values, xyz.tolist()])
    uv, valid = camera.project_to_image(calib, xyz)
    assert [p is not None for p in js] == valid.tolist()
    np.testing.assert_allclose(np.array([p for p in js if p is not None]), uv[valid], atol=1e-6)


@pytest.mark.slow  # ~1.2 s
def test_calibrate_live_and_save(page, tree):
    page.click("#tabs button[data-view=calib]")
    before = canvas_sum(page, "calib-camera")
    page.fill("#calib-yaw", "1.5")  # fires input: live re-projection
    assert canvas_sum(page, "calib-camera") != before
    page.fill("#calib-z", "-0.45")
    page.click("#calib-save")
    wait_status(page, "saved")
    path = tree / "train" / "seq_1" / "calib_seq.txt"
    calib = klane.io.read_calib(path)
    assert calib.yaw == pytest.approx(1.5) and calib.z == pytest.approx(-0.45) and calib.fx == pytest.approx(CALIB.fx)
    assert klane.io.read_calib(path.with_name("calib_seq.txt.1.bak")) == CALIB
    # another tool changes the file: the page's next save is refused, the file is kept
    klane.io.write_calib(path, CALIB, backup=False)
    page.fill("#calib-yaw", "2.5")
    page.click("#calib-save")
    assert "changed since you loaded it" in wait_status(page, "not saved")
    assert klane.io.read_calib(path) == CALIB


@pytest.mark.slow  # ~1.7 s
def test_annotate_conditions_and_save(page, tree):
    page.locator("#frame-list li").nth(3).click()
    wait_frame(page, TS["test_a"])
    page.click("#tabs button[data-view=cond]")
    page.check("#cond-night")
    page.check("#cond-urban")
    page.check("#cond-curve")
    page.check("#cond-lightcurve")  # excludes curve (the exclusive groups of /api/info)
    assert not page.is_checked("#cond-curve")
    assert page.get_attribute("#cond-lanes", "max") == "12"  # klane.io.text.MAX_EDITED_LANES
    page.check("#cond-occ2")
    page.fill("#cond-lanes", "3")
    page.click("#cond-save")
    wait_status(page, "saved conditions")
    path = tree / "description_frames_test.txt"
    desc = klane.io.read_test_descriptions(path)[TS["test_a"]]
    assert desc.num_lanes == 3 and set(desc.conditions) == {"night", "urban", "lightcurve", "occ2"}
    lines = path.read_text().splitlines()
    assert lines[1] == OTHER_LINE and lines[2].startswith(TS["test_b"] + ",3, night, highway, curve, occ2")
    # a train frame cannot be annotated
    page.locator("#frame-list li").nth(0).click()
    wait_frame(page, TS["train_a"])
    assert page.is_disabled("#cond-save")


def click_image(page, points) -> None:
    """Click the label canvas at image pixels (col, row)."""
    box = page.locator("#label-canvas").bounding_box()
    for c, r in points:
        sx, sy = page.evaluate("p => window.klane.editor.toScreen(p)", [c, r])
        page.mouse.click(box["x"] + sx, box["y"] + sy)


@pytest.mark.slow  # ~1.9 s
def test_draw_lane_and_save(page, tree):
    page.click("#tabs button[data-view=label]")
    page.select_option("#l-start-from", "none")  # from scratch: no lanes of the previous labelled frame
    page.locator("#frame-list li").nth(2).click()
    wait_frame(page, TS["unlabelled"])
    page.click("#lane-0")
    click_image(page, [(100.5, 100.5), (110.5, 600.5), (120.5, 1100.5)])
    page.keyboard.press("3")
    click_image(page, [(400.5, 50.5), (400.5, 1000.5), (300.5, 900.5)])
    page.keyboard.press("z")  # undo the last point of lane 3
    page.keyboard.press("y")  # redo it
    page.keyboard.press("z")
    # move lane 3's second point, then delete lane 0's middle point with a right click
    box = page.locator("#label-canvas").bounding_box()
    sx, sy = page.evaluate("p => window.klane.editor.toScreen(p)", [400.5, 1000.5])
    page.mouse.move(box["x"] + sx, box["y"] + sy)
    page.mouse.down()
    tx, ty = page.evaluate("p => window.klane.editor.toScreen(p)", [420.5, 1000.5])
    page.mouse.move(box["x"] + tx, box["y"] + ty, steps=4)
    page.mouse.up()
    lanes = page.evaluate("window.klane.editor.lanesMetres()")
    assert len(lanes["0"]) == 3 and len(lanes["3"]) == 2
    page.keyboard.press("0")
    sx, sy = page.evaluate("p => window.klane.editor.toScreen(p)", [110.5, 600.5])
    page.mouse.click(box["x"] + sx, box["y"] + sy, button="right")
    lanes = page.evaluate("window.klane.editor.lanesMetres()")
    assert len(lanes["0"]) == 2
    # a click on a segment of the selected lane inserts a point there (then undo it)
    sx, sy = page.evaluate("p => window.klane.editor.toScreen(p)", [110.5, 600.5])
    page.mouse.click(box["x"] + sx, box["y"] + sy)
    lanes = page.evaluate("window.klane.editor.lanesMetres()")
    assert len(lanes["0"]) == 3 and lanes["0"][1][0] == pytest.approx(46.08 - 600.5 * 0.04, abs=0.1)
    page.keyboard.press("z")
    assert len(page.evaluate("window.klane.editor.lanesMetres()")["0"]) == 2
    # the preview shows both lanes
    page.wait_for_function(
        "() => document.getElementById('label-preview').getContext('2d').getImageData(0,0,150,144).data.some(v => v > 0 && v < 255)"
    )
    page.click("#l-save")
    wait_status(page, "saved")
    paths = klane.io.frame_paths(tree, "seq_1", TS["unlabelled"], "train")
    expected = {int(k): np.array(v) for k, v in page.evaluate("window.klane.editor.lanesMetres()").items()}
    label = klane.io.read_label(paths["label"])
    np.testing.assert_array_equal(label, klane.labels.rasterize_polylines(expected))
    grid = klane.labels.grid_of(label)
    assert set(np.unique(grid)) == {0, 3, 255}
    # lane 0 from image col 100 to 120: label cols 25..30; lane 3 at image col ~400-420: label col ~100-105
    assert set(np.nonzero(grid == 0)[1]) <= set(range(24, 32))
    assert set(np.nonzero(grid == 3)[1]) <= set(range(99, 106))
    assert paths["bev_image_label"].exists()
    assert "train" in page.text_content("#frame-info")
    # edit again and save on top: allowed (the page holds the current version)
    page.keyboard.press("3")
    page.click("#l-clear")
    page.click("#l-save")
    wait_status(page, "(lanes 0)")
    assert set(np.unique(klane.labels.grid_of(klane.io.read_label(paths["label"])))) == {0, 255}


@pytest.mark.slow  # ~8.1 s
def test_second_tab_cannot_overwrite_silently(page, tree):
    """Two tabs on one frame: the second save is refused with a message and the first tab's label stays."""
    other = page.context.new_page()
    other.goto(page.url)
    other.wait_for_selector("body[data-ready='1']", timeout=15000)
    for pg in (page, other):
        pg.click("#tabs button[data-view=label]")
        pg.select_option("#l-start-from", "none")  # from scratch
        pg.locator("#frame-list li").nth(2).click()
        wait_frame(pg, TS["unlabelled"])
    page.click("#lane-1")
    click_image(page, [(150.5, 100.5), (150.5, 1000.5)])
    page.click("#l-save")
    wait_status(page, "saved")
    other.click("#lane-4")
    click_image(other, [(450.5, 100.5), (450.5, 1000.5)])
    other.click("#l-save")
    assert "was created since you loaded it" in wait_status(other, "not saved")
    paths = klane.io.frame_paths(tree, "seq_1", TS["unlabelled"], "train")
    assert set(np.unique(klane.labels.grid_of(klane.io.read_label(paths["label"])))) == {1, 255}
    other.close()
