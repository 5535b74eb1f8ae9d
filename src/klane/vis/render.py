"""Implementation of klane.vis's array renderers and image files (see the package docstring)."""

from __future__ import annotations

import io
import itertools
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from klane.atomic import atomic_write_bytes
from klane.constants import BACKGROUND, GRID_COLS, GRID_ROWS, LANE_COLOURS, NUM_LANES, ROAD_Z_M
from klane.geometry.camera import Calibration, camera_from_lidar, project_to_image
from klane.geometry.labels import grid_runs

_NEAR_PLANE_M = 0.1  # segments are clipped to x_c >= this before projection


def lane_colour(lane_id: int) -> tuple[int, int, int]:
    """RGB colour of lane id 0..5 in the published visualisation (red, orange, yellow, green, blue, purple)."""
    if not 0 <= int(lane_id) < NUM_LANES:
        raise ValueError(f"lane id {lane_id}; expected 0..{NUM_LANES - 1}")
    return LANE_COLOURS[int(lane_id)]


def _as_rgb(img) -> np.ndarray:
    arr = np.asarray(img.convert("RGB")) if isinstance(img, Image.Image) else np.asarray(img)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.dtype != np.uint8:
        raise ValueError(f"image has shape {arr.shape} and dtype {arr.dtype}, expected (H, W, 3) uint8")
    return arr


