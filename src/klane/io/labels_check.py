"""The invariants of a K-Lane label (docs/format.md): klane.geometry.labels's one validator under io's names
(``klane.io.validate_label_array`` is public API; ``overwritten_rows`` the tool's counting rule)."""

from __future__ import annotations

from klane.geometry.labels import label_value_problems as _grid_value_problems
from klane.geometry.labels import overwritten_rows
from klane.geometry.labels import validate_label as validate_label_array

__all__ = ["_grid_value_problems", "overwritten_rows", "validate_label_array"]
