"""Charts of dataset statistics (klane.io.stats.dataset_stats): pies and bars like the paper's data-distribution
figure, as PNG files (matplotlib without pyplot: no global state, no GUI backend)."""

from __future__ import annotations

from pathlib import Path

from matplotlib.figure import Figure

from klane import constants as C
from klane.atomic import atomic_write_bytes
from klane.constants import SPLITS
from klane.vis.render import figure_png


def write_stats_charts(stats: dict, out_dir: str | Path, overwrite: bool = True) -> list[Path]:
    """PNG charts of the counts in ``out_dir``: pies (split, time, road, shape) and bars (occlusion, lanes, sequences).

    Returns:
        The paths written: stats_overview.png (all panels on one figure) and one stats_<name>.png per panel.
    """
    out_dir = Path(out_dir)
    seq_words = stats["sequence_conditions"]
    cond = stats["conditions"]
    panels = {
        "split": ("pie", "Frames by split", stats["splits"]),
        "time": ("pie", "Time of day (all frames)", {w: seq_words.get(w, 0) for w in C.TIME_CONDITIONS}),
        "road": ("pie", "Road type (all frames)", {w: seq_words.get(w, 0) for w in C.ROAD_CONDITIONS}),
        # a frame may have two shape words, so shares of test frames add up to more than 100%: bars with the
        # table's percentages (klane stats' "test condition" rows), not a pie of the words' shares
        "shape": (
            "bar",
            "Lane shape (test; a frame may have two)",
            {w: cond.get(w, 0) for w in ("normal",) + C.SHAPE_CONDITIONS},
        ),
        "occlusion": ("bar", "Occluded lane lines (test)", stats["occlusion"]),
        "lanes": ("bar", "Number of lanes (test)", stats["lanes"]),
        "sequences": ("stack", "Frames per sequence", stats["sequences"]),
    }
    written = []
    fig = Figure(figsize=(20, 9))
    axes = fig.subplots(2, 4, gridspec_kw={"wspace": 0.35, "hspace": 0.3})
    n_test = stats["splits"].get("test", 0)
    for ax, (name, (kind, title, data)) in zip(axes.ravel(), panels.items()):
        total = n_test if "(test" in title else None
        _draw(ax, kind, title, data, total)
        single = Figure(figsize=(6, 4.5) if kind != "stack" else (10, 4.5))
        _draw(single.subplots(), kind, title, data, total)
        written.append(_save(single, out_dir / f"stats_{name}.png", overwrite))
    axes.ravel()[-1].axis("off")
    fig.suptitle(f"{stats['num_frames']} frames: {stats['root']}")
    written.insert(0, _save(fig, out_dir / "stats_overview.png", overwrite))
    return written


def _draw(ax, kind: str, title: str, data: dict, total: int | None = None) -> None:
    """One panel; a bar chart's labels are its counts and, with ``total``, their share of it (as klane stats'
    tables: a count over the test frames); count axes get whole-number ticks only."""
    from matplotlib.ticker import MaxNLocator

    ax.set_title(title)
    if kind == "pie":
        items = [(k, v) for k, v in data.items() if v > 0]
        if not items:
            ax.text(0.5, 0.5, "no frames", ha="center", va="center")
            ax.axis("off")
            return
        ax.pie([v for _, v in items], labels=[f"{k}\n{v}" for k, v in items], autopct="%1.1f%%", startangle=90)
        ax.axis("equal")
    elif kind == "bar":
        keys = list(data)
        bars = ax.bar(keys, [data[k] for k in keys], color="tab:blue")
        labels = [f"{data[k]}\n{100.0 * data[k] / total:.1f}%" if total else str(data[k]) for k in keys]
        ax.bar_label(bars, labels=labels, fontsize=8 if total else None)
        ax.margins(y=0.2 if total else 0.1)  # room for the labels under the title
        ax.set_ylabel("frames")
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    else:  # stacked bars of frames per sequence and split
        seqs = list(data)
        bottom = [0] * len(seqs)
        for split, colour in zip(SPLITS, ("tab:blue", "tab:orange", "tab:grey")):
            heights = [data[s].get(split, 0) for s in seqs]
            ax.bar([s.replace("seq_", "") for s in seqs], heights, bottom=bottom, label=split, color=colour)
            bottom = [b + h for b, h in zip(bottom, heights)]
        ax.set_xlabel("sequence")
        ax.set_ylabel("frames")
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        ax.tick_params(axis="x", labelsize=7 if len(seqs) > 15 else 9, rotation=90 if len(seqs) > 15 else 0)
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))


def _save(fig: Figure, path: Path, overwrite: bool) -> Path:
    return atomic_write_bytes(path, figure_png(fig, dpi=90, bbox_inches="tight"), overwrite=overwrite)
