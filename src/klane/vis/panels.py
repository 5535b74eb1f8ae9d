"""Titled figures with a lane legend (no torch): the demo's BEV and camera pictures, its training curve, and the
heat colour map every heatmap uses.

- ``HEAT_CMAP``: black -> cyan -> white. It shares no hue with the six lane colours (red, orange, yellow, green,
  blue, purple), so lanes drawn over a heatmap stay readable, and cyan is the app's confidence colour too.
- ``render_panels(panels, ...)``: pictures side by side (or stacked), each titled, a lane legend underneath.
- ``render_prediction_bev(bev, label, conf, cls)``: BEV | ground truth | prediction (the demo's ``bev_<ts>.png``).
- ``render_camera_pair(img, calib, label, conf, cls, z)``: ground truth above the prediction on the camera image.
- ``training_curve(rows)``: loss and validation F1 of a run's metrics.jsonl rows, as a matplotlib Figure.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.colors import LinearSegmentedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from klane.constants import BACKGROUND, LANE_COLOURS, NUM_LANES, ROAD_Z_M
from klane.geometry.labels import grid_of, label_to_polylines
from klane.io.prediction import lane_cells, lane_ids
from klane.vis.render import draw_grid_on_camera, draw_lanes_on_camera, figure_rgb, overlay_grid

if TYPE_CHECKING:
    from klane.io import Calibration

__all__ = [
    "HEAT_CMAP",
    "NO_CLASS_COLOUR",
    "lane_legend",
    "prediction_picture",
    "reading_bev",
    "render_camera_pair",
    "render_panels",
    "render_prediction_bev",
    "training_curve",
]

HEAT_CMAP = LinearSegmentedColormap.from_list("klane_heat", [(0.0, 0.0, 0.0), (0.0, 0.9, 1.0), (1.0, 1.0, 1.0)])
NO_CLASS_COLOUR = (
    0,
    0,
    0,
)  # a predicted lane cell (conf > 0.5) whose class is background: black on reading_bev's white
DPI = 100


def lane_legend(extra: Sequence[tuple[str, tuple[int, int, int]]] = ()) -> list[Patch]:
    """Legend handles: lane 0..5 in their K-Lane colours, then ``extra`` (label, RGB) entries."""
    entries = [(f"lane {i}", LANE_COLOURS[i]) for i in range(NUM_LANES)] + list(extra)
    return [Patch(facecolor=np.asarray(rgb) / 255.0, edgecolor="0.4", label=name) for name, rgb in entries]


def render_panels(
    panels: Sequence[tuple[str, np.ndarray]],
    *,
    stacked: bool = False,
    scale: float = 1.0,
    legend_extra: Sequence[tuple[str, tuple[int, int, int]]] = (),
    legend: bool = True,
) -> np.ndarray:
    """Pictures with their titles, side by side (``stacked``: one above the other), at ``scale`` pixels per
    picture pixel, with the lane legend underneath. Returns (H, W, 3) uint8."""
    if not panels:
        raise ValueError("no panels to draw")
    h, w = panels[0][1].shape[:2]
    n = len(panels)
    rows, cols = (n, 1) if stacked else (1, n)
    title_in, legend_in = 0.35, (0.45 if legend else 0.0)
    fig = Figure(figsize=(cols * w * scale / DPI, rows * (h * scale / DPI + title_in) + legend_in), dpi=DPI)
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    for ax, (title, rgb) in zip(axes, panels):
        ax.imshow(rgb, interpolation="nearest")
        ax.set_title(title, fontsize=11)
        ax.axis("off")
    fig.tight_layout(pad=0.3, rect=(0.0, legend_in / fig.get_figheight(), 1.0, 1.0))
    if legend:
        handles = lane_legend(legend_extra)
        fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=10, frameon=False)
    return figure_rgb(fig)


READING_EMPTY = 255  # a pixel without a point: white
READING_RANGE = (200, 0)  # a point's grey from the faintest return (light) to the brightest paint (black)


def reading_bev(tool_view: np.ndarray) -> np.ndarray:
    """A BEV picture meant for reading, from the labelling tool's view (klane.geometry.bev.render_bev_image, near
    black with intensity in red and green, the colours of lanes 0 and 3): white where there is no point and one
    grey per return, light for asphalt and dark for paint (its shown intensity 2.56 I), so that nothing but a lane
    is coloured. Every picture of a frame that klane draws for reading (the demo's, klane explain's) uses it."""
    rgb = np.asarray(tool_view, dtype=np.uint8)
    v = rgb.max(axis=2).astype(np.float32)
    lo, hi = READING_RANGE
    grey = np.where(v > 0, lo + (hi - lo) * v / 255.0, READING_EMPTY).round().astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=2)


def prediction_picture(bev_rgb: np.ndarray, conf: np.ndarray, cls: np.ndarray) -> np.ndarray:
    """The prediction over a BEV picture, the one drawing rule of every prediction picture (the demo's and klane
    explain's): lane cells (klane.io.prediction's decode rule, conf > 0.5) in their lane colour, and those whose
    class is background in NO_CLASS_COLOUR (the conf map is the headline metric, so they are shown)."""
    grid = lane_ids(conf, cls)
    picture = overlay_grid(bev_rgb, grid, 0.8)
    no_class = lane_cells(conf) & (grid == BACKGROUND)
    ry, rx = bev_rgb.shape[0] // grid.shape[0], bev_rgb.shape[1] // grid.shape[1]
    picture[np.repeat(np.repeat(no_class, ry, 0), rx, 1)] = NO_CLASS_COLOUR
    return picture


def render_prediction_bev(bev_rgb: np.ndarray, label: np.ndarray, conf: np.ndarray, cls: np.ndarray) -> np.ndarray:
    """BEV | ground truth | prediction, titled, with the legend.

    Args:
        bev_rgb: (H, W, 3) uint8 BEV picture in label orientation (e.g. klane.geometry.bev.render_bev_image).
        label: (144, 150) K-Lane label (or its (144, 144) grid).
        conf: (144, 144) float32 lane probability; cls: (144, 144) uint8 lane ids 0..5 / 255 (a prediction file).
    """
    panels = [
        ("BEV (lidar intensity)", bev_rgb),
        ("ground truth", overlay_grid(bev_rgb, grid_of(label), 0.8)),
        ("prediction", prediction_picture(bev_rgb, conf, cls)),
    ]
    return render_panels(panels, legend_extra=[("lane cell, no class", NO_CLASS_COLOUR)])


def render_camera_pair(
    img: np.ndarray, calib: Calibration, label: np.ndarray, conf: np.ndarray, cls: np.ndarray, z: float = ROAD_Z_M
) -> np.ndarray:
    """The front camera with the ground-truth lanes (dots at the label's cells) above the predicted lanes (per lane,
    runs of consecutive grid rows as lines), both on the road plane ``z`` (lidar frame, metres), titled, with the
    legend; at half the camera's resolution (the pictures are for looking at; encode them as JPEG)."""
    gt = draw_lanes_on_camera(img, calib, label_to_polylines(label), z=z, style="dots", width=8)
    pred = draw_grid_on_camera(img, calib, lane_ids(conf, cls), z=z)
    return render_panels([("ground truth", gt), ("prediction", pred)], stacked=True, scale=0.5)


