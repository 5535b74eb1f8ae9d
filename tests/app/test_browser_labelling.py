"""Labelling a sequence in the browser, headless Chromium at 1600 x 1000 as a user's screen shows it: starting
points from the neighbouring labelled frame and from the model, accept / renumber / swap / delete, the labeller's
vertices after a reload, and one test per stumble a labeller met (bug 4, the import with a relative OUT, is
browser-free: tests/app/test_labelling_api.py)."""

from __future__ import annotations

import numpy as np
import pytest

import klane.constants
import klane.io
from klane.geometry import labels as L
from tests.app.test_api import LabelEcho
from tests.app.test_browser import click_image, wait_frame
from tests.app.test_browser_views import first_cell, goto, open_app
from tests.app.test_labelling_api import FixedLanes
from tests.app.tree import TS

pytestmark = pytest.mark.browser  # the ones over ~2 s on a quiet machine are marked slow as well


def lanes(pg) -> dict[str, list]:
    return pg.evaluate("Object.fromEntries(Object.entries(window.klane.editor.lanes).filter(([, p]) => p.length))")


def label_tab(pg, start: str | None = None) -> None:
    pg.click("#tabs button[data-view=label]")
    if start:
        pg.select_option("#l-start-from", start)


def wait_text(pg, selector: str, text: str) -> str:
    pg.wait_for_function(
        "([s, t]) => document.querySelector(s).textContent.includes(t)", arg=[selector, text], timeout=10000
    )
    return pg.text_content(selector)


def wait_saved(pg, selector: str = "#label-msg") -> str:
    """Wait for a save's message ("saved ..."; "label not saved: ..." fails here)."""
    pg.wait_for_function(
        "s => /^(saved|.* not saved)/.test(document.querySelector(s).textContent)", arg=selector, timeout=10000
    )
    text = pg.text_content(selector)
    assert text.startswith("saved"), text
    return text


def record_dialogs(pg) -> list[str]:
    seen: list[str] = []

    def handle(d):
        seen.append(d.message)
        d.dismiss()

    pg.on("dialog", handle)
    return seen


# -- starting points ------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_an_unlabelled_frame_starts_from_the_previous_labelled_frame(browser, tree):
    with open_app(browser, tree) as pg:
        dialogs = record_dialogs(pg)
        label_tab(pg)
        goto(pg, TS["unlabelled"])
        msg = wait_text(pg, "#label-start-msg", "starting point")
        assert TS["train_b"] in msg and "not saved" in msg
        assert sorted(lanes(pg)) == ["1", "2", "3", "4"] and all(len(p) == 2 for p in lanes(pg).values())
        assert not pg.is_disabled("#l-save") and pg.text_content("#l-save") == "Save label *"
        goto(pg, TS["train_a"])  # an untouched starting point is not lost work: no prompt
        goto(pg, TS["unlabelled"])
        wait_text(pg, "#label-start-msg", "starting point")
        assert dialogs == []
        pg.keyboard.press("P")  # the next labelled frame, on request: there is none after the last frame
        wait_text(pg, "#label-start-msg", "no next labelled frame")
        pg.keyboard.press("2")
        pg.keyboard.press("Delete")  # redraw lane 2 with four points
        click_image(pg, [(230.5, 1140.5), (250.5, 800.5), (225.5, 400.5), (245.5, 20.5)])
        assert len(lanes(pg)["2"]) == 4
        pg.keyboard.press("s")
        wait_saved(pg)
        assert pg.text_content("#label-start-msg") == "" and pg.is_disabled("#l-save")
        paths = klane.io.frame_paths(tree, "seq_1", TS["unlabelled"], "train")
        assert sorted(np.unique(L.grid_of(klane.io.read_label(paths["label"])))) == [1, 2, 3, 4, 255]
        goto(pg, TS["train_a"])
        goto(pg, TS["unlabelled"])
        assert len(lanes(pg)["2"]) == 4  # the labeller's own vertices, not a refit
        assert "your saved vertices" in pg.text_content("#label-status")
        assert dialogs == []


