"""The lane score sweep's precision-recall curve as a PNG (``klane evaluate --pr-curve``)."""

from __future__ import annotations

import os
from pathlib import Path

from matplotlib.figure import Figure

from klane.atomic import atomic_write_bytes
from klane.vis.render import figure_png

__all__ = ["pr_curve_png", "write_pr_curve"]


def pr_curve_png(sweep: dict, name: str = "ours") -> bytes:
    """PNG of a sweep ({"thresholds", "precision", "recall", "ap", "best_f1", "best_threshold"}, percent; the
    "sweep" of a result's lanes section): precision against recall, each point labelled with its threshold
    every 0.2, the best-F1 point marked."""
    fig = Figure(figsize=(5.0, 4.2))
    ax = fig.subplots()
    r, p, t = sweep["recall"], sweep["precision"], sweep["thresholds"]
    ax.plot(r, p, "o-", color="#1f4e9c", markersize=3, label=f"{name}: AP {sweep['ap']:.1f}")
    for ri, pi, ti in zip(r, p, t, strict=True):
        if round(ti * 100) % 20 == 0:
            ax.annotate(f"{ti:.1f}", (ri, pi), textcoords="offset points", xytext=(4, 4), fontsize=7, color="#444444")
    best = t.index(sweep["best_threshold"])
    ax.plot(
        [r[best]],
        [p[best]],
        "*",
        color="#c0392b",
        markersize=12,
        label=f"best F1 {sweep['best_f1']:.1f} at score >= {sweep['best_threshold']:.2f}",
    )
    ax.set_xlim(0, 100)
    ax.set_ylim(0, 102)
    ax.set_xlabel("lane recall (%)")
    ax.set_ylabel("lane precision (%)")
    ax.set_title("lanes in metres: score sweep", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    return figure_png(fig, dpi=100, bbox_inches="tight")


def write_pr_curve(sweep: dict, path: str | os.PathLike, name: str = "ours", overwrite: bool = True) -> Path:
    """Write ``pr_curve_png(sweep, name)`` to ``path`` atomically."""
    return atomic_write_bytes(path, pr_curve_png(sweep, name), overwrite=overwrite)
