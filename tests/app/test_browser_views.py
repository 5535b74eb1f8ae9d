"""Browser tests of the app's views and editing, in headless Chromium at 1600 x 1000 as a user's screen shows it.

Each test pins one problem found on the page (and failed on the page before it was fixed) or one feature the
published GUI tools have: stale frames after a failed load, labelling modes, overlays, colours and legends, unsaved
edits, the 3D view, calibration, feedback, Explain without a network, the labelling camera and checker, "no line"
boxes, precision/recall, choosing the model, lidar points on the camera, and the whole description file.
"""

from __future__ import annotations

import contextlib

import numpy as np
import pytest

import klane.constants
import klane.io
from klane.geometry import labels as L
from tests.app.live import live_server
from tests.app.test_api import LabelEcho
from tests.app.test_browser import canvas_sum, click_image, wait_frame
from tests.app.tree import CALIB, TS

pytestmark = pytest.mark.browser

ORDER = list(TS.values())
VIEWPORT = {"width": 1600, "height": 1000}


@contextlib.contextmanager
def open_app(browser, tree, predictor=None, models=None, first=ORDER[0]):
    from klane.app.server import create_app

    errors = []
    with live_server(create_app(tree, predictor=predictor, models=models)) as url:
        ctx = browser.new_context(viewport=VIEWPORT)
        pg = ctx.new_page()
        pg.on("pageerror", lambda e: errors.append(str(e)))
        pg.goto(url)
        pg.wait_for_selector("body[data-ready='1']", timeout=15000)
        if first:
            wait_frame(pg, first)
        yield pg
        ctx.close()
    assert errors == [], errors


def goto(pg, ts: str) -> None:
    pg.locator(f"#frame-list li[data-ts='{ts}']").click()
    wait_frame(pg, ts)


def pixel(pg, cid: str, x: int, y: int) -> list[int]:
    return pg.evaluate(
        "([id, x, y]) => Array.from(document.getElementById(id).getContext('2d').getImageData(x, y, 1, 1).data)",
        [cid, x, y],
    )[:3]


