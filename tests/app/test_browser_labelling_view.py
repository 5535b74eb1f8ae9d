"""The app in headless Chromium: the labelling tool's BEV view by default, its legend, and the tool's border snap."""

from __future__ import annotations

import numpy as np
import pytest

import klane.bev
import klane.io
import klane.labels
from tests.app.test_browser import click_image
from tests.app.test_browser_views import open_app
from tests.app.tree import TS

pytestmark = pytest.mark.browser

CANVAS_RGB = """id => { const c = document.getElementById(id), d = c.getContext('2d').getImageData(0, 0, c.width,
    c.height).data; return [c.width, c.height, Array.from(d.filter((_, i) => i % 4 !== 3))]; }"""


def canvas_rgb(pg, cid: str) -> np.ndarray:
    w, h, data = pg.evaluate(CANVAS_RGB, cid)
    return np.array(data, np.uint8).reshape(h, w, 3)


@pytest.mark.slow  # ~17.9 s
def test_default_view_is_the_labelling_tools_pixel_for_pixel_with_its_legend(browser, tree):
    rec = klane.io.DatasetIndex(tree).frame(TS["train_a"])
    want = klane.bev.render_bev_image(klane.io.read_pcd(rec.paths["pc"]))
    with open_app(browser, tree) as pg:
        assert pg.input_value("#bev-style") == "tool"
        for box in ("#t-label", "#t-cls", "#t-conf"):
            pg.uncheck(box)
        shown = canvas_rgb(pg, "bev")
        np.testing.assert_array_equal(shown, want)  # red and green discs, faint grey asphalt
        r, g, b = shown[..., 0], shown[..., 1], shown[..., 2]
        assert ((g > 0) & (r == 0)).sum() > 500 and ((r > 0) & (r == g) & (g == b)).any()  # paint dots, asphalt
        legend = pg.locator("#view-view .legend").text_content()
        for words in ("BEV (labelling tool)", "grey pixel", "red disc, radius 2 px", "green disc, radius 1 px"):
            assert words in legend
        assert "labelling tool" in pg.locator("#view-label .legend").text_content()  # the Label tab says it too
        pg.select_option("#bev-style", "grey")
        pg.wait_for_function("() => window.klane.S.bevImg.src.includes('style=grey')")
        grey = canvas_rgb(pg, "bev")
        assert (grey[..., 0] == grey[..., 2]).all() and grey.any()
        assert "BEV (grey levels)" in pg.locator("#view-view .legend").text_content()
        pg.reload()  # the choice is remembered
        pg.wait_for_selector("body[data-ready='1']", timeout=15000)
        assert pg.input_value("#bev-style") == "grey"


@pytest.mark.slow  # ~1.4 s
def test_clicks_snap_to_the_border_cell_edge_as_the_tools_do(browser, tree):
    rng = np.random.default_rng(0)
    cols = np.concatenate([rng.integers(-3, 580, 1500), np.arange(0, 12), np.arange(564, 576), [0, 575] * 6])
    rows = np.concatenate([rng.integers(-3, 1156, 1500), [0, 7, 8, 1143, 1144, 1151] * 4, np.arange(1140, 1152)])
    with open_app(browser, tree) as pg:
        got = pg.evaluate(
            "ps => ps.map(([c, r]) => window.klane.editor.snapClick(c, r))", np.stack([cols, rows], 1).tolist()
        )
        want_c, want_r, inside = klane.labels.snap_click(cols, rows)
        for g, c, r, ok in zip(got, want_c, want_r, inside):
            assert (g is None) == (not ok) and (g is None or g == [int(c), int(r)])
        assert sum(g is None for g in got) > 10  # some clicks fell outside the image
        # Real clicks: near the top border (row 3) and near the left border (col 6) snap; the middle does not.
        pg.click("#tabs button[data-view=label]")
        pg.click("#l-new")
        click_image(pg, [(300.5, 3.5), (6.5, 500.5), (300.5, 600.5)])
        lane = pg.evaluate("window.klane.editor.lanes[String(window.klane.editor.lane)]")
        # A screen pixel spans more than one image pixel at this zoom: the middle click lands within one pixel.
        assert all(v % 1 == 0.5 for p in lane for v in p)  # on pixel centres
        assert lane[0][1] == 0.5 and abs(lane[0][0] - 300.5) <= 1  # the top band: row 0
        assert lane[1][0] == 4.5 and abs(lane[1][1] - 500.5) <= 1  # the left band: col 6 -> its cell's edge, 4
        assert abs(lane[2][0] - 300.5) <= 1 and abs(lane[2][1] - 600.5) <= 1  # the middle: not snapped