@pytest.mark.slow  # ~1.9 s
def test_model_lanes_accept_renumber_swap_and_delete(browser, tree):
    with open_app(browser, tree, predictor=FixedLanes()) as pg:
        label_tab(pg, "none")
        goto(pg, TS["unlabelled"])
        pg.wait_for_function("() => Object.keys(window.klane.editor.proposals).length === 4", timeout=15000)
        assert lanes(pg) == {} and "accept" in pg.text_content("#label-start-msg")
        pg.keyboard.press("3")
        pg.keyboard.press("a")  # accept the model's lane 3
        assert sorted(lanes(pg)) == ["3"]
        pg.keyboard.press("A")  # accept all: the model numbered them 2..5, the proposals by the K-Lane rule 1..4
        assert sorted(lanes(pg)) == ["1", "2", "3", "4"]
        y_of = {k: np.mean(np.array(p)[:, 0]) for k, p in lanes(pg).items()}  # image columns, left to right
        pg.keyboard.press("]")  # every id one more
        assert sorted(lanes(pg)) == ["2", "3", "4", "5"]
        assert np.mean(np.array(lanes(pg)["2"])[:, 0]) == pytest.approx(y_of["1"])
        pg.keyboard.press("[")  # and one less again
        assert sorted(lanes(pg)) == ["1", "2", "3", "4"]
        pg.keyboard.press("4")
        pg.keyboard.press("Shift+Digit1")  # renumber lane 4 to 1: the two swap
        now = lanes(pg)
        assert np.mean(np.array(now["1"])[:, 0]) == pytest.approx(y_of["4"])
        assert np.mean(np.array(now["4"])[:, 0]) == pytest.approx(y_of["1"])
        assert "sel" in pg.get_attribute("#lane-1", "class")  # the renumbered lane stays selected
        before = lanes(pg)["2"]
        pg.keyboard.press("2")
        pg.keyboard.press(".")  # lane 2 one cell (4 pixels) right, then 4 cm back left
        pg.keyboard.press("<")
        np.testing.assert_allclose(np.array(lanes(pg)["2"]), np.array(before) + [3, 0])
        pg.keyboard.press("3")
        pg.keyboard.press("Delete")
        assert sorted(lanes(pg)) == ["1", "2", "4"]
        pg.select_option("#l-renumber", "0")  # the same with the mouse: lane 3 is empty, nothing to renumber
        assert "no points" in pg.text_content("#status")
        pg.keyboard.press("z")  # undo gives lane 3 back
        assert sorted(lanes(pg)) == ["1", "2", "3", "4"]
        for _ in range(2):  # and lane 2 where it was
            pg.keyboard.press("z")
        np.testing.assert_allclose(np.array(lanes(pg)["2"]), np.array(before))
        # the model's lanes as the starting point of a frame without a label
        pg.select_option("#l-start-from", "model")
        pg.once("dialog", lambda d: d.accept())  # leaving the edited frame asks
        goto(pg, TS["train_a"])
        goto(pg, TS["unlabelled"])
        wait_text(pg, "#label-start-msg", "fixed-lanes's lanes")
        assert sorted(lanes(pg)) == ["1", "2", "3", "4"]  # the proposals, numbered by the K-Lane rule


# -- the labeller's stumbles ------------------------------------------------------------------------------------------


@pytest.mark.slow  # ~1.3 s
def test_a_click_near_another_lanes_point_extends_the_selected_lane(browser, tree):
    with open_app(browser, tree) as pg:
        label_tab(pg)
        pg.keyboard.press("2")
        lane1 = lanes(pg)["1"]
        near = lane1[0]  # lane 1's near end; click 4 screen px beside it, then once more further down
        box = pg.locator("#label-canvas").bounding_box()
        sx, sy = pg.evaluate("p => window.klane.editor.toScreen(p)", near)
        pg.mouse.click(box["x"] + sx + 4, box["y"] + sy)
        assert pg.evaluate("window.klane.editor.lane") == 2 and "sel" in pg.get_attribute("#lane-2", "class")
        click_image(pg, [(300.5, 1100.5)])
        assert lanes(pg)["1"] == lane1 and len(lanes(pg)["2"]) == 4


