"""recolour_bev (the app's "grey" style): the vectorised rule gives what the rule written per pixel gives."""

from __future__ import annotations

import numpy as np

from klane.app.palette import BEV_BANDS, recolour_bev

GREYS = [lo for lo, _, _ in BEV_BANDS["grey"]]


def reference(rgb: np.ndarray) -> np.ndarray:
    """Grey pixels to the first grey, pure red to the second, pure green to the third, black stays black, any
    other colour its luminance."""
    out = np.zeros_like(rgb)
    for i, j in np.ndindex(rgb.shape[:2]):
        r, g, b = (int(v) for v in rgb[i, j])
        if r == g == b:
            out[i, j] = GREYS[0] if r else (0, 0, 0)
        elif r and not g and not b:
            out[i, j] = GREYS[1]
        elif g and not r and not b:
            out[i, j] = GREYS[2]
        else:
            out[i, j] = int(np.float32(0.299) * r + np.float32(0.587) * g + np.float32(0.114) * b + 0.5)
    return out


def picture(rng) -> np.ndarray:
    """Tool-view pixels of every band at random values, older klane's flat band colours and a few strays."""
    rgb = np.zeros((40, 30, 3), np.uint8)
    flat = rgb.reshape(-1, 3)
    cells = rng.choice(40 * 30, 200, replace=False)
    for k, c in enumerate(cells):
        v = int(rng.integers(1, 256))
        flat[c] = [(v, v, v), (v, 0, 0), (0, v, 0), (128, 128, 128), (255, 0, 0), (0, 255, 0)][k % 6]
    flat[cells[:5]] = [(200, 10, 77), (1, 1, 2), (0, 3, 9), (5, 0, 5), (255, 255, 0)]
    return rgb


def test_grey_style_matches_the_rule_per_pixel():
    for seed in range(3):
        rgb = picture(np.random.default_rng(seed))
        np.testing.assert_array_equal(recolour_bev(rgb), reference(rgb))
    assert recolour_bev(np.zeros((4, 4, 3), np.uint8)).max() == 0


def contrast_on_black(rgb) -> float:
    """WCAG contrast ratio of an sRGB colour against black."""
    lin = [(c / 255) / 12.92 if c / 255 <= 0.04045 else ((c / 255 + 0.055) / 1.055) ** 2.4 for c in rgb]
    return (0.2126 * lin[0] + 0.7152 * lin[1] + 0.0722 * lin[2] + 0.05) / 0.05


def test_the_page_shows_every_lane_readably_on_black_and_apart_from_the_bev_colours():
    import klane.constants as C
    from klane.app.palette import HEATMAP, LIDAR_RAMP, SHOWN_LANE_COLOURS

    assert len(SHOWN_LANE_COLOURS) == C.NUM_LANES
    assert all(contrast_on_black(c) >= 4.5 for c in SHOWN_LANE_COLOURS), [
        contrast_on_black(c) for c in SHOWN_LANE_COLOURS
    ]
    assert contrast_on_black(C.LANE_COLOURS[4]) < 3  # what the page showed before (2.44:1)
    paint = [(0, g, 0) for g in range(BEV_BANDS["tool"][2][0][1], 256)]  # the tool view's green discs
    others = paint + [tuple(HEATMAP), *map(tuple, LIDAR_RAMP)]
    dist = lambda a, b: float(np.linalg.norm(np.subtract(a, b, dtype=float)))
    for k, c in enumerate(SHOWN_LANE_COLOURS):
        assert min(dist(c, o) for o in others) >= 100, (k, c)
        assert all(dist(c, d) >= 100 for d in SHOWN_LANE_COLOURS[k + 1 :]), k
    # only the page changes: files, bags and the published visualisation keep K-Lane's colours
    assert C.LANE_COLOURS[3] == (0, 255, 0) and C.LANE_COLOURS[4] == (0, 0, 255)


def test_api_info_serves_the_shown_colours(tree):
    from klane.app.palette import SHOWN_LANE_COLOURS
    from tests.app.test_api import client_for

    info = client_for(tree).get("/api/info").json()
    assert info["lane_colours"] == [list(c) for c in SHOWN_LANE_COLOURS]