def overlay_grid(bev_rgb, grid: np.ndarray, alpha: float = 1.0) -> np.ndarray:
    """Colour the lane cells of a label-orientation grid over a BEV picture.

    Args:
        bev_rgb: (H, W, 3) uint8 picture in label orientation; H and W multiples of 144 (e.g. 1152 x 576).
        grid: (144, 144) lane ids 0..5 with 255 for background (a (144, 150) label is accepted too).
        alpha: opacity of the lane colour, 0..1.

    Returns:
        (H, W, 3) uint8: each grid cell covers an (H/144) x (W/144) block (nearest scaling).
    """
    img = _as_rgb(bev_rgb)
    grid = np.asarray(grid)
    if grid.shape == (GRID_ROWS, GRID_COLS + NUM_LANES):
        grid = grid[:, :GRID_COLS]
    if grid.shape != (GRID_ROWS, GRID_COLS):
        raise ValueError(f"grid has shape {grid.shape}, expected ({GRID_ROWS}, {GRID_COLS})")
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha = {alpha}, expected 0..1")
    h, w = img.shape[:2]
    if h % GRID_ROWS or w % GRID_COLS:
        raise ValueError(f"image is {h} x {w}; rows and columns must be multiples of {GRID_ROWS} and {GRID_COLS}")
    cells = np.repeat(np.repeat(grid, h // GRID_ROWS, axis=0), w // GRID_COLS, axis=1)  # (H, W) ids
    palette = np.zeros((256, 3), np.float64)
    palette[:NUM_LANES] = LANE_COLOURS
    lane = (cells != BACKGROUND) & (cells < NUM_LANES)
    out = img.astype(np.float64)
    out[lane] = (1.0 - alpha) * out[lane] + alpha * palette[cells[lane]]
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def _clip_to_front(p0: np.ndarray, p1: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Clip the camera-frame segment p0-p1 to x >= the near plane (None if wholly behind)."""
    a, b = p0[0] - _NEAR_PLANE_M, p1[0] - _NEAR_PLANE_M
    if a < 0 and b < 0:
        return None
    if a < 0:
        p0 = p0 + (p1 - p0) * (a / (a - b))
    elif b < 0:
        p1 = p1 + (p0 - p1) * (b / (b - a))
    return p0, p1


def draw_lanes_on_camera(
    img,
    calib: Calibration,
    polylines: Mapping[int, np.ndarray],
    z: float = ROAD_Z_M,
    style: str = "line",
    width: int = 4,
) -> np.ndarray:
    """Draw lane polylines (lidar frame, metres, on the road plane z) on the front camera image.

    Args:
        img: (H, W, 3) uint8 array or a PIL image.
        calib: the sequence's calibration.
        polylines: {lane id 0..5: (N, 2) x, y in metres}.
        z: road height in the lidar frame (klane.constants.ROAD_Z_M, the devkit's -1.5 m).
        style: "line" (segments clipped at the camera's near plane) or "dots" (one dot per vertex).
        width: line width / dot diameter in pixels.

    Returns:
        (H, W, 3) uint8 copy with the lanes in K-Lane colours.
    """
    if style not in ("line", "dots"):
        raise ValueError(f"style {style!r}; choose line or dots")
    canvas = Image.fromarray(_as_rgb(img).copy())
    draw = ImageDraw.Draw(canvas)
    cam_from_lidar = camera_from_lidar(calib)
    for lane_id, xy in polylines.items():
        colour = lane_colour(lane_id)
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        xyz = np.column_stack([xy, np.full(len(xy), z)])  # (N, 3)
        if style == "dots":
            uv, valid = project_to_image(calib, xyz)
            r = width / 2
            for u, v in uv[valid]:
                draw.ellipse([u - r, v - r, u + r, v + r], fill=colour)
            continue
        p_c = xyz @ cam_from_lidar[:3, :3].T + cam_from_lidar[:3, 3]  # (N, 3) camera frame
        for p0, p1 in itertools.pairwise(p_c):
            seg = _clip_to_front(p0, p1)
            if seg is None:
                continue
            ends = [(calib.px - calib.fx * q[1] / q[0], calib.py - calib.fy * q[2] / q[0]) for q in seg]
            draw.line(ends, fill=colour, width=width)
    return np.asarray(canvas)


def draw_grid_on_camera(img, calib: Calibration, grid: np.ndarray, z: float = ROAD_Z_M) -> np.ndarray:
    """The lanes of a (144, 144) id grid on the camera image (klane.geometry.labels.grid_runs): runs of consecutive
    rows as lines, single rows as dots, on the road plane ``z`` (lidar frame, metres)."""
    out = _as_rgb(img)
    for lane, xy in grid_runs(grid):
        line = len(xy) > 1
        out = draw_lanes_on_camera(
            out, calib, {lane: xy}, z=z, style="line" if line else "dots", width=4 if line else 6
        )
    return out


def png_bytes(rgb, compress_level: int = 6) -> bytes:
    """PNG encoding of an (H, W, 3) uint8 array (or (H, W) grey, or (H, W, 4) RGBA); ``compress_level`` 0..9
    (1 is several times faster for pictures served at once, 6 is PIL's default)."""
    arr = np.asarray(rgb)
    if arr.dtype != np.uint8 or arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[2] not in (3, 4)):
        raise ValueError(f"image has shape {arr.shape} and dtype {arr.dtype}, expected (H, W, 3) uint8")
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(arr)).save(buf, format="PNG", compress_level=compress_level)
    return buf.getvalue()


def figure_png(fig, **savefig_args) -> bytes:
    """PNG encoding of a matplotlib figure (``savefig_args`` as for ``Figure.savefig``, e.g. dpi, bbox_inches)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", **savefig_args)
    return buf.getvalue()


def save_png(path: str | os.PathLike, rgb, overwrite: bool = True) -> Path:
    """Write ``rgb`` as a PNG file atomically."""
    return atomic_write_bytes(path, png_bytes(rgb), overwrite=overwrite)


def jpeg_bytes(rgb, quality: int = 88) -> bytes:
    """JPEG encoding of an (H, W, 3) uint8 array (photographs: a 1920 x 2408 camera pair is ~0.5 MB, not 3 MB)."""
    arr = _as_rgb(rgb)
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(arr)).save(buf, format="JPEG", quality=quality, optimize=True)
    return buf.getvalue()


def save_jpeg(path: str | os.PathLike, rgb, quality: int = 88, overwrite: bool = True) -> Path:
    """Write ``rgb`` as a JPEG file atomically."""
    return atomic_write_bytes(path, jpeg_bytes(rgb, quality), overwrite=overwrite)


def figure_rgb(fig) -> np.ndarray:
    """A matplotlib ``Figure`` (no pyplot) drawn with Agg: (H, W, 3) uint8."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
