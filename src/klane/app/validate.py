"""Validation of what the page sends (lanes, conditions, calibration): a 400 with a message, nothing written."""

from __future__ import annotations

import numpy as np

from klane import constants as C
from klane.app.safety import AppError
from klane.geometry.camera import Calibration
from klane.io.text import conditions_problem

MAX_POINTS_PER_LANE = 4000


def parse_lanes(lanes: dict[str, list[list[float]]]) -> dict[int, np.ndarray]:
    """Validate drawn polylines (lane id -> [[x, y], ...] metres); empty lanes are dropped."""
    out: dict[int, np.ndarray] = {}
    for key, points in lanes.items():
        try:
            lane = int(key)
        except ValueError:
            raise AppError(400, f"lane id {key!r} is not an integer; expected 0..{C.NUM_LANES - 1}") from None
        if not 0 <= lane < C.NUM_LANES or str(lane) != str(key).strip():
            raise AppError(400, f"lane id {key!r} out of range; expected 0..{C.NUM_LANES - 1}")
        if not points:
            continue
        if len(points) > MAX_POINTS_PER_LANE:
            raise AppError(400, f"lane {lane}: {len(points)} points, at most {MAX_POINTS_PER_LANE}")
        if any(len(p) != 2 for p in points):
            raise AppError(400, f"lane {lane}: every point must be [x, y] in metres")
        xy = np.asarray(points, np.float64)
        if not np.all(np.isfinite(xy)):
            raise AppError(400, f"lane {lane}: point coordinates must be finite numbers")
        (x0, x1), (y0, y1) = C.ROI_X, C.ROI_Y
        outside = (xy[:, 0] < x0) | (xy[:, 0] > x1) | (xy[:, 1] < y0) | (xy[:, 1] > y1)
        if outside.any():
            x, y = xy[np.argmax(outside)]
            raise AppError(400, f"lane {lane}: point ({x:.2f}, {y:.2f}) m outside the ROI x {C.ROI_X}, y {C.ROI_Y}")
        if len(xy) < 2:
            raise AppError(400, f"lane {lane}: a lane needs at least 2 points, got 1")
        out[lane] = xy
    return out


def check_conditions(words: list[str], num_lanes: int) -> tuple[str, ...]:
    """The words in vocabulary order, when klane.io.text's editing rule holds (a 400 naming the problem if not)."""
    problem = conditions_problem(words, num_lanes, editing=True)
    if problem:
        raise AppError(400, problem)
    return tuple(w for w in C.CONDITION_WORDS if w in words)


def check_calib(values: dict[str, float]) -> Calibration:
    """The edited calibration, when klane.geometry.camera.Calibration.from_values accepts it (a 400 if not)."""
    try:
        return Calibration.from_values(values)
    except ValueError as exc:
        raise AppError(400, str(exc)) from None


def check_unchanged(lanes: list[int]) -> list[int]:
    """Lane ids a label save keeps as they are (0..5, each once)."""
    bad = [k for k in lanes if not 0 <= k < C.NUM_LANES]
    if bad:
        raise AppError(400, f"unchanged lane ids {bad} out of range; expected 0..{C.NUM_LANES - 1}")
    if len(set(lanes)) != len(lanes):
        raise AppError(400, f"unchanged lane ids repeated: {lanes}")
    return sorted(lanes)