@pytest.mark.slow
def test_the_history_stays_inside_the_sidebar(browser, tree):
    with open_app(browser, tree) as pg:
        for ts in [*TS.values(), *TS.values(), *TS.values()]:
            goto(pg, ts)
        side, hint = pg.locator("#sidebar").bounding_box(), pg.locator("#sidebar .hint").bounding_box()
        assert pg.locator("#history li").count() >= 15
        for sel in ("#history-box", "#history"):  # the list scrolls inside its box, above the hint
            box = pg.locator(sel).bounding_box()
            assert box["y"] + box["height"] <= hint["y"] + 0.5, sel
        assert hint["y"] + hint["height"] <= side["y"] + side["height"] + 0.5
        assert pg.locator("#frame-list").bounding_box()["height"] >= 80


@pytest.mark.slow  # ~1.4 s
def test_shortcuts_work_after_a_checkbox_or_a_dropdown(browser, tree):
    with open_app(browser, tree) as pg:
        pg.click("#t-label")  # a checkbox has the focus
        pg.keyboard.press("ArrowRight")
        wait_frame(pg, TS["train_b"])
        pg.focus("#t-style")
        pg.select_option("#t-style", "dots")  # a dropdown was used
        pg.keyboard.press("j")
        wait_frame(pg, TS["unlabelled"])
        pg.keyboard.press("ArrowLeft")
        wait_frame(pg, TS["train_b"])
        label_tab(pg)
        pg.click("#noline-3")  # lane 3 exists: ticked 'no line'
        pg.keyboard.press("2")
        assert pg.evaluate("window.klane.editor.lane") == 2
        pg.keyboard.press("z")  # undoes the tick
        assert not pg.is_checked("#noline-3")


@pytest.mark.slow
def test_a_save_conflict_offers_the_other_save_or_mine_over_it(browser, tree):
    with open_app(browser, tree) as pg:
        other = pg.context.new_page()
        other.goto(pg.url)
        other.wait_for_selector("body[data-ready='1']", timeout=15000)
        wait_frame(other, TS["train_a"])
        for p in (pg, other):
            label_tab(p)
            p.keyboard.press("4")
            p.keyboard.press("Delete")
        pg.keyboard.press("s")  # the first tab saves without lane 4
        wait_saved(pg)
        click_image(other, [(470.5, 1100.5), (470.5, 30.5)])  # the second tab redraws lane 4 and saves
        mine = lanes(other)
        other.keyboard.press("s")
        other.wait_for_selector("#label-conflict", state="visible", timeout=10000)
        assert "changed" in other.text_content("#label-conflict") or "since" in other.text_content("#label-conflict")
        other.click("#l-theirs")
        wait_text(other, "#label-msg", "showing the label saved meanwhile")
        assert sorted(lanes(other)) == ["1", "2", "3"]  # the other tab's save
        other.keyboard.press("z")  # mine are one undo away
        assert lanes(other) == mine
        other.keyboard.press("s")  # based on the saved version now: accepted
        wait_saved(other)
        path = klane.io.frame_paths(tree, "seq_1", TS["train_a"], "train")["label"]
        assert 4 in L.grid_of(klane.io.read_label(path))
        goto(pg, TS["train_b"])  # a second conflict, settled with "Save mine over it": the first tab reloads,
        goto(pg, TS["train_a"])  # deletes lane 3 and saves; the second, still on its own save, deletes lane 1
        pg.keyboard.press("3")
        pg.keyboard.press("Delete")
        pg.keyboard.press("s")
        wait_saved(pg)
        other.keyboard.press("1")
        other.keyboard.press("Delete")
        other.keyboard.press("s")
        other.wait_for_selector("#label-conflict", state="visible", timeout=10000)
        other.click("#l-mine")
        wait_saved(other)
        assert not other.locator("#label-conflict").is_visible()
        assert sorted(np.unique(L.grid_of(klane.io.read_label(path)))) == [2, 3, 4, 255]
        other.close()


@pytest.mark.slow  # ~1.4 s
def test_saving_does_not_move_the_bev(browser, tree):
    with open_app(browser, tree) as pg:
        label_tab(pg)
        before = pg.locator("#label-canvas").bounding_box()
        pg.click("#lane-4")
        pg.click("#l-clear")
        pg.click("#l-save")  # a long message beside the button
        wait_saved(pg)
        assert pg.locator("#label-canvas").bounding_box() == before
        goto(pg, TS["train_a"])
        assert pg.locator("#label-canvas").bounding_box() == before