def first_cell(label: list[int], lane: int) -> tuple[int, int]:
    grid = np.array(label).reshape(144, 150)[:, :144]
    rows, cols = np.nonzero(grid == lane)
    return int(rows[len(rows) // 2]), int(cols[len(cols) // 2])


def visible(pg, selector: str) -> bool:
    return pg.locator(selector).first.is_visible()


# -- a failed frame load shows the error in place of the panes -------------------------------------------------


@pytest.mark.slow  # ~1.6 s
def test_failed_load_and_empty_filter_show_no_stale_frame(browser, tree):
    (tree / "test" / f"bev_tensor_label_{TS['test_b']}.pickle").write_bytes(b"not a pickle")
    with open_app(browser, tree) as pg:
        pg.locator(f"#frame-list li[data-ts='{TS['test_b']}']").click()
        pg.wait_for_selector("#frame-error", state="visible", timeout=5000)
        assert TS["test_b"] in pg.text_content("#frame-error")
        assert pg.evaluate("window.klane.S.frame") is None
        assert not visible(pg, "#bev") and not visible(pg, "#camera")
        assert TS["train_a"] not in pg.text_content("#frame-info")
        for view in ("label", "calib", "cond"):  # no view shows the previous frame either
            pg.click(f"#tabs button[data-view={view}]")
            assert visible(pg, "#frame-error") and not visible(pg, f"#view-{view} .panes")
        pg.click("#tabs button[data-view=view]")
        goto(pg, TS["train_a"])
        assert not visible(pg, "#frame-error") and visible(pg, "#bev")
        pg.click("#chip-night")
        pg.click("#chip-urban")  # night frames are all highway: nothing matches
        pg.wait_for_function("() => document.querySelectorAll('#frame-list li').length === 0")
        pg.wait_for_selector("#frame-error", state="visible", timeout=5000)
        assert "no frame matches" in pg.text_content("#frame-error")
        assert pg.evaluate("window.klane.S.frame") is None and not visible(pg, "#bev")


# -- labelling modes; loaded labels are editable -----------------------------------------------------------


def rows_of(pg, lane: str) -> list[float]:
    return [p[1] for p in pg.evaluate("k => window.klane.editor.lanes[k]", lane)]


@pytest.mark.slow  # ~1.1 s
def test_continue_from_the_nearer_end_and_new_lane_mode(browser, tree):
    with open_app(browser, tree) as pg:
        pg.click("#tabs button[data-view=label]")
        counts = pg.evaluate("Object.values(window.klane.editor.lanes).map(p => p.length)")
        assert len(counts) == 4 and max(counts) <= 4  # straight lanes open as a few points, not 144
        assert pg.is_disabled("#l-save")  # nothing edited: nothing to save
        pg.keyboard.press("2")
        rows = rows_of(pg, "2")
        assert rows == sorted(rows, reverse=True)  # x ascending: nearest point first
        near = pg.evaluate("window.klane.editor.lanes['2'][0]")
        click_image(pg, [(near[0], 1140.5)])  # below the near end: the lane grows there, no V back from the far end
        rows = rows_of(pg, "2")
        assert rows[0] == pytest.approx(1140.5, abs=2) and rows == sorted(rows, reverse=True)
        assert not pg.is_disabled("#l-save")
        pg.keyboard.press("n")  # new lane: the next click starts lane 2 afresh
        assert "on" in pg.get_attribute("#l-new", "class")
        click_image(pg, [(300.5, 100.5), (310.5, 900.5)])
        new = pg.evaluate("window.klane.editor.lanes['2']")
        np.testing.assert_allclose(new, [[300.5, 100.5], [310.5, 900.5]], atol=2)
        assert "on" in pg.get_attribute("#l-continue", "class")  # after the first point it continues
        for _ in range(2):
            pg.keyboard.press("z")
        assert rows_of(pg, "2")[0] == pytest.approx(1140.5, abs=2)  # undo gives the old lane back


# -- overlays: opacity, outline, heatmap on top -----------------------------------------------------------------


@pytest.mark.slow  # ~1.3 s
def test_overlay_opacity_outline_and_heatmap_on_top(browser, tree):
    with open_app(browser, tree, predictor=LabelEcho()) as pg:
        pg.wait_for_function("() => window.klane.S.pred !== null", timeout=10000)
        label = pg.evaluate("window.klane.S.label.label")
        r, c = first_cell(label, 1)
        x, y = c * 4 + 2, r * 8 + 4  # the cell's centre in the 576 x 1152 BEV canvas
        orange = list(klane.constants.LANE_COLOURS[1])
        pg.uncheck("#t-cls")
        pg.uncheck("#t-conf")
        assert pixel(pg, "bev", x, y) == orange  # the label alone, opaque
        pg.check("#t-conf")  # the heatmap is drawn over the label: its cyan shows on the lane cell
        assert pixel(pg, "bev", x, y)[2] > 100
        pg.uncheck("#t-conf")
        pg.uncheck("#t-label")
        data = pixel(pg, "bev", x, y)  # the BEV picture under the cell
        pg.check("#t-label")
        pg.fill("#o-label-alpha", "30")
        faded = pixel(pg, "bev", x, y)
        np.testing.assert_allclose(faded, 0.3 * np.array(orange) + 0.7 * np.array(data), atol=3)
        pg.fill("#o-label-alpha", "100")
        pg.select_option("#o-label-style", "outline")  # outline: the cell's inside shows the data
        assert pixel(pg, "bev", x, y) == data
        assert pixel(pg, "bev", c * 4, y) == orange  # its border is the lane colour


# -- colours and legends --------------------------------------------------------------------------------------


@pytest.mark.slow  # ~1.4 s
def test_legend_in_every_view_and_bev_without_lane_colours(browser, tree):
    with open_app(browser, tree) as pg:
        info = pg.evaluate("window.klane.S.info")
        for view in ("view", "calib", "cond", "label"):
            pg.click(f"#tabs button[data-view={view}]")
            legend = pg.locator(f"#view-{view} .legend")
            assert legend.is_visible(), view
            assert legend.locator(".legend-lane").count() == 6, view
        pg.click("#tabs button[data-view=view]")
        bands = pg.locator("#view-view .legend .legend-band")
        assert bands.count() == 3
        assert "grey pixel" in bands.first.text_content()  # the default: the labelling tool's view
        pg.select_option("#bev-style", "grey")  # the grey levels: nothing lane-coloured
        pg.wait_for_function("() => document.querySelector('#view-view .legend').textContent.includes('grey levels')")
        pg.wait_for_function("() => window.klane.S.bevImg && window.klane.S.bevImg.src.includes('style=grey')")
        pg.uncheck("#t-label")
        colours = pg.evaluate(
            """() => { const c = document.getElementById('bev'), d = c.getContext('2d').getImageData(0, 0, c.width,
                       c.height).data, s = new Set(); for (let i = 0; i < d.length; i += 4) s.add(d[i] + ',' + d[i + 1]
                       + ',' + d[i + 2]); return [...s]; }"""
        )
        lanes = {",".join(map(str, c)) for c in info["lane_colours"]}
        assert len(colours) > 1 and not set(colours) & lanes


# -- unsaved edits are not lost silently ------------------------------------------------------------------------


@pytest.mark.slow  # ~1.7 s
def test_unsaved_edits_prompt_before_they_are_lost(browser, tree):
    with open_app(browser, tree) as pg:
        dialogs = []

        def answer(accept):
            def handle(d):
                dialogs.append(d.message)
                d.accept() if accept else d.dismiss()

            pg.once("dialog", handle)

        pg.click("#tabs button[data-view=calib]")
        pg.fill("#calib-yaw", "1.5")
        pg.keyboard.press("Escape")
        pg.locator("#frame-list").focus()
        pg.keyboard.press("ArrowRight")  # the next frame is in the same sequence: the edit goes along
        wait_frame(pg, TS["train_b"])
        assert dialogs == [] and pg.input_value("#calib-yaw") == "1.5"
        assert pg.evaluate(
            "() => { const e = new Event('beforeunload', {cancelable: true}); "
            "window.dispatchEvent(e); return e.defaultPrevented; }"
        )
        answer(False)
        pg.locator(f"#frame-list li[data-ts='{TS['test_a']}']").click()  # another sequence: asks
        pg.wait_for_timeout(300)
        assert len(dialogs) == 1 and "calibration" in dialogs[0]
        assert pg.evaluate("window.klane.S.frame.ts") == TS["train_b"] and pg.input_value("#calib-yaw") == "1.5"
        answer(True)
        goto(pg, TS["test_a"])
        assert len(dialogs) == 2
        pg.click("#tabs button[data-view=cond]")
        pg.check("#cond-night")
        answer(False)
        pg.locator(f"#frame-list li[data-ts='{TS['test_b']}']").click()
        assert len(dialogs) == 3 and "conditions" in dialogs[2]
        assert pg.evaluate("window.klane.S.frame.ts") == TS["test_a"] and pg.is_checked("#cond-night")


# -- the 3D view fits its pane, stays above the ground, and resets -----------------------------------------------


@pytest.mark.slow  # ~1.2 s
def test_3d_view_fits_stays_above_ground_and_resets(browser, tree):
    with open_app(browser, tree) as pg:
        pg.wait_for_function("() => window.klane.viewer.count > 0", timeout=10000)
        box = pg.locator("#three").bounding_box()
        footer = pg.locator("footer").bounding_box()
        assert box["y"] + box["height"] <= footer["y"] + 1 and box["height"] > 150
        hint = pg.locator(".hint3d").bounding_box()
        assert pg.locator(".hint3d").is_visible() and hint["y"] + hint["height"] <= footer["y"] + 1
        start = pg.evaluate("JSON.stringify(window.klane.viewer.cam)")
        pg.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] - 5)
        pg.mouse.down()
        pg.mouse.move(box["x"] + box["width"] / 2, box["y"] + 5, steps=10)  # drag up: the camera goes down
        pg.mouse.move(box["x"] + box["width"] / 2 + 100, box["y"] + 5, steps=5)
        pg.mouse.up()
        eye = pg.evaluate("window.klane.viewer.eye()")
        target = pg.evaluate("window.klane.viewer.cam.target")
        assert eye[2] > target[2]  # never under the road
        assert pg.evaluate("JSON.stringify(window.klane.viewer.cam)") != start
        pg.click("#v-reset")
        assert pg.evaluate("JSON.stringify(window.klane.viewer.cam)") == start


