"""Renderers returning RGB arrays (no torch): lane grids over BEV pictures, lanes on the camera image, PNG files.

- ``overlay_grid(bev_rgb, grid, alpha)``: lane cells in K-Lane colours over a BEV picture in label orientation.
- ``draw_lanes_on_camera(img, calib, polylines, z, style)``: lane polylines (metres) drawn on the front image.
- ``draw_grid_on_camera(img, calib, grid, z)``: a (predicted) id grid's lanes on the front image.
- ``png_bytes(rgb)``, ``figure_png(fig)``, ``save_png(path, rgb)``: PNG encoding and atomic PNG writes;
  ``jpeg_bytes``, ``save_jpeg`` for photographs; ``figure_rgb(fig)``: a matplotlib figure as an array.
- klane.vis.panels: titled figures with a lane legend (the demo's pictures, its training curve) and ``HEAT_CMAP``,
  the heat colour map that shares no lane colour; klane.explain.pictures: the explain pictures; klane.vis.stats: charts.
"""

from __future__ import annotations

from klane.vis.render import (
    draw_grid_on_camera,
    draw_lanes_on_camera,
    figure_png,
    figure_rgb,
    jpeg_bytes,
    lane_colour,
    overlay_grid,
    png_bytes,
    save_jpeg,
    save_png,
)

__all__ = [
    "draw_grid_on_camera",
    "draw_lanes_on_camera",
    "figure_png",
    "figure_rgb",
    "jpeg_bytes",
    "lane_colour",
    "overlay_grid",
    "png_bytes",
    "save_jpeg",
    "save_png",
]
