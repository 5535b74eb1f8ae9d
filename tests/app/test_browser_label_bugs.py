"""The labeller's front-end bugs of issue 28 item 4, each reproduced in headless Chromium: the final-label preview
showing an older state (an older request answered later won), undo after Delete lane leaving New-lane mode, the
toolbar off-screen at 1280 x 720 and 1366 x 768, the final label clipped and the BEV mostly margin at 2560 x 1440,
a reload losing the frame, tab and zoom, and the start message hiding the proposals' hint."""

from __future__ import annotations

import numpy as np
import pytest

import klane.io
from tests.app.test_browser import canvas_sum, click_image
from tests.app.test_browser_labelling import wait_saved
from tests.app.test_browser_views import goto, open_app
from tests.app.tree import TS

pytestmark = pytest.mark.browser

# window.fetch with a hook: the next /api/label/preview answer is held back window.klaneDelayPreview ms
DELAY_PREVIEW = """() => {
  const orig = window.fetch;
  window.klaneDelayPreview = 0;
  window.fetch = async (url, opts) => {
    const d = String(url).includes('/api/label/preview') ? window.klaneDelayPreview : 0;
    if (d) window.klaneDelayPreview = 0;
    const res = await orig(url, opts);
    if (d) await new Promise(r => setTimeout(r, d));
    return res;
  };
}"""
# the final label's grid cells (columns 0..143) as lane ids from the preview canvas's colours (255: none)
PREVIEW_CELLS = """() => {
  const cv = document.getElementById('label-preview'), d = cv.getContext('2d').getImageData(0, 0, 150, 144).data;
  const colours = window.klane.S.info.lane_colours.map(c => c.join(','));
  const out = [];
  for (let r = 0; r < 144; r++) for (let c = 0; c < 144; c++) {
    const o = (r * 150 + c) * 4, k = colours.indexOf([d[o], d[o + 1], d[o + 2]].join(','));
    out.push(k < 0 ? 255 : k);
  }
  return out;
}"""


def label_tab(pg) -> None:
    pg.click("#tabs button[data-view=label]")
    pg.wait_for_function("() => window.klane.previewed > 0", timeout=10000)


def previewed(pg) -> int:
    return pg.evaluate("window.klane.previewed")


def settle(pg, n: int) -> None:
    pg.wait_for_function("n => window.klane.previewed > n", arg=n, timeout=10000)


@pytest.mark.slow  # ~1 s
def test_a_late_answer_to_an_older_preview_request_never_wins(browser, tree):
    with open_app(browser, tree) as pg:
        label_tab(pg)
        pg.evaluate(DELAY_PREVIEW)
        pg.keyboard.press("2")
        pg.evaluate("window.klaneDelayPreview = 1500")
        pg.keyboard.press("Delete")  # lane 2 goes: this preview's answer comes 1.5 s late
        pg.wait_for_timeout(300)  # past the debounce: the slow request is out
        n = previewed(pg)
        pg.keyboard.press("z")  # lane 2 back: a quick answer
        settle(pg, n)
        pg.wait_for_timeout(1600)  # the slow answer has arrived by now
        cells = np.array(pg.evaluate(PREVIEW_CELLS))
        assert (cells == 2).sum() > 50, "the preview shows the older state (lane 2 deleted)"


def _zigzag_label(tree) -> np.ndarray:
    """train_a's lane 1 with a kink of cells that no fitted polyline reproduces exactly."""
    path = klane.io.frame_paths(tree, "seq_1", TS["train_a"], "train")["label"]
    lab = klane.io.read_label(path)
    for r in range(40, 70, 2):
        c = int(np.flatnonzero(lab[r, :144] == 1)[0])
        lab[r, c], lab[r, c + 5] = 255, 1
    klane.io.write_label(path, lab, overwrite=True)
    return lab


@pytest.mark.slow  # ~1.5 s
def test_after_a_save_the_preview_shows_the_cells_saved(browser, tree):
    _zigzag_label(tree)
    with open_app(browser, tree) as pg:
        label_tab(pg)
        pg.keyboard.press("4")
        pg.keyboard.press(".")  # lane 4 moves; lane 1 (untouched) keeps its kinked cells in the saved label
        n = previewed(pg)
        pg.click("#l-save")
        wait_saved(pg)
        settle(pg, n)
        pg.wait_for_timeout(300)
        saved = np.array(pg.evaluate("window.klane.S.label.label")).reshape(144, 150)[:, :144].ravel()
        assert (saved == 1).sum() > 0
        assert np.array_equal(np.array(pg.evaluate(PREVIEW_CELLS)), saved)


