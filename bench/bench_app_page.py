"""How fast the app's page loads and switches frames, measured in headless Chromium with the Performance API.

    python bench/bench_app_page.py [--frames 10] [--repeat 10]

Generates a K-Lane-Sim tree (``klane.sim.generate``, preset "small", real-size clouds and camera images), serves
it with ``klane app`` in its own process (as a user runs it: the server shares no interpreter with the browser
driver) and measures, in the browser:
- page load: navigation start -> the first frame drawn (``performance.mark("klane:frame-shown")``: its BEV and
  label on screen), cold (a fresh server with empty caches and a fresh browser context, ``--repeat`` times) and
  warm (a second load on the same server, its caches filled);
- frame switch: the ArrowRight key -> the next frame's BEV drawn (frame-shown), and -> its camera image and 3D
  points drawn too (``klane:camera-shown``, ``klane:points-shown``), for every frame, first visit (on the cold
  page) and revisit (on the warm page).
Targets (issue 19): page load <= 300 ms, switch to BEV <= 100 ms, switch to camera + 3D points <= 300 ms
(medians). Prints the figures (median and worst).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "src"), str(ROOT)]

SWITCH_JS = """async () => {
  const K = window.klane, before = K.S.token, names = ["klane:frame-shown", "klane:camera-shown", "klane:points-shown"];
  names.forEach(n => performance.clearMarks(n));
  const t0 = performance.now(), seen = n => performance.getEntriesByName(n).length > 0;
  document.dispatchEvent(new KeyboardEvent("keydown", {key: "ArrowRight", bubbles: true}));
  while (!(names.every(seen) && K.S.token > before)) await new Promise(r => setTimeout(r, 1));
  const at = n => performance.getEntriesByName(n)[0].startTime - t0;
  return [at("klane:frame-shown"), Math.max(at("klane:camera-shown"), at("klane:points-shown"))];
}"""
LOAD_JS = """() => performance.getEntriesByName("klane:frame-shown")[0].startTime"""


def _load(browser, url: str) -> tuple:
    page = browser.new_page(viewport={"width": 1600, "height": 1000})  # a new context: an empty browser cache
    page.goto(url)
    page.wait_for_function("() => performance.getEntriesByName('klane:frame-shown').length > 0")
    return page, page.evaluate(LOAD_JS)


def _switches(page, frames: int) -> list[list[float]]:
    page.wait_for_timeout(300)
    out = []
    for _ in range(1, frames):
        out.append(page.evaluate(SWITCH_JS))
        page.wait_for_timeout(150)  # let the prediction and the prefetch of the frame settle
    return out


def measure(tree: Path, frames: int, repeat: int) -> dict[str, list[float]]:
    """``repeat`` rounds, each on a fresh ``klane app`` process (empty caches): a cold load and its frame switches,
    then a warm load and its switches."""
    from playwright.sync_api import sync_playwright

    from tests.app.live import CHROMIUM, CHROMIUM_ARGS, app_process

    names = ("load_cold", "load_warm", "switch_bev_first", "switch_bev_again", "switch_all_first", "switch_all_again")
    out: dict[str, list[float]] = {name: [] for name in names}
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        for _ in range(repeat):
            with app_process(tree) as url:
                for cold in (True, False):
                    page, load_ms = _load(browser, url)
                    out["load_cold" if cold else "load_warm"].append(load_ms)
                    visit = "first" if cold else "again"
                    for bev, everything in _switches(page, frames):
                        out[f"switch_bev_{visit}"].append(bev)
                        out[f"switch_all_{visit}"].append(everything)
                    page.close()
        browser.close()
    return out


TARGETS = {"load": 300.0, "switch_bev": 100.0, "switch_all": 300.0}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--repeat", type=int, default=10, help="rounds, each on a fresh server process")
    args = parser.parse_args()
    from klane.sim import generate

    with tempfile.TemporaryDirectory() as tmp:
        tree = generate(Path(tmp) / "KLane", frames=args.frames, seed=3, preset="small", pcd_format="binary")
        figures = measure(tree, args.frames, max(1, args.repeat))
    print(f"{args.frames}-frame K-Lane-Sim tree, `klane app` in its own process, headless Chromium 1600 x 1000")
    print("switch_bev: ArrowRight -> BEV drawn; switch_all: -> camera image and 3D points drawn too")
    for name, values in figures.items():
        target = next(t for key, t in TARGETS.items() if name.startswith(key))
        med = statistics.median(values)
        verdict = "ok" if med <= target else "OVER"
        print(
            f"{name:17s} median {med:7.1f} ms   worst {max(values):7.1f} ms   (n={len(values)})   "
            f"target <= {target:.0f} ms: {verdict}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
