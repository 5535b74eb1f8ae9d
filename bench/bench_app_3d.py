"""How interactive the app's 3D view is with a full 131072-point cloud, in headless Chromium (software WebGL).

    python bench/bench_app_3d.py

Uploads 131072 random points and times redraws (orbit steps, each waited for with a 1-pixel readPixels). Prints the
time per redraw with 131072 points next to the time with 8192 points, and the redraw while dragging
(a shuffled 32768-point prefix; all points are drawn again 150 ms after the last move). A desktop GPU is faster.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "src"), str(ROOT)]

JS = """async n => {
  const v = window.klane.viewer, a = new Float32Array(n * 4), px = new Uint8Array(4);
  const sync = () => v.gl.readPixels(0, 0, 1, 1, v.gl.RGBA, v.gl.UNSIGNED_BYTE, px);  // waits for the GPU
  for (let i = 0; i < n; i++) {
    const r = 2 + Math.random() * 60, t = Math.random() * 2 * Math.PI;
    a[4 * i] = r * Math.cos(t); a[4 * i + 1] = r * Math.sin(t); a[4 * i + 2] = -1.5 + Math.random(); a[4 * i + 3] = Math.random() * 128;
  }
  v.setPoints(a.buffer); v.draw(); sync();
  const time = () => { const t0 = performance.now(), k = 20;
    for (let i = 0; i < k; i++) { v.orbit(3, 1); v.draw(); sync(); } return (performance.now() - t0) / k; };
  const dragging = time();  // orbit() marks the view as interacting: a 32768-point subsample
  v.dragPoints = n; const all = time(); v.dragPoints = 32768;
  return [all, dragging];
}"""


def main() -> int:
    from playwright.sync_api import sync_playwright

    from klane.app.server import create_app
    from tests.app.live import CHROMIUM, CHROMIUM_ARGS, live_server
    from tests.app.tree import build_tree

    with tempfile.TemporaryDirectory() as tmp:
        tree = build_tree(Path(tmp) / "KLane")
        with live_server(create_app(tree)) as url, sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.goto(url)
            page.wait_for_selector("body[data-ready='1']")
            small = min(page.evaluate(JS, 8192)[0] for _ in range(2))
            full, drag = min(page.evaluate(JS, 131072) for _ in range(2))
            browser.close()
    print(f"redraw, 8192 points:   {small:7.2f} ms")
    print(
        f"redraw, 131072 points: {full:7.2f} ms ({1000 / full:.0f} frames/s; {full / small:.1f}x the 8192-point time)"
    )
    print(
        f"redraw while dragging (32768 of 131072 points): {drag:7.2f} ms ({1000 / drag:.0f} frames/s, "
        f"{full / drag:.1f}x faster than all points)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