@pytest.mark.slow  # ~1.3 s
def test_undo_after_delete_lane_continues_the_restored_lane(browser, tree):
    with open_app(browser, tree) as pg:
        label_tab(pg)
        pg.keyboard.press("2")
        before = pg.evaluate("window.klane.editor.lanes[2]")
        pg.keyboard.press("Backspace")
        assert pg.evaluate("window.klane.editor.lanes[2]") == []
        pg.keyboard.press("z")
        assert pg.evaluate("window.klane.editor.mode") == "continue"
        assert pg.evaluate("document.getElementById('l-continue').classList.contains('on')")
        click_image(pg, [(290.5, 600.5)])  # on the lane's line: inserted, not a new one-point lane
        after = pg.evaluate("window.klane.editor.lanes[2]")
        assert len(after) == len(before) + 1 and before[0] in after and before[-1] in after


def _fully_shown(pg, selector: str) -> bool:
    """Every corner of the element is on screen and the element itself is what shows there (not clipped)."""
    return pg.evaluate(
        """s => { const el = document.querySelector(s), b = el.getBoundingClientRect();
                  if (b.width < 1 || b.height < 1) return false;
                  return [[b.left + 1, b.top + 1], [b.right - 2, b.top + 1], [b.left + 1, b.bottom - 2], [b.right - 2, b.bottom - 2]]
                    .every(([x, y]) => { const hit = document.elementFromPoint(x, y); return !!hit && (hit === el || el.contains(hit)); }); }""",
        selector,
    )


@pytest.mark.slow  # ~3 s
@pytest.mark.parametrize("size", [(1280, 720), (1366, 768)])
def test_save_and_its_message_are_on_screen_on_small_screens(browser, tree, monkeypatch, size):
    import tests.app.test_browser_views as views

    monkeypatch.setattr(views, "VIEWPORT", {"width": size[0], "height": size[1]})
    with open_app(browser, tree) as pg:
        label_tab(pg)
        pg.keyboard.press("2")
        pg.keyboard.press(".")
        assert _fully_shown(pg, "#l-save")
        pg.click("#l-save")
        wait_saved(pg)
        msg = pg.locator("#label-msg").bounding_box()
        assert _fully_shown(pg, "#label-msg") and msg["width"] >= 200, msg


@pytest.mark.slow  # ~1.5 s
def test_large_screen_shows_the_whole_final_label_and_a_bev_without_wide_margins(browser, tree, monkeypatch):
    import tests.app.test_browser_views as views

    monkeypatch.setattr(views, "VIEWPORT", {"width": 2560, "height": 1440})
    with open_app(browser, tree) as pg:
        label_tab(pg)
        assert _fully_shown(pg, "#label-preview")
        box = pg.locator("#label-preview").bounding_box()
        assert box["width"] >= 248 and box["height"] >= 238
        shown = pg.evaluate(
            "(() => { const e = window.klane.editor; return e.cols * e.view.s / e.canvas.clientWidth; })()"
        )
        assert shown >= 0.65, f"the BEV image fills {shown:.0%} of its canvas"


@pytest.mark.slow  # ~2.5 s
def test_a_reload_keeps_the_frame_the_tab_and_the_zoom(browser, tree):
    with open_app(browser, tree) as pg:
        goto(pg, TS["test_a"])
        label_tab(pg)
        pg.click("#l-zoom-in")
        pg.click("#cam-in")
        bev, cam = pg.evaluate("window.klane.editor.view"), pg.evaluate("window.klane.cameraPane.view")
        pg.wait_for_function("() => location.hash.includes('tab=label')")
        pg.wait_for_timeout(300)
        pg.reload()
        pg.wait_for_selector("body[data-ready='1']", timeout=15000)
        pg.wait_for_function(
            "ts => window.klane.S.frame && window.klane.S.frame.ts === ts", arg=TS["test_a"], timeout=10000
        )
        assert pg.evaluate("window.klane.S.view") == "label"
        assert pg.evaluate("document.querySelector('#tabs button.active').dataset.view") == "label"
        pg.wait_for_function("() => window.klane.cameraPane.fitted")
        got = pg.evaluate("window.klane.editor.view"), pg.evaluate("window.klane.cameraPane.view")
        for want, have in zip((bev, cam), got):
            assert have == pytest.approx(want, abs=1e-3)
        assert "current" in pg.get_attribute(f"#frame-list li[data-ts='{TS['test_a']}']", "class")


@pytest.mark.slow  # ~1.5 s
def test_a_url_naming_no_such_frame_opens_the_first_one(browser, tree):
    with open_app(browser, tree) as pg:
        pg.goto(pg.url.split("#")[0] + "#frame=999999999999999&tab=nonsense&bev=x")
        pg.reload()
        pg.wait_for_selector("body[data-ready='1']", timeout=15000)
        pg.wait_for_function("ts => window.klane.S.frame && window.klane.S.frame.ts === ts", arg=TS["train_a"])
        assert pg.evaluate("window.klane.S.view") == "view"
        assert "999999999999999" in pg.text_content("#status")


