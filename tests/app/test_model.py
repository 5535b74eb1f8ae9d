"""The app with a real (tiny, untrained) network checkpoint: predictions, F1 and the Explain panel."""

from __future__ import annotations

import base64
import io

import numpy as np
import pytest
from PIL import Image

from tests.app.live import live_server
from tests.app.tree import TS

torch = pytest.importorskip("torch")

# A network forward and the explain pictures take several seconds on CPU: slow tests (CI runs them).
pytestmark = pytest.mark.slow

TINY = {"encoder_channels": 4, "hidden_dim": 64, "heads": 2, "dim_head": 8, "mlp_dim": 32, "c_out": 8, "head_hidden": 8}


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    from klane.models import build, save_checkpoint

    torch.manual_seed(0)
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.pt", build("pillars-gfc-t3", **TINY), epoch=1)


@pytest.fixture(scope="module")
def predictor(ckpt):
    from klane.app.predict import checkpoint_predictor

    return checkpoint_predictor(ckpt)


def test_checkpoint_prediction_and_explain(tree, predictor):
    from fastapi.testclient import TestClient

    from klane.app.server import create_app

    client = TestClient(create_app(tree, predictor=predictor), base_url="http://127.0.0.1:8765")
    info = client.get("/api/info").json()
    assert info["model"]["explain"] is True and "pillars-gfc-t3" in info["model"]["name"]
    body = client.get(f"/api/frames/{TS['train_a']}/prediction").json()
    assert len(body["conf"]) == 144 * 144 and 0 <= body["f1"]["conf"] <= 1
    # the app's prediction is the model's own output on the same input
    with torch.no_grad():
        import klane.io
        from klane.data.batches import frame_batch

        rec = klane.io.DatasetIndex(tree).frame(TS["train_a"])
        out = predictor.model(frame_batch(predictor.model, rec))
    conf = np.clip(np.round(out["conf"][0].numpy() * 255), 0, 255).astype(np.uint8)
    np.testing.assert_array_equal(np.array(body["conf"]).reshape(144, 144), conf)
    res = client.get(f"/api/frames/{TS['train_a']}/explain?row=60&col=50")
    assert res.status_code == 200, res.text
    images = res.json()["images"]
    assert len(images) == 3 and res.json()["query"] == [60, 50]
    for im in images:
        arr = np.asarray(Image.open(io.BytesIO(base64.b64decode(im["png"]))))
        assert list(arr.shape) == im["shape"] and min(arr.shape[:2]) > 100


def test_missing_checkpoint_is_a_clear_error(tmp_path):
    from klane.app.predict import checkpoint_predictor

    with pytest.raises(FileNotFoundError, match="nothing.pt"):
        checkpoint_predictor(tmp_path / "nothing.pt")


@pytest.mark.browser
def test_explain_panel_in_browser(tree, predictor, browser):
    from klane.app.server import create_app

    with live_server(create_app(tree, predictor=predictor)) as url:
        pg = browser.new_page(viewport={"width": 1400, "height": 900})
        pg.goto(url)
        pg.wait_for_selector("body[data-ready='1']", timeout=15000)
        pg.wait_for_function("() => window.klane.S.pred !== null", timeout=20000)
        assert pg.text_content("#f1-conf") != "" and "F1" in pg.text_content("#metrics")
        pg.click("#tabs button[data-view=explain]")
        pg.click("#explain-default")
        pg.wait_for_function("() => document.querySelectorAll('#explain-images img').length === 3", timeout=30000)
        pg.wait_for_function("() => document.getElementById('explain-note').textContent.includes('3 pictures')")
        pg.evaluate("document.getElementById('explain-images').innerHTML = ''")
        box = pg.locator("#explain-bev").bounding_box()
        pg.mouse.click(box["x"] + box["width"] * 72.5 / 144, box["y"] + box["height"] * 36.5 / 144)
        pg.wait_for_function("() => document.querySelectorAll('#explain-images img').length === 3", timeout=20000)
        assert pg.evaluate("window.klane.S.explainQuery") == [36, 72]
        pg.close()