@pytest.mark.slow  # ~1.1 s
def test_a_nominal_calibration_is_not_shown_as_calibrated(browser, tree):
    nominal = klane.io.Calibration(240.0, 240.0, 240.0, 150.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    klane.io.write_calib(tree / "train" / "seq_1" / "calib_seq.txt", nominal, backup=False, overwrite=True)
    with open_app(browser, tree) as pg:
        info = pg.text_content("#frame-info")
        assert "nominal" in info and "✓" not in pg.text_content("#frame-info tr:nth-child(6)")
        pg.click("#tabs button[data-view=calib]")
        assert "nominal" in pg.text_content("#calib-seq")
        pg.fill("#calib-pitch", "2")
        pg.keyboard.press("s")  # typed into the field: a plain key never leaves a text field
        assert pg.input_value("#calib-pitch") == "2"
        pg.keyboard.press("Control+s")
        wait_saved(pg, "#calib-msg")
        assert "nominal" not in pg.text_content("#frame-info") and "nominal" not in pg.text_content("#calib-seq")


@pytest.mark.slow  # ~1.1 s
def test_prediction_dots_show_on_label_cells_of_their_colour(browser, tree):
    with open_app(browser, tree, predictor=LabelEcho()) as pg:
        pg.wait_for_function("() => window.klane.S.pred !== null", timeout=10000)
        assert pg.is_checked("#t-cls") and pg.input_value("#o-label-alpha") == "100"  # the default view
        label = pg.evaluate("window.klane.S.label.label")
        grid = np.array(label).reshape(144, 150)[:, :144]
        rows, cols = np.nonzero(grid == 1)
        assert all(min(c) < 180 for c in klane.constants.LANE_COLOURS)

        cells = [[int(r), int(c)] for r, c in zip(rows[10:40], cols[10:40])]

        def cells_with_a_light_pixel() -> int:
            # lane-1 cells holding a light pixel (every channel >= 180): a ring no saturated lane colour has, so
            # the dot shows on a label cell of its own colour (a darker rim of orange read as the same lane)
            return pg.evaluate(
                """cells => { const g = document.getElementById('bev').getContext('2d');
                   return cells.filter(([r, c]) => { const d = g.getImageData(c * 4, r * 8, 4, 8).data;
                     for (let i = 0; i < d.length; i += 4) if (Math.min(d[i], d[i + 1], d[i + 2]) >= 180) return true;
                     return false; }).length; }""",
                cells,
            )

        assert cells_with_a_light_pixel() == 30  # every predicted cell shows a dot on the orange label cell
        pg.uncheck("#t-cls")
        assert cells_with_a_light_pixel() == 0
        assert first_cell(label, 1)  # the label is drawn under the dots


@pytest.mark.slow  # ~1.6 s
def test_a_frame_with_the_keyboard_but_for_the_points(browser, tree):
    with open_app(browser, tree) as pg:
        pg.keyboard.press("?")
        assert pg.locator("#keys-help").is_visible() and "renumber" in pg.text_content("#keys-help")
        pg.keyboard.press("Escape")
        assert not pg.locator("#keys-help").is_visible()
        pg.focus("#chip-urban")  # condition chips take the focus (Tab) and toggle with Enter
        pg.keyboard.press("Enter")
        pg.wait_for_function("() => document.getElementById('f-count').textContent.startsWith('3 frames')")
        pg.keyboard.press("Space")
        pg.wait_for_function("() => document.getElementById('f-count').textContent.startsWith('5 frames')")
        pg.locator("#frame-list").focus()
        pg.keyboard.press("Alt+Digit4")
        assert pg.evaluate("window.klane.S.view") == "label"
        pg.keyboard.press("u")  # the next frame without a label
        wait_frame(pg, TS["unlabelled"])
        wait_text(pg, "#label-start-msg", "starting point")
        pg.keyboard.press("3")
        pg.keyboard.press("x")  # lane 3: no line
        assert pg.is_checked("#noline-3")
        pg.keyboard.press("s")
        wait_saved(pg)
        path = klane.io.frame_paths(tree, "seq_1", TS["unlabelled"], "train")["label"]
        assert sorted(np.unique(L.grid_of(klane.io.read_label(path)))) == [1, 2, 4, 255]
        pg.keyboard.press("Alt+Digit1")
        assert pg.evaluate("window.klane.S.view") == "view"
