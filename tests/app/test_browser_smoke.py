"""Smoke tests of the page in the default suite: it loads, a frame draws, a label saves (one server, one browser
page for all of them; a few seconds together).

Skipped, with the reason, only where /usr/bin/chromium or playwright is missing; under CI=true they fail instead
(tests/app/conftest.py's ``browser`` fixture).
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

import klane.io
import klane.labels
from tests.app.live import live_server
from tests.app.test_browser import canvas_sum, click_image, wait_frame
from tests.app.tree import TS

pytestmark = pytest.mark.browser

WATCH = """
window.__csp = [];
document.addEventListener('securitypolicyviolation', e => window.__csp.push(e.violatedDirective + ' ' + e.blockedURI));
"""


@pytest.fixture(scope="module")
def smoke(browser, _tree_template, tmp_path_factory):
    """(page, tree, page errors): the app on a copy of the small tree, its first frame on screen."""
    from klane.app.server import create_app

    root = tmp_path_factory.mktemp("smoke") / "KLane"
    shutil.copytree(_tree_template, root)
    errors: list[str] = []
    with live_server(create_app(root)) as url:
        ctx = browser.new_context(viewport={"width": 1400, "height": 900})
        ctx.add_init_script(WATCH)
        pg = ctx.new_page()
        pg.on("pageerror", lambda e: errors.append(str(e)))
        pg.goto(url)
        pg.wait_for_selector("body[data-ready='1']", timeout=15000)
        wait_frame(pg, TS["train_a"])
        yield pg, root, errors
        ctx.close()


def test_the_page_loads_with_its_frame_list_and_no_error(smoke):
    pg, _, errors = smoke
    assert pg.locator("#frame-list li").count() == len(TS)
    assert "5 frames" in pg.text_content("#root-info")
    assert errors == [] and pg.evaluate("window.__csp") == []


def test_a_frame_draws_its_bev_and_camera(smoke):
    pg, _, _ = smoke
    pg.wait_for_function("() => window.klane.S.camImg !== null", timeout=10000)
    pg.evaluate("window.klane.setView('view')")
    assert canvas_sum(pg, "bev") > 0
    assert canvas_sum(pg, "camera") > 0
    pg.keyboard.press("j")
    wait_frame(pg, TS["train_b"])  # a frame without a BEV pickle: drawn from its cloud
    assert canvas_sum(pg, "bev") > 0


def test_a_drawn_label_saves_to_the_tree(smoke):
    pg, root, errors = smoke
    pg.click("#tabs button[data-view=label]")
    pg.select_option("#l-start-from", "none")
    pg.locator(f"#frame-list li[data-ts='{TS['unlabelled']}']").click()
    wait_frame(pg, TS["unlabelled"])
    pg.click("#lane-2")
    click_image(pg, [(300.5, 100.5), (300.5, 1100.5)])
    pg.click("#l-save")
    pg.wait_for_function("() => document.getElementById('label-msg').textContent.startsWith('saved')", timeout=10000)
    label = klane.io.read_label(klane.io.frame_paths(root, "seq_1", TS["unlabelled"], "train")["label"])
    assert set(np.unique(klane.labels.grid_of(label))) == {2, 255}
    assert errors == []