def training_curve(rows: Sequence[dict], title: str = "klane demo: training curve") -> Figure:
    """Loss per step and validation conf/cls F1 of a run's metrics.jsonl rows (dicts with "step" and "loss", or
    "step" and "val": {"conf_f1", "cls_f1"})."""
    steps = [r["step"] for r in rows if "loss" in r]
    losses = [r["loss"] for r in rows if "loss" in r]
    vals = [(r["step"], r["val"]["conf_f1"], r["val"]["cls_f1"]) for r in rows if "val" in r]
    fig = Figure(figsize=(7, 4), dpi=DPI)  # no pyplot: no global figure state, no GUI backend
    ax = fig.subplots()
    ax.plot(steps, losses, color="tab:blue", label="train loss (dice + CE)")
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    if vals:
        ax2 = ax.twinx()
        ax2.plot([v[0] for v in vals], [v[1] for v in vals], "o-", color="tab:green", label="val conf F1")
        ax2.plot([v[0] for v in vals], [v[2] for v in vals], "s--", color="tab:orange", label="val cls F1")
        ax2.set_ylabel("F1 (%)")
        ax2.set_ylim(0, 100)
        ax2.legend(loc="center right")
    ax.legend(loc="upper right")
    ax.set_title(title)
    fig.tight_layout()
    return fig
