"""How fast the app's page loads and switches frames, measured in headless Chromium with the Performance API.

    python bench/bench_app_page.py [--frames 10] [--repeat 10] [--baseline ../main/src]

Generates a K-Lane-Sim tree (``klane.sim.generate``, preset "small", real-size clouds and camera images), serves
it with ``klane app`` in its own process (as a user runs it: the server shares no interpreter with the browser
driver) and measures, in the browser:
- page load: navigation start -> the first frame drawn (``performance.mark("klane:frame-shown")``: its BEV and
  label on screen), cold (a fresh server with empty caches and a fresh browser context, ``--repeat`` times) and
  warm (a second load on the same server, its caches filled);
- frame switch: the ArrowRight key -> the next frame's BEV drawn (frame-shown), and -> its camera image and 3D
  points drawn too (``klane:camera-shown``, ``klane:points-shown``), for every frame, first visit (on the cold
  page) and revisit (on the warm page).
Targets: page load <= 300 ms, switch to BEV <= 100 ms, switch to camera + 3D points <= 300 ms
(medians). Prints the figures (median and worst); with ``--baseline SRC`` the same rounds also run the klane of
another checkout (its src/ folder), interleaved, and both columns print side by side.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "src"), str(ROOT)]

# The camera image and the 3D points are drawn in the same task that sets S.camImg (renderAll) and S.pointsTs
# (viewer.setPoints, drawn on the next animation frame): polling the state times both the same way in any version.
SWITCH_JS = """async () => {
  const K = window.klane, S = K.S, before = S.token;
  performance.clearMarks("klane:frame-shown");
  const t0 = performance.now(), tick = () => new Promise(r => setTimeout(r, 1));
  document.dispatchEvent(new KeyboardEvent("keydown", {key: "ArrowRight", bubbles: true}));
  while (!(performance.getEntriesByName("klane:frame-shown").length && S.token > before)) await tick();
  const bev = performance.getEntriesByName("klane:frame-shown")[0].startTime - t0;
  while (!(S.camImg && !S.camPending && S.points && S.pointsTs === S.frame.ts)) await tick();
  const drawn = performance.now();
  await new Promise(r => requestAnimationFrame(r));  // the 3D view draws its new points on this frame
  return [bev, Math.max(drawn, performance.now()) - t0];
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


def measure(tree: Path, frames: int, repeat: int, sources: dict[str, str | None]) -> dict[str, dict[str, list[float]]]:
    """``repeat`` rounds, each on a fresh ``klane app`` process (empty caches) per source: a cold load and its
    frame switches, then a warm load and its switches. ``sources``: column name -> src folder (None: this one)."""
    from playwright.sync_api import sync_playwright

    from tests.app.live import CHROMIUM, CHROMIUM_ARGS, app_process

    names = ("load_cold", "load_warm", "switch_bev_first", "switch_bev_again", "switch_all_first", "switch_all_again")
    out = {col: {name: [] for name in names} for col in sources}
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        for _ in range(repeat):
            for col, src in sources.items():
                with app_process(tree, src=src) as url:
                    for cold in (True, False):
                        page, load_ms = _load(browser, url)
                        out[col]["load_cold" if cold else "load_warm"].append(load_ms)
                        visit = "first" if cold else "again"
                        for bev, everything in _switches(page, frames):
                            out[col][f"switch_bev_{visit}"].append(bev)
                            out[col][f"switch_all_{visit}"].append(everything)
                        page.close()
        browser.close()
    return out


TARGETS = {"load": 300.0, "switch_bev": 100.0, "switch_all": 300.0}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--repeat", type=int, default=10, help="rounds, each on a fresh server process")
    parser.add_argument("--baseline", help="another checkout's src/ folder, measured in the same rounds")
    args = parser.parse_args()
    from klane.sim import generate

    sources = {"this": None}
    if args.baseline:
        sources["baseline"] = str(Path(args.baseline).resolve())
    with tempfile.TemporaryDirectory() as tmp:
        tree = generate(Path(tmp) / "KLane", frames=args.frames, seed=3, preset="small", pcd_format="binary")
        figures = measure(tree, args.frames, max(1, args.repeat), sources)
    print(f"{args.frames}-frame K-Lane-Sim tree, `klane app` in its own process, headless Chromium 1600 x 1000")
    print("switch_bev: ArrowRight -> BEV drawn; switch_all: -> camera image and 3D points drawn too")
    if args.baseline:
        print(f"baseline: {args.baseline} (rounds interleaved with this checkout's)")
    header = "".join(f"{col + ' median':>17s} {'worst':>8s}" for col in sources)
    print(f"{'':17s}{header}   target (median)")
    for name in figures["this"]:
        target = next(t for key, t in TARGETS.items() if name.startswith(key))
        cells = ""
        for col in sources:
            values = figures[col][name]
            cells += f"{statistics.median(values):14.1f} ms {max(values):6.0f} ms"
        verdict = "ok" if statistics.median(figures["this"][name]) <= target else "OVER"
        print(f"{name:17s}{cells}   <= {target:.0f} ms: {verdict} (n={len(figures['this'][name])})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
