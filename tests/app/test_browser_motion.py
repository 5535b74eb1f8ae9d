"""The accumulated BEV in the Label tab (static/motion.js): `b` or the checkbox shows the neighbouring frames
registered by ego motion in the editor, follows the frame and the span, and says why when a sequence has no ego
motion."""

from __future__ import annotations

import pytest

from klane.io.poses import poses_path
from tests.app.drive_tree import SEQ, build_drive, ts_of
from tests.app.test_browser import wait_frame
from tests.app.test_browser_labelling import wait_text
from tests.app.test_browser_views import goto, open_app

pytestmark = pytest.mark.browser

GREEN = """which => { const img = which === 'editor' ? window.klane.editor.image : window.klane.S.bevImg;
  const c = document.createElement('canvas'); c.width = img.naturalWidth; c.height = img.naturalHeight;
  const g = c.getContext('2d'); g.drawImage(img, 0, 0); const d = g.getImageData(0, 0, c.width, c.height).data;
  let n = 0; for (let i = 0; i < d.length; i += 4) if (d[i + 1] > 100 && d[i] < 60) n++; return n; }"""


@pytest.mark.slow  # ~3 s
def test_accumulated_bev_toggle_follows_the_frame(browser, tmp_path):
    tree = build_drive(tmp_path / "KLane")
    with open_app(browser, tree, first=ts_of(0)) as pg:
        pg.click("#tabs button[data-view=label]")
        goto(pg, ts_of(2))
        own = pg.evaluate(GREEN, "frame")
        assert pg.evaluate(GREEN, "editor") == own  # off: the frame's own view
        pg.keyboard.press("b")
        wait_text(pg, "#l-accum-msg", "5 frames registered")  # 2 before, 2 after, the frame
        assert pg.is_checked("#l-accum")
        assert pg.evaluate(GREEN, "editor") > 2 * own  # the neighbours' paint fills the lines
        assert pg.evaluate(GREEN, "frame") == own  # the frame's own view is kept for the checker
        pg.select_option("#l-accum-n", "1")
        wait_text(pg, "#l-accum-msg", "3 frames registered")
        goto(pg, ts_of(4))  # the last frame: one before only
        wait_text(pg, "#l-accum-msg", "2 frames registered")
        pg.keyboard.press("b")
        assert not pg.is_checked("#l-accum") and pg.text_content("#l-accum-msg") == ""
        assert pg.evaluate("() => window.klane.editor.image === window.klane.S.bevImg")


@pytest.mark.slow  # ~2 s
def test_a_sequence_without_ego_motion_says_so(browser, tmp_path):
    tree = build_drive(tmp_path / "KLane")
    poses_path(tree, SEQ).unlink()
    with open_app(browser, tree, first=ts_of(0)) as pg:
        pg.click("#tabs button[data-view=label]")
        pg.click("#l-accum")
        text = wait_text(pg, "#l-accum-msg", "no ego motion")
        assert "train/seq_1/.klane-ego-poses.txt" in text
        assert pg.evaluate("() => window.klane.editor.image === window.klane.S.bevImg")
        wait_frame(pg, ts_of(0))
