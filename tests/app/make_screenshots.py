"""Screenshots of every view of the app for the README (docs/img/app_*.png), taken with headless Chromium.

    python -m tests.app.make_screenshots [--tree DIR] [--ckpt CKPT] [--out docs/img] [--views view label ...]

Without --tree a small synthetic tree is generated (klane synth); without --ckpt the View uses the heuristic
detector and the Explain view a tiny untrained GFC-T network (the panel's layout, not a trained model's maps).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from tests.app.live import CHROMIUM, CHROMIUM_ARGS, live_server

VIEWS = ("view", "calib", "cond", "label", "desc", "explain")


def _tiny_predictor(tmp: Path):
    import torch

    from klane.app.predict import checkpoint_predictor
    from klane.models import build, save_checkpoint

    torch.manual_seed(0)
    tiny = {
        "encoder_channels": 4,
        "hidden_dim": 64,
        "heads": 2,
        "dim_head": 8,
        "mlp_dim": 32,
        "c_out": 8,
        "head_hidden": 8,
    }
    return checkpoint_predictor(save_checkpoint(tmp / "tiny.pt", build("pillars-gfc-t3", **tiny), epoch=0))


def _shoot(url: str, out: Path, views: list[str], first_test: bool) -> None:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1600, "height": 1000})
        page.goto(url)
        page.wait_for_selector("body[data-ready='1']", timeout=30000)
        if first_test:
            page.select_option("#f-split", "test")
            page.wait_for_function("() => window.klane.S.frame && window.klane.S.frame.split === 'test'")
        page.wait_for_function(
            "() => !window.klane.S.info.models.active || window.klane.S.pred !== null", timeout=60000
        )
        time.sleep(1.0)
        for view in views:
            page.click(f"#tabs button[data-view={view}]")
            if view == "view":
                page.check("#t-conf")
                page.check("#t-points")
            if view == "label":
                page.keyboard.press("2")
            if view == "desc":
                page.wait_for_function("() => document.getElementById('desc-text').value.length > 0")
            if view == "explain":
                box = page.locator("#explain-bev").bounding_box()
                page.mouse.click(box["x"] + box["width"] * 0.45, box["y"] + box["height"] * 0.4)
                page.wait_for_function(
                    "() => document.querySelectorAll('#explain-images img').length > 0", timeout=120000
                )
            time.sleep(1.0)
            page.screenshot(path=str(out / f"app_{view}.png"))
            print(f"wrote {out / f'app_{view}.png'}")
        browser.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tree", type=Path)
    parser.add_argument("--ckpt", type=Path)
    parser.add_argument("--out", type=Path, default=Path("docs/img"))
    parser.add_argument("--views", nargs="+", default=list(VIEWS), choices=VIEWS, help="the views to shoot")
    args = parser.parse_args(argv)
    from klane.app.models import ModelCatalog
    from klane.app.predict import checkpoint_predictor
    from klane.app.server import create_app

    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        tree = args.tree
        if tree is None:
            from klane.sim import generate

            tree = generate(tmp / "KLane", frames=4, seed=7, preset="small", pcd_format="binary")
        catalog = ModelCatalog(heuristic=True)
        catalog.select("heuristic")
        views = [v for v in VIEWS if v in args.views and v != "explain"]
        if views:
            with live_server(create_app(tree, models=catalog)) as url:
                _shoot(url, args.out, views, first_test=True)
        if "explain" in args.views:
            explainer = checkpoint_predictor(args.ckpt) if args.ckpt else _tiny_predictor(tmp)
            with live_server(create_app(tree, predictor=explainer)) as url:
                _shoot(url, args.out, ["explain"], first_test=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
