"""OpenCV's two drawing primitives the published labelling pipeline used, on integer pixels (pure numpy).

The published labelling tool (annotation/src/gui_qt/mainframe.py) joins clicked pixels with
``cv2.line(img, p_new, p_old, colour, thickness=1)`` and the pre-processor
(annotation/src/pc_pre_processor/src/pc_pre_processor.cpp) draws its labelling view with filled ``cv::circle``
discs of radius 2 and 1. klane needs the same pixels without depending on OpenCV at run time, so this module
restates the two rules; tests/geometry/test_raster_opencv.py compares them with OpenCV itself.

Points are OpenCV's ``(x, y)`` = (column, row); an image is ``width`` x ``height``.

- Line (LINE_8, thickness 1): a segment with an end outside the image is first cut to it by OpenCV's
  ``clipLine`` (the first end, then the second, each moved along the line to the crossed edge with the
  quotient truncated toward zero); then the walk runs left to right (the ends swapped when the second lies left
  of the first), one pixel per step of the major axis, ``count = max(|dx|, |dy|) + 1`` pixels, the minor axis
  advancing where Bresenham's error term is negative. In closed form: at step i the minor offset is
  ``ceil((2 * minor * i - major) / (2 * major))``, i.e. ``minor * i / major`` rounded with halves going DOWN
  (toward the first end). A rounded DDA rounds halves up, so it picks other pixels on every segment with a tie.
- Filled circle of radius r (LINE_8, no shift): OpenCV's midpoint walk (dx = r, dy = 0, err = 0, plus = 1,
  minus = 2r - 1) fills, at each step, the rows ``cy +- dy`` from ``cx - dx`` to ``cx + dx`` and the rows
  ``cy +- dx`` from ``cx - dy`` to ``cx + dy``; pixels outside the image are left out. Radius 1 is a plus of
  5 pixels, radius 2 a diamond of 13.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

__all__ = ["clip_segments", "disc_offsets", "line_pixels"]


def _trunc_div(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """num / den truncated toward zero (C++ integer division), int64; den must be non-zero where it matters."""
    safe = np.where(den == 0, 1, den)
    q = np.abs(num) // np.abs(safe)
    return np.where((num < 0) ^ (safe < 0), -q, q)


def _outcode_x(x: np.ndarray, right: int) -> np.ndarray:
    return (x < 0).astype(np.int64) + (x > right) * 2


def clip_segments(x1, y1, x2, y2, width: int, height: int):
    """OpenCV's ``clipLine`` on many segments at once.

    Args:
        x1, y1, x2, y2: (S,) integer ends (column, row), first end then second end as passed to ``cv2.line``.
        width, height: the image size.

    Returns:
        (x1, y1, x2, y2, visible): the clipped ends (int64, (S,) each) and whether any part lies in the image.
    """
    x1, y1, x2, y2 = (np.array(a, dtype=np.int64, copy=True).reshape(-1) for a in (x1, y1, x2, y2))
    right, bottom = width - 1, height - 1
    c1 = _outcode_x(x1, right) + (y1 < 0) * 4 + (y1 > bottom) * 8
    c2 = _outcode_x(x2, right) + (y2 < 0) * 4 + (y2 > bottom) * 8
    work = ((c1 & c2) == 0) & ((c1 | c2) != 0)
    # First the rows: each end above or below the image moves along the line onto the crossed edge row.
    m = work & ((c1 & 12) != 0)
    a = np.where(c1 < 8, 0, bottom)
    x1 = np.where(m, x1 + _trunc_div((a - y1) * (x2 - x1), y2 - y1), x1)
    y1 = np.where(m, a, y1)
    c1 = np.where(m, _outcode_x(x1, right), c1)
    m = work & ((c2 & 12) != 0)
    a = np.where(c2 < 8, 0, bottom)
    x2 = np.where(m, x2 + _trunc_div((a - y2) * (x2 - x1), y2 - y1), x2)  # uses the first end as just clipped
    y2 = np.where(m, a, y2)
    c2 = np.where(m, _outcode_x(x2, right), c2)
    # Then the columns.
    work &= ((c1 & c2) == 0) & ((c1 | c2) != 0)
    m = work & (c1 != 0)
    a = np.where(c1 == 1, 0, right)
    y1 = np.where(m, y1 + _trunc_div((a - x1) * (y2 - y1), x2 - x1), y1)
    x1 = np.where(m, a, x1)
    c1 = np.where(m, 0, c1)
    m = work & (c2 != 0)
    a = np.where(c2 == 1, 0, right)
    y2 = np.where(m, y2 + _trunc_div((a - x2) * (y2 - y1), x2 - x1), y2)
    x2 = np.where(m, a, x2)
    c2 = np.where(m, 0, c2)
    return x1, y1, x2, y2, (c1 | c2) == 0


def line_pixels(x1, y1, x2, y2, width: int, height: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pixels ``cv2.line(img, (x1, y1), (x2, y2), colour, thickness=1)`` paints, for many segments at once.

    Args:
        x1, y1, x2, y2: (S,) integer ends (column, row) in ``cv2.line``'s argument order (it matters only when the
            segment is clipped).
        width, height: the image size.

    Returns:
        (segment, x, y): (P,) int64 each, the segment index and column, row of every pixel, segment by segment
        in walk order; every pixel lies in the image.
    """
    x1, y1, x2, y2, visible = clip_segments(x1, y1, x2, y2, width, height)
    seg_ids = np.flatnonzero(visible)
    x1, y1, x2, y2 = x1[seg_ids], y1[seg_ids], x2[seg_ids], y2[seg_ids]
    swap = x2 < x1  # OpenCV walks left to right
    x1, x2 = np.where(swap, x2, x1), np.where(swap, x1, x2)
    y1, y2 = np.where(swap, y2, y1), np.where(swap, y1, y2)
    dx, dy = x2 - x1, y2 - y1
    step_y = np.where(dy < 0, -1, 1)
    dy = np.abs(dy)
    vert = dy > dx
    major, minor = np.where(vert, dy, dx), np.where(vert, dx, dy)
    count = major + 1
    seg = np.repeat(np.arange(len(count)), count)
    i = np.arange(len(seg)) - np.repeat(np.cumsum(count) - count, count)  # step index within its segment
    maj, mnr = major[seg], minor[seg]
    # ceil((2 minor i - major) / (2 major)) for major >= 1; a single pixel (major 0) has offset 0.
    off = (2 * mnr * i + np.maximum(maj - 1, 0)) // np.maximum(2 * maj, 1)
    v = vert[seg]
    x = x1[seg] + np.where(v, off, i)
    y = y1[seg] + step_y[seg] * np.where(v, i, off)
    return seg_ids[seg], x, y


@lru_cache(maxsize=8)
def disc_offsets(radius: int) -> tuple[np.ndarray, np.ndarray]:
    """(dx, dy) int64 offsets of the pixels a filled ``cv2.circle`` of ``radius`` paints around its centre."""
    if radius < 0:
        raise ValueError(f"radius {radius}, expected >= 0")
    cells = set()
    err, dx, dy, plus, minus = 0, radius, 0, 1, 2 * radius - 1
    while dx >= dy:
        for row, half in ((dy, dx), (-dy, dx), (dx, dy), (-dx, dy)):
            cells.update((col, row) for col in range(-half, half + 1))
        dy += 1
        err += plus
        plus += 2
        if err > 0:  # OpenCV: mask = (err <= 0) - 1, all ones when err > 0
            err -= minus
            dx -= 1
            minus -= 2
    ox, oy = (np.array(v, dtype=np.int64) for v in zip(*sorted(cells)))
    ox.setflags(write=False)
    oy.setflags(write=False)
    return ox, oy
