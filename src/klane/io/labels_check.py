"""The invariants of a K-Lane label (docs/format.md), checked without torch or the geometry code.

``klane.labels.validate_label`` (geometry part) may re-export :func:`validate_label_array`; io keeps its own
copy here so that reading and checking labels never depends on the geometry package.
"""

from __future__ import annotations

import numpy as np

from klane.constants import BACKGROUND, GRID_COLS, GRID_ROWS, LABEL_COLS, NUM_LANES

_MAX_REPORTED = 3


def _where(mask: np.ndarray) -> str:
    rows, cols = np.nonzero(mask)
    cells = ", ".join(f"({r}, {c})" for r, c in zip(rows[:_MAX_REPORTED], cols[:_MAX_REPORTED]))
    return cells + (", ..." if len(rows) > _MAX_REPORTED else "")


def _grid_value_problems(label: np.ndarray) -> list[str]:
    grid = label[:, :GRID_COLS]
    bad = (grid >= NUM_LANES) & (grid != BACKGROUND)
    if bad.any():
        values = sorted({int(v) for v in np.unique(grid[bad])})
        message = (
            f"{int(bad.sum())} grid cell(s) hold values {values[:5]} (expected lane ids 0..{NUM_LANES - 1} or "
            f"{BACKGROUND}) at (row, col) {_where(bad)}"
        )
        return [message]
    return []


def overwritten_rows(grid: np.ndarray, k: int) -> np.ndarray:
    """(144,) bool: rows where lane k has no cell but a higher lane has one (the tool's counting lets a higher
    lane overwrite lane k's cell and still marks lane k present there)."""
    higher = (grid > k) & (grid < NUM_LANES)
    return ~(grid == k).any(axis=1) & higher.any(axis=1)


def validate_label_array(label: np.ndarray) -> list[str]:
    """The problems of a label array; an empty list when it is a valid K-Lane label.

    Checks: shape (144, 150) and dtype uint8; grid values are lane ids 0..5 or 255; each lane occupies at
    most one cell per row; existence column 144 + k holds 255 where lane k has a cell in that row and k where
    it is absent. A row where lane k has no cell but a higher lane has one may say either: the labelling tool
    marks lane k present there when a higher lane took its cell (:func:`overwritten_rows`).
    """
    label = np.asarray(label)
    if label.shape != (GRID_ROWS, LABEL_COLS):
        return [f"shape {label.shape}, expected {(GRID_ROWS, LABEL_COLS)}"]
    if label.dtype != np.uint8:
        return [f"dtype {label.dtype}, expected uint8"]
    problems = _grid_value_problems(label)
    grid = label[:, :GRID_COLS]
    for k in range(NUM_LANES):
        counts = (grid == k).sum(axis=1)  # (144,) cells of lane k per row
        multi = np.flatnonzero(counts > 1)
        if multi.size:
            problems.append(
                f"lane {k} has more than one cell in row(s) {multi[:_MAX_REPORTED].tolist()}"
                + (" ..." if multi.size > _MAX_REPORTED else "")
            )
        column = label[:, GRID_COLS + k]
        expected = np.where(counts > 0, BACKGROUND, k).astype(np.uint8)
        may_be_overwritten = overwritten_rows(grid, k) & (column == BACKGROUND)
        wrong = np.flatnonzero((column != expected) & ~may_be_overwritten)
        if wrong.size:
            r = int(wrong[0])
            state = "present" if counts[r] else "absent"
            problems.append(
                f"existence column {GRID_COLS + k} disagrees with the grid in {wrong.size} row(s): row {r} has "
                f"{int(column[r])}, expected {int(expected[r])} (lane {k} {state})"
            )
    return problems