@pytest.mark.slow  # ~1.5 s
def test_the_proposals_hint_stays_beside_the_start_message_and_has_a_legend_entry(browser, tree):
    from tests.app.test_labelling_api import FixedLanes

    with open_app(browser, tree, predictor=FixedLanes()) as pg:
        pg.click("#tabs button[data-view=label]")
        goto(pg, TS["unlabelled"])
        pg.wait_for_function("() => Object.keys(window.klane.editor.proposals).length === 4", timeout=15000)
        pg.wait_for_function("() => document.getElementById('label-start-msg').textContent.includes('starting point')")
        msg = pg.text_content("#label-start-msg")
        assert "a / A" in msg and "starting point" in msg, msg
        assert _fully_shown(pg, "#label-start-msg")
        legend = pg.text_content("#view-label .legend")
        assert "proposal" in legend and "a / A" in legend
        pg.wait_for_function("() => window.klane.S.camImg !== null")
        with_proposals = canvas_sum(pg, "label-camera")  # the camera pane draws them too (dashed)
        pg.evaluate("window.klane.editor.proposals = {}; window.klane.cameraPane.draw()")
        assert canvas_sum(pg, "label-camera") != with_proposals
        pg.evaluate("window.klane.editor.setProposals({2: [[1, 1], [2, 2]]})")
        pg.select_option("#model-select", "")  # no model: its proposals and their hint go with it
        pg.wait_for_function("() => !window.klane.S.info.models.active")
        assert pg.evaluate("Object.keys(window.klane.editor.proposals).length") == 0
        assert "a / A" not in pg.text_content("#label-start-msg")


@pytest.mark.slow  # ~1 s
def test_the_conditions_tab_says_an_unlabelled_frame(browser, tree):
    with open_app(browser, tree) as pg:
        goto(pg, TS["unlabelled"])
        pg.click("#tabs button[data-view=cond]")
        note = pg.text_content("#cond-note")
        assert "an unlabelled frame" in note and "a unlabelled" not in note, note


LINE = "1000,990.5,240,150,0.5,1.5,-0.5,0.1,-0.2,-0.4,"


@pytest.mark.slow  # ~1.5 s
def test_the_calibration_takes_the_10_value_line(browser, tree):
    with open_app(browser, tree) as pg:
        pg.click("#tabs button[data-view=calib]")
        pg.fill("#calib-line", "1000,990,240,150,0.5,1.5,-0.5,0.1,-0.2")  # nine values: refused, nothing changes
        pg.press("#calib-line", "Enter")
        assert "found 9" in pg.text_content("#calib-msg") and pg.input_value("#calib-fx") == "300"
        pg.fill("#calib-line", LINE.replace("1000", "0"))
        pg.press("#calib-line", "Enter")
        assert "fx" in pg.text_content("#calib-msg") and pg.input_value("#calib-fx") == "300"
        pg.fill("#calib-line", LINE)
        pg.press("#calib-line", "Enter")
        got = [float(pg.input_value(f"#calib-{k}")) for k in klane.io.Calibration.__dataclass_fields__]
        assert got == [float(v) for v in LINE.strip(",").split(",")]
        assert not pg.is_disabled("#calib-save")
        pg.click("#calib-reset")
        # pasted into one field, the whole line fills the form
        pg.evaluate(
            """line => { const dt = new DataTransfer(); dt.setData('text/plain', line);
                       document.getElementById('calib-yaw').dispatchEvent(new ClipboardEvent('paste', { clipboardData: dt, bubbles: true, cancelable: true })); }""",
            LINE.replace(",", " ").replace("  ", " "),
        )
        assert pg.input_value("#calib-fy") == "990.5" and pg.input_value("#calib-z") == "-0.4"
        pg.click("#calib-save")
        pg.wait_for_function("() => document.getElementById('calib-msg').textContent.startsWith('saved')")
    calib = klane.io.read_calib(tree / "train" / "seq_1" / "calib_seq.txt")
    assert calib.as_list() == [float(v) for v in LINE.strip(",").split(",")]


@pytest.mark.slow  # ~1 s
def test_the_whole_bev_stays_clickable_when_the_toolbar_wraps(browser, tree):
    """A long start message (the drift warning names every lane that is off) wraps the toolbar and makes the BEV
    canvas shorter: the fitted view follows, so the near edge (where lanes start) is still on the canvas and a click
    there adds a point (it fell on the status bar below, and was lost)."""
    with open_app(browser, tree) as pg:
        label_tab(pg)
        pg.evaluate(
            "document.getElementById('label-start-msg').textContent = 'off the paint: ' + 'lane 3 56 cm left, '.repeat(12)"
        )
        pg.wait_for_timeout(200)
        h = pg.evaluate("window.klane.editor.canvas.clientHeight")
        bottom = pg.evaluate("window.klane.editor.toScreen([0, window.klane.editor.rows])[1]")
        assert bottom <= h + 0.5, (bottom, h)
