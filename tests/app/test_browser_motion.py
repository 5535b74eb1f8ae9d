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


def _columns(pg) -> dict[str, float]:
    """Mean image column of each lane in the editor."""
    return pg.evaluate(
        """() => Object.fromEntries(Object.entries(window.klane.editor.lanes).filter(([, p]) => p.length)
          .map(([k, p]) => [k, p.reduce((s, q) => s + q[0], 0) / p.length]))"""
    )


@pytest.mark.slow  # ~3 s
def test_propagated_lanes_move_with_the_car_and_shift_moves_them_all(browser, tmp_path):
    tree = build_drive(tmp_path / "KLane", labelled=(0,))
    with open_app(browser, tree, first=ts_of(0)) as pg:
        pg.click("#tabs button[data-view=label]")
        goto(pg, ts_of(1))
        text = wait_text(pg, "#label-start-msg", "starting point")
        assert "moved by ego motion" in text and "off the paint" not in text
        before = _columns(pg)
        assert sorted(before) == ["1", "2", "3", "4"]
        pg.keyboard.press("Shift+Period")  # every lane one label cell (4 image pixels of 4 cm) right
        after = _columns(pg)
        assert {k: round(after[k] - before[k], 6) for k in before} == {k: 4.0 for k in before}
        pg.keyboard.press("z")  # one undo step
        assert _columns(pg) == pytest.approx(before)
        pg.keyboard.press("2")
        pg.keyboard.press("Alt+Comma")  # the selected lane alone, 4 cm left
        moved = _columns(pg)
        assert moved["2"] == pytest.approx(before["2"] - 1) and moved["1"] == pytest.approx(before["1"])


@pytest.mark.slow  # ~2 s
def test_lanes_copied_without_ego_motion_warn_of_the_drift(browser, tmp_path):
    tree = build_drive(tmp_path / "KLane", labelled=(0,))
    poses_path(tree, SEQ).unlink()
    with open_app(browser, tree, first=ts_of(0)) as pg:
        pg.click("#tabs button[data-view=label]")
        goto(pg, ts_of(1))
        text = wait_text(pg, "#label-start-msg", "off the paint")
        assert "moved by ego motion" not in text and "lane 1 " in text and "right" in text
        assert "error" in pg.get_attribute("#label-start-msg", "class")
