"""The app's colours for data, chosen so that nothing can be mistaken for a lane, and the two ways the app shows
the BEV.

- Lanes on the page: :data:`SHOWN_LANE_COLOURS`, klane.constants' LANE_COLOURS (red, orange, yellow, green, blue,
  purple) with the last three changed for the page only: K-Lane's blue (0, 0, 255) and purple have 2.4:1 and 4.0:1
  contrast on the black BEV, and its green (0, 255, 0) is the paint discs' green of the "tool" view. Files the app
  writes (bev_image_label), bags and the published visualisation keep LANE_COLOURS.

- "tool" (the default): the published labelling tool's view, klane.geometry.bev.render_bev_image: asphalt a faint
  grey, paint red and green dots (brightness 2.56 I). Its red and green are those of lanes 0 and 3: the legend says
  which is which (lanes are cells or lines, intensity is dots).
- "grey": the same picture with each band in one grey level (:func:`recolour_bev`), nothing lane-coloured.

Served by ``/api/info`` (the page's legend and drawing read them from there).
"""

from __future__ import annotations

import numpy as np

from klane import constants as C

BEV_STYLES = ("tool", "grey")
_V_RED = int(2.56 * C.VIEW_RED_MIN)  # the shown value at the band edges: v = floor(2.56 I)
_V_GREEN = int(2.56 * C.VIEW_GREEN_MIN)
_RED_TEXT = f"{C.VIEW_RED_MIN:g} \u2264 I < {C.VIEW_GREEN_MIN:g}: red disc, radius {C.VIEW_RED_RADIUS} px"
_GREEN_TEXT = f"I \u2265 {C.VIEW_GREEN_MIN:g}: green disc, radius {C.VIEW_GREEN_RADIUS} px (paint)"
# Per style, per intensity band: (darkest, brightest colour shown, legend text).
BEV_BANDS = {
    "tool": (
        ((0, 0, 0), (_V_RED, _V_RED, _V_RED), f"I < {C.VIEW_RED_MIN:g}: grey pixel (asphalt)"),
        ((_V_RED, 0, 0), (_V_GREEN, 0, 0), _RED_TEXT),
        ((0, _V_GREEN, 0), (0, 255, 0), _GREEN_TEXT),
    ),
    "grey": (
        ((92, 92, 92), (92, 92, 92), f"I < {C.VIEW_RED_MIN:g}"),
        ((170, 170, 170), (170, 170, 170), f"I {C.VIEW_RED_MIN:g}-{C.VIEW_GREEN_MIN:g}"),
        ((255, 255, 255), (255, 255, 255), f"I \u2265 {C.VIEW_GREEN_MIN:g}"),
    ),
}
BEV_STYLE_TITLES = {"tool": "labelling tool", "grey": "grey levels"}
SHOWN_LANE_COLOURS = (
    tuple(C.LANE_COLOURS[0]),  # 0 red
    tuple(C.LANE_COLOURS[1]),  # 1 orange
    tuple(C.LANE_COLOURS[2]),  # 2 yellow
    (100, 220, 160),  # 3 mint green: not the paint discs' pure green (0, g, 0)
    (70, 140, 255),  # 4 light blue: 6.4:1 on black (K-Lane's (0, 0, 255): 2.4:1)
    (200, 110, 255),  # 5 light purple: 7.1:1 on black (K-Lane's (160, 32, 240): 4.0:1)
)
HEATMAP = (0, 230, 255)  # prediction confidence (cyan, drawn with its probability as opacity)
LIDAR_RAMP = ((0, 110, 120), (0, 235, 235), (235, 255, 255))  # lidar points on the camera / 3D: low -> high intensity
QUERY = (255, 255, 255)  # the Explain query patch


def recolour_bev(rgb: np.ndarray) -> np.ndarray:
    """The "grey" style of a labelling view (H, W, 3) uint8: a grey pixel (v, v, v) becomes the first band's grey,
    a red one (r, 0, 0) the second's, a green one (0, g, 0) the third's; black stays black and any other colour
    becomes its own grey (luminance). Older klane's flat band colours (grey, red, green) map the same way."""
    rgb = np.asarray(rgb, dtype=np.uint8)
    r, g, b = (rgb[..., i] for i in range(3))
    lum = (rgb.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)).round().astype(np.uint8)
    out = np.repeat(lum[..., None], 3, axis=2)  # (H, W, 3)
    greys = [colour for colour, _, _ in BEV_BANDS["grey"]]
    out[(r == g) & (g == b)] = 0  # black, and grey pixels (set next)
    out[(r == g) & (g == b) & (r > 0)] = greys[0]
    out[(r > 0) & (g == 0) & (b == 0)] = greys[1]
    out[(g > 0) & (r == 0) & (b == 0)] = greys[2]
    return out


def palette_info() -> dict:
    """The palette as the page reads it."""
    return {
        "bev_styles": {
            style: {
                "title": BEV_STYLE_TITLES[style],
                "bands": [{"from": list(lo), "to": list(hi), "label": text} for lo, hi, text in BEV_BANDS[style]],
            }
            for style in BEV_STYLES
        },
        "heatmap": list(HEATMAP),
        "lidar_ramp": [list(c) for c in LIDAR_RAMP],
        "query": list(QUERY),
    }