# -- calibration units, lidar points to align against, numbered backups ------------------------------------------


@pytest.mark.slow  # ~1.4 s
def test_calibration_units_points_and_backups(browser, tree):
    with open_app(browser, tree) as pg:
        pg.click("#tabs button[data-view=calib]")
        units = pg.locator("#calib-form .unit").all_text_contents()
        assert units[:4] == ["px"] * 4 and units[4:7] == ["deg"] * 3 and units[7:] == ["m"] * 3
        assert pg.is_checked("#c-points")
        pg.wait_for_function("() => window.klane.S.cameraPoints > 100", timeout=10000)
        with_points = canvas_sum(pg, "calib-camera")
        pg.uncheck("#c-points")
        assert canvas_sum(pg, "calib-camera") != with_points
        assert pg.evaluate("window.klane.S.cameraPoints") == 0
        pg.check("#c-points")
        assert pg.evaluate("window.klane.S.cameraPoints") > 100  # lidar points drawn on the camera
        for n, yaw in enumerate(("1.5", "2.5"), start=1):
            pg.fill("#calib-yaw", yaw)
            pg.click("#calib-save")
            pg.wait_for_function("n => document.getElementById('calib-msg').textContent.includes(`.${n}.bak`)", arg=n)
        assert pg.text_content("#calib-msg").startswith("saved") and pg.is_disabled("#calib-save")
        path = tree / "train" / "seq_1" / "calib_seq.txt"
        assert klane.io.read_calib(path.with_name("calib_seq.txt.1.bak")) == CALIB
        assert klane.io.read_calib(path.with_name("calib_seq.txt.2.bak")).yaw == pytest.approx(1.5)


