"""Renderers returning RGB arrays (no torch): lane grids over BEV pictures, lanes on the camera image, PNG files.

- ``overlay_grid(bev_rgb, grid, alpha)``: lane cells in K-Lane colours over a BEV picture in label orientation.
- ``draw_lanes_on_camera(img, calib, polylines, z, style)``: lane polylines (metres) drawn on the front image.
- ``save_png(path, rgb)``: atomic PNG write.
"""

from __future__ import annotations

from klane.vis.render import draw_lanes_on_camera, lane_colour, overlay_grid, png_bytes, save_png

__all__ = ["draw_lanes_on_camera", "lane_colour", "overlay_grid", "png_bytes", "save_png"]
