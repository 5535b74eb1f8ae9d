"""A tree's text never runs as script in the page (issue 26): hostile words in every place the page shows tree text.

The tree's folder name (so every message naming a file), description.txt words, a draft line of description_frames_test.txt,
a calibration file's value, a broken label file, the model's name and its error messages all carry markup that
runs script when it reaches ``innerHTML`` raw. The page must show each literally, create no element from it, run
nothing (no handler, no dialog) and report no Content-Security-Policy violation.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

import klane.io
import klane.labels
from tests.app.live import live_server
from tests.app.tree import TS

pytestmark = pytest.mark.browser

# Each runs script where it lands in markup raw; none holds a comma (description files split words there) or "/"
# (the tree's folder is named after the first).
IMG = "<img src=x onerror=window.__pwned.push('img')>"
SVG = "<svg onload=window.__pwned.push('svg')>"
QUOTE = "\"'><img src=x onerror=alert('quote')>"
SCRIPT = "<\u002fscript><script>window.__pwned.push('script')<\u002fscript>"
HOSTILE = (IMG, SVG, QUOTE, SCRIPT)

WATCH = """
window.__pwned = [];
window.__csp = [];
document.addEventListener('securitypolicyviolation', e => window.__csp.push(e.violatedDirective + ' ' + e.blockedURI));
"""


class HostileModel:
    """A predictor whose name is markup and whose error on one frame quotes markup."""

    name = f"model {IMG}"
    model = None

    def predict(self, record):
        if record.ts == TS["train_b"]:
            raise ValueError(f"bad frame {SVG}")
        label = klane.io.read_label(record.paths["label"]) if record.has("label") else None
        grid = klane.labels.grid_of(label) if label is not None else np.full((144, 144), 255, np.uint8)
        return {"conf": (grid != 255).astype(np.float32), "cls": grid}


def hostile_tree(template, tmp_path):
    root = tmp_path / IMG / "KLane"  # every message naming a file of the tree carries the folder's name
    shutil.copytree(template, root)
    seq_1 = root / "train" / "seq_1"
    (seq_1 / "description.txt").write_text("urban,daylight," + ",".join(HOSTILE) + "\n", encoding="utf-8")
    calib = root / "train" / "seq_2" / "calib_seq.txt"
    calib.write_text("1,2,3,4,5,6,7,8,9," + SVG + "\n", encoding="utf-8")
    return root


def leaked(pg) -> dict:
    return pg.evaluate(
        """() => ({
            pwned: window.__pwned,
            csp: window.__csp,
            elements: [...document.querySelectorAll('body img, body svg, body iframe, script:not([src^="/static/"]):not(#klane-boot)')]
                .filter(e => !e.closest('#explain-images')).map(e => e.outerHTML.slice(0, 80)),
        })"""
    )


@pytest.mark.slow  # ~4 s
def test_hostile_tree_text_shows_literally_and_runs_nothing(browser, _tree_template, tmp_path):
    from klane.app.server import create_app

    root = hostile_tree(_tree_template, tmp_path)
    dialogs, errors = [], []
    with live_server(create_app(root, predictor=HostileModel())) as url:
        ctx = browser.new_context(viewport={"width": 1400, "height": 900})
        ctx.add_init_script(WATCH)
        pg = ctx.new_page()
        pg.on("dialog", lambda d: (dialogs.append(d.message), d.dismiss()))
        pg.on("pageerror", lambda e: errors.append(str(e)))
        pg.goto(url)
        pg.wait_for_selector("body[data-ready='1']", timeout=15000)
        pg.wait_for_function("ts => window.klane.S.frame && window.klane.S.frame.ts === ts", arg=TS["train_a"])

        info = pg.text_content("#frame-info")
        for word in HOSTILE:  # description.txt's words, literally, and flagged as klane check flags them
            assert word in info, (word, info)
        assert "unknown condition word" in info
        assert IMG in pg.text_content("#root-info")
        pg.wait_for_function("() => document.getElementById('metrics').textContent.includes('F1')", timeout=15000)
        assert HostileModel.name in pg.text_content("#metrics")
        assert HostileModel.name in pg.text_content("#model-select")
        for view in ("calib", "cond", "label", "desc", "view"):
            pg.click(f"#tabs button[data-view={view}]")
        pg.wait_for_function("() => window.klane.S.desc !== null")
        pg.click("#tabs button[data-view=desc]")
        text = pg.input_value("#desc-text")
        pg.fill("#desc-text", text + f"{TS['test_b']},2, night, {QUOTE}, occ1\n")  # a bad line with markup
        pg.click("#desc-check")
        pg.wait_for_function("() => document.getElementById('desc-problems').textContent.length > 0")
        assert repr(QUOTE) in pg.text_content("#desc-problems")  # messages quote a word as Python's repr
        pg.click("#desc-save")
        pg.wait_for_function("() => document.getElementById('desc-msg').textContent.includes('not saved')")
        assert repr(QUOTE) in pg.text_content("#desc-msg")
        pg.fill("#desc-text", text)
        pg.click("#tabs button[data-view=view]")

        pg.keyboard.press("j")  # train_b: the model's error quotes markup
        pg.wait_for_function("() => document.getElementById('metrics').textContent.includes('prediction')")
        assert SVG in pg.text_content("#metrics")
        for _ in range(3):  # the test frames of seq_2: the calibration file's value and the bad line
            pg.keyboard.press("j")
            pg.wait_for_timeout(300)
        pg.wait_for_function("() => document.getElementById('frame-info').textContent.includes('calibration value')")
        assert SVG in pg.text_content("#frame-info")
        assert IMG in pg.text_content("#frame-info")  # the tree's folder in the file's name

        for view in ("calib", "cond", "label", "desc", "view"):
            pg.click(f"#tabs button[data-view={view}]")
        pg.wait_for_timeout(200)
        got = leaked(pg)
        ctx.close()
    assert got == {"pwned": [], "csp": [], "elements": []}, got
    assert dialogs == [] and errors == [], (dialogs, errors)


def test_every_response_has_a_strict_content_security_policy(tree):
    from fastapi.testclient import TestClient

    from klane.app.server import create_app

    client = TestClient(create_app(tree), base_url="http://127.0.0.1:8765")
    for path in ("/", "/static/app.js", "/api/info", f"/api/frames/{TS['train_a']}", "/api/no-such-route"):
        res = client.get(path)
        csp = res.headers.get("content-security-policy", "")
        directives = dict((d.strip().split(" ", 1) + [""])[:2] for d in csp.split(";") if d.strip())
        assert directives.get("script-src") == "'self'", (path, csp)
        for name, value in {"object-src": "'none'", "base-uri": "'none'", "frame-ancestors": "'none'"}.items():
            assert directives.get(name) == value, (path, name, csp)
        assert directives.get("connect-src") == "'self'", (path, csp)
        assert res.headers.get("x-content-type-options") == "nosniff", path
    page = client.get("/").text
    assert "<script>" not in page  # no inline script: script-src 'self' would block it