# -- feedback where the user looks ---------------------------------------------------------------------------------


def contrast(pg, selector: str) -> float:
    return pg.evaluate(
        """sel => {
        const el = document.querySelector(sel), cs = getComputedStyle(el);
        const parse = s => s.match(/[\\d.]+/g).slice(0, 3).map(Number);
        let bg = cs.backgroundColor, node = el;
        while (bg === 'rgba(0, 0, 0, 0)' && node.parentElement) { node = node.parentElement; bg = getComputedStyle(node).backgroundColor; }
        const lum = rgb => { const c = rgb.map(v => { v /= 255; return v <= 0.03928 ? v / 12.92 : ((v + 0.055) / 1.055) ** 2.4; });
                             return 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]; };
        const [a, b] = [lum(parse(cs.color)), lum(parse(bg))].sort((x, y) => y - x);
        return (a + 0.05) / (b + 0.05); }""",
        selector,
    )


@pytest.mark.slow  # ~1.5 s
def test_feedback_beside_the_buttons(browser, tree):
    with open_app(browser, tree) as pg:
        pg.click("#tabs button[data-view=label]")
        for k in range(6):
            assert contrast(pg, f"#lane-{k}") >= 4.5, k
        pg.click("#tabs button[data-view=calib]")
        assert pg.is_disabled("#calib-save")
        assert float(pg.evaluate("getComputedStyle(document.getElementById('calib-save')).opacity")) < 0.7
        pg.fill("#calib-z", "-0.4")
        assert not pg.is_disabled("#calib-save")
        goto_dialog = pg.locator(f"#frame-list li[data-ts='{TS['test_a']}']")
        pg.once("dialog", lambda d: d.accept())
        goto_dialog.click()
        wait_frame(pg, TS["test_a"])
        pg.click("#tabs button[data-view=cond]")
        path = tree / "description_frames_test.txt"
        before = path.read_bytes()
        pg.fill("#cond-lanes", "")
        pg.click("#cond-save")
        msg = pg.text_content("#cond-msg")
        assert "number of lanes" in msg and "-1" not in msg and path.read_bytes() == before
        pg.fill("#cond-lanes", "5")
        pg.check("#cond-merging")
        pg.click("#cond-save")
        pg.wait_for_function("() => document.getElementById('cond-msg').textContent.startsWith('saved')")
        title = pg.get_attribute(f"#frame-list li[data-ts='{TS['test_a']}']", "title")
        assert "merging" in title and "5 lanes" in title
        assert "saved" in pg.text_content("#history")


# -- Explain needs a network --------------------------------------------------------------------------------------


@pytest.mark.slow  # ~0.8 s
def test_explain_tab_is_disabled_without_a_network(browser, tree):
    with open_app(browser, tree, predictor=LabelEcho()) as pg:
        tab = "#tabs button[data-view=explain]"
        assert pg.is_disabled(tab) and "checkpoint" in pg.get_attribute(tab, "title")


# -- published tools: camera and checker beside the labelling, "no line" boxes, history --------------------------


@pytest.mark.slow  # ~1.3 s
def test_labelling_camera_checker_and_no_line_boxes(browser, tree):
    with open_app(browser, tree) as pg:
        pg.click("#tabs button[data-view=label]")
        assert visible(pg, "#label-camera") and visible(pg, "#label-checker")
        camera, checker = canvas_sum(pg, "label-camera"), canvas_sum(pg, "label-checker")
        pg.keyboard.press("2")
        click_image(pg, [(200.5, 400.5)])  # lane 2 bends: camera and checker follow
        pg.wait_for_function(
            "s => window.klane.previewed && window.klane.previewed !== s", arg=pg.evaluate("window.klane.previewed")
        )
        assert canvas_sum(pg, "label-camera") != camera and canvas_sum(pg, "label-checker") != checker
        pg.keyboard.press("z")
        pg.check("#noline-3")
        assert "3" not in pg.evaluate("window.klane.editor.lanesMetres()")
        pg.click("#l-save")
        pg.wait_for_function("() => document.getElementById('label-msg').textContent.startsWith('saved')")
        rec = klane.io.DatasetIndex(tree).frame(TS["train_a"])
        grid = L.grid_of(klane.io.read_label(rec.paths["label"]))
        assert set(np.unique(grid)) == {1, 2, 4, 255}
        assert "saved" in pg.text_content("#history") and "no line" in pg.text_content("#history")


