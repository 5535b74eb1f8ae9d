"""The paper's Table 1 layout (conf/cls F1 per condition) as Markdown or CSV."""

from __future__ import annotations

__all__ = ["COLUMN_LEGEND", "LANE_TABLE_ROWS", "TABLE_COLUMNS", "render_csv", "render_lanes_table", "render_table"]

# (heading, group key: "total" or a condition group)
TABLE_COLUMNS = (
    ("Total", "total"),
    ("Day", "daylight"),
    ("Night", "night"),
    ("Urban", "urban"),
    ("Highway", "highway"),
    ("Normal", "normal"),
    ("Gentle curve", "lightcurve"),
    ("Sharp curve", "curve"),
    ("Merging", "merging"),
    ("Occ0", "occ0"),
    ("Occ1", "occ1"),
    ("Occ2", "occ2"),
    ("Occ3", "occ3"),
    ("Occ4-6", "occ4-6"),
)
# What each heading counts, in the words of description_frames_test.txt (the groups of klane.constants).
_GROUP_WORDS = {
    "normal": "none of lightcurve, curve, merging",
    "lightcurve": "lightcurve (radius > 160 m)",
    "curve": "curve (radius < 160 m)",
    "occ4-6": "occ4, occ5 or occ6",
}
COLUMN_LEGEND = (
    "Columns by condition word: "
    + "; ".join(f"{heading}: {_GROUP_WORDS.get(key, key)}" for heading, key in TABLE_COLUMNS[1:])
    + "."
)


def _cell(scores: dict[str, float] | None, first: str, second: str, digits: int) -> str:
    if not scores:
        return "-"
    return f"{scores[first]:.{digits}f}/{scores[second]:.{digits}f}"


def _rows(results: dict, metrics: tuple[str, str], digits: int, fps: dict | None) -> tuple[list[str], list[list]]:
    header = ["model", *[h for h, _ in TABLE_COLUMNS]] + (["FPS"] if fps else [])
    rows = []
    for name, result in results.items():
        row = [name]
        for _, key in TABLE_COLUMNS:
            scores = result.total if key == "total" else result.conditions.get(key)
            row.append(_cell(scores, *metrics, digits))
        if fps:
            value = fps.get(name)
            row.append("-" if value is None else f"{value:.1f}")
        rows.append(row)
    return header, rows


def _as_results(result, name: str) -> dict:
    return result if isinstance(result, dict) else {name: result}


def render_table(
    result,
    name: str = "ours",
    digits: int = 1,
    metrics: tuple[str, str] = ("conf", "cls"),
    fps: float | dict | None = None,
) -> str:
    """Markdown table, one row per model: "conf/cls" F1 in percent per column, "-" where a group is empty.

    Args:
        result: an EvalResult, or a dict name -> EvalResult for several rows.
        name: the row name for a single result.
        digits: decimals (the paper prints 1).
        metrics: the pair shown in each cell, e.g. ("conf_strict", "cls_strict").
        fps: frames per second for an FPS column (a number, or a dict name -> number); the results' own
            ``fps`` fields are used when any is set.
    """
    results = _as_results(result, name)
    if fps is None:
        fps_map = {n: r.fps for n, r in results.items() if getattr(r, "fps", None) is not None}
    elif isinstance(fps, dict):
        fps_map = dict(fps)
    else:
        fps_map = {next(iter(results)): float(fps)}
    header, rows = _rows(results, metrics, digits, fps_map)
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def render_csv(result, name: str = "ours", digits: int = 2) -> str:
    """CSV: model, group, then every metric of the result, in percent."""
    results = _as_results(result, name)
    lines = []
    for model, r in results.items():
        metrics = list(r.total)
        if not lines:
            lines.append(",".join(["model", "group", *metrics]))
        groups = [("total", r.total)] + list(r.conditions.items())
        for group, scores in groups:
            lines.append(",".join([model, group, *(f"{scores[m]:.{digits}f}" for m in metrics)]))
    return "\n".join(lines) + "\n"


# The lane section's rows: (heading, key of a group's lane figures, unit)
LANE_TABLE_ROWS = (
    ("lane F1", "f1", "%"),
    ("precision", "precision", "%"),
    ("recall", "recall", "%"),
    ("lateral near", "lateral_near_m", "m"),
    ("lateral far", "lateral_far_m", "m"),
    ("lane-id accuracy", "id_accuracy", "%"),
    ("Chamfer AP", "chamfer_ap", "%"),
    ("sweep AP", "ap", "%"),
)


def render_lanes_table(lanes: dict, name: str = "ours", digits: int = 1) -> str:
    """Markdown table of a result's "lanes" section (klane.eval.lanes.aggregate_lanes): one row per figure, Table 1's
    columns; "-" where a column has no frames or the figure is undefined (no matched pair, no scores)."""
    header = [name, *[h for h, _ in TABLE_COLUMNS]]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for heading, key, unit in LANE_TABLE_ROWS:
        cells = []
        for _, group in TABLE_COLUMNS:
            scores = lanes["total"] if group == "total" else lanes["conditions"].get(group)
            value = None if not scores else scores.get(key)
            cells.append("-" if value is None else f"{value:.{digits + (1 if unit == 'm' else 0)}f}")
        if key == "ap" and all(c == "-" for c in cells):
            continue
        lines.append("| " + " | ".join([f"{heading} ({unit})", *cells]) + " |")
    return "\n".join(lines)
