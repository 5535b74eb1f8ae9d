"""The review states in the page: per-sequence progress above the frame list, a mark on each frame, the reviewer
pass (W) stepping through the labelled frames with r (reviewed) and e (needs fix), and a label saved after its
review is "labelled" again."""

from __future__ import annotations

import json
import shutil

import pytest

from tests.app.test_browser import app_page, wait_frame
from tests.app.tree import TS

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def _kept(root) -> dict:
    path = root / "train" / "seq_1" / ".klane-vertices" / "review_states.json"
    return {ts: e["state"] for ts, e in json.loads(path.read_text())["frames"].items()} if path.exists() else {}


def _wait_text(pg, selector: str, text: str) -> None:
    pg.wait_for_function(
        "([s, t]) => (document.querySelector(s) || {}).textContent?.includes(t)", arg=[selector, text], timeout=10000
    )


def _page(browser, root):
    """The app on ``root`` in a 1400 x 900 page at its first train frame; no page error may occur."""
    return app_page(browser, root, TS["train_a"])


def test_the_reviewer_pass_marks_frames_and_shows_progress(browser, _tree_template, tmp_path):
    root = tmp_path / "KLane"
    shutil.copytree(_tree_template, root)
    with _page(browser, root) as pg:
        _wait_text(pg, "#review-progress [data-seq=seq_1]", "2/3 labelled · 0 reviewed")
        pg.click("#tabs button[data-view=label]")
        pg.keyboard.press("W")  # the reviewer pass: View tab, the label drawn
        assert pg.evaluate("window.klane.S.view") == "view" and pg.is_checked("#t-label")
        _wait_text(pg, "#review-state", "review: labelled")
        pg.keyboard.press("r")
        wait_frame(pg, TS["train_b"])  # on to the next labelled frame
        _wait_text(pg, "#review-state", "review: labelled")
        pg.keyboard.press("e")
        wait_frame(pg, TS["test_a"])  # the unlabelled frame between is skipped
        assert _kept(root) == {TS["train_a"]: "reviewed", TS["train_b"]: "needs-fix"}
        _wait_text(pg, "#review-progress [data-seq=seq_1]", "1 reviewed · 1 need a fix")
        marks = {ts: pg.get_attribute(f"#frame-list li[data-ts='{ts}']", "data-review") for ts in TS.values()}
        assert marks == {
            TS["train_a"]: "reviewed",
            TS["train_b"]: "needs-fix",
            TS["unlabelled"]: "unlabelled",
            TS["test_a"]: "labelled",
            TS["test_b"]: "labelled",
        }
        pg.click("#rv-pass")  # the pass off; the labeller goes to the frame sent back, fixes it, saves: labelled again
        pg.click("#rv-next-fix")
        wait_frame(pg, TS["train_b"])
        _wait_text(pg, "#review-state", "review: needs fix")
        pg.click("#tabs button[data-view=label]")
        pg.keyboard.press("2")
        pg.keyboard.press(".")
        pg.keyboard.press("s")
        pg.wait_for_function(
            "() => document.getElementById('label-msg').textContent.startsWith('saved')", timeout=10000
        )
        pg.click("#tabs button[data-view=view]")
        _wait_text(pg, "#review-state", "review: labelled")
        _wait_text(pg, "#review-progress [data-seq=seq_1]", "1 reviewed")
        assert pg.get_attribute(f"#frame-list li[data-ts='{TS['train_b']}']", "data-review") == "labelled"


def test_an_imported_drive_goes_into_the_test_split_from_the_conditions_tab(browser, _tree_template, tmp_path):
    import klane.io

    root = tmp_path / "KLane"
    shutil.copytree(_tree_template, root)
    with _page(browser, root) as pg:
        pg.click("#tabs button[data-view=cond]")
        _wait_text(pg, "#split-box", "Put into the test split")
        pg.check("#split-curve")
        pg.check("#split-occ1")
        pg.check("#split-seq")  # the whole sequence's labelled train frames
        pg.click("#split-test")
        _wait_text(pg, "#split-msg", "moved 2 frames into test")
        descs = klane.io.read_test_descriptions(root / "description_frames_test.txt")
        for ts in (TS["train_a"], TS["train_b"]):
            assert set(descs[ts].conditions) == {"urban", "daylight", "curve", "occ1"}
            assert (root / "test" / f"bev_tensor_label_{ts}.pickle").is_file()
        wait_frame(pg, TS["train_a"])
        pg.wait_for_function("() => window.klane.S.frame.split === 'test' && window.klane.S.cond.is_test")
        assert pg.is_checked("#cond-curve") and pg.is_checked("#cond-occ1")  # its conditions are editable now
        _wait_text(pg, "#split-box", "Move back to train")