# -- published tools: precision and recall beside F1, for the frame and a filtered set ------------------------


@pytest.mark.slow  # ~1.5 s
def test_precision_recall_for_frame_and_filtered_set(browser, tree):
    from tests.app.test_scores_and_models import HalfShifted

    with open_app(browser, tree, predictor=HalfShifted()) as pg:
        pg.wait_for_function("() => window.klane.S.pred !== null", timeout=10000)
        scores = pg.evaluate("window.klane.S.pred.scores")
        for kind in ("conf", "cls"):
            assert pg.text_content(f"#m-{kind}-p") == f"{100 * scores[kind]['precision']:.2f}"
            assert pg.text_content(f"#m-{kind}-r") == f"{100 * scores[kind]['recall']:.2f}"
        assert 0 < scores["cls"]["precision"] < 1
        pg.select_option("#f-seq", "seq_1")
        wait_frame(pg, TS["train_a"])
        pg.click("#score-set")
        pg.wait_for_function("() => document.getElementById('score-result').textContent.includes('2 frames')")
        job = pg.evaluate("fetch('/api/score').then(r => r.json())")
        text = pg.text_content("#score-result")
        assert (
            f"{100 * job['result']['cls']['f1']:.2f}" in text and f"{100 * job['result']['conf']['recall']:.2f}" in text
        )


# -- published tools: choose among models and see the time ------------------------------------------------------


@pytest.mark.slow  # ~1.9 s
def test_choose_the_model_and_see_its_speed(browser, tree):
    from klane.app.models import ModelCatalog

    catalog = ModelCatalog(heuristic=True, given=LabelEcho())
    with open_app(browser, tree, models=catalog) as pg:
        values = pg.eval_on_selector_all("#model-select option", "os => os.map(o => o.value)")
        assert values == ["", "given", "heuristic"]
        pg.select_option("#model-select", "heuristic")
        pg.wait_for_function("() => window.klane.S.pred && window.klane.S.pred.model_id === 'heuristic'", timeout=30000)
        text = pg.text_content("#m-time")
        assert "ms" in text and "fps" in text
        assert "heuristic" in pg.text_content("#history")
        pg.select_option("#model-select", "")
        pg.wait_for_function("() => document.getElementById('metrics').textContent.includes('no model')")


# -- published tools: lidar points on the camera image -------------------------------------------------------------


@pytest.mark.slow  # ~1.0 s
def test_lidar_points_on_the_camera(browser, tree):
    with open_app(browser, tree) as pg:
        pg.wait_for_function("() => window.klane.S.points !== null", timeout=10000)
        without = canvas_sum(pg, "camera")
        pg.check("#t-points")
        assert canvas_sum(pg, "camera") != without and pg.evaluate("window.klane.S.cameraPoints") > 100


# -- published tools: the whole description file --------------------------------------------------------------------


@pytest.mark.slow  # ~2.6 s
def test_edit_the_whole_description_file(browser, tree):
    path = tree / "description_frames_test.txt"
    with open_app(browser, tree) as pg:
        pg.click("#tabs button[data-view=desc]")
        pg.wait_for_function("() => document.getElementById('desc-text').value.length > 0")
        assert pg.input_value("#desc-text") == path.read_text()
        assert pg.is_disabled("#desc-save")
        bad = path.read_text() + "000123000000000,3, daylight, sunny, occ1\n"
        pg.fill("#desc-text", bad)
        pg.click("#desc-check")
        pg.wait_for_function("() => document.getElementById('desc-problems').textContent.includes('sunny')")
        assert "line 4" in pg.text_content("#desc-problems")
        good = path.read_text().replace(f"{TS['test_a']},4, daylight,", f"{TS['test_a']},4, night,")
        pg.fill("#desc-text", good)
        pg.click("#desc-save")
        pg.wait_for_function("() => document.getElementById('desc-msg').textContent.startsWith('saved')")
        assert path.read_text() == good and "description_frames_test.txt.1.bak" in pg.text_content("#desc-msg")
        assert "night" in pg.get_attribute(f"#frame-list li[data-ts='{TS['test_a']}']", "title")
        path.write_text(good.replace("night", "daylight", 1))  # another tool edits the file
        pg.fill("#desc-text", good + "\n")
        pg.click("#desc-save")
        pg.wait_for_function("() => document.getElementById('desc-msg').textContent.includes('changed since')")
        assert path.read_text() == good.replace("night", "daylight", 1)
