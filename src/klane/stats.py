"""Dataset statistics of a K-Lane tree: frames per split, sequence, condition, occlusion level and lane count.

Only the index is used (folder listings and the small text files), never a point cloud, so a 15k-frame tree takes
seconds. ``dataset_stats(index)`` returns a JSON-ready dict; ``render_stats_table`` prints it as Markdown and
``write_stats_charts`` draws pies and bars like the paper's data-distribution figure (matplotlib, Agg backend).

Keys of the dict:
  root, num_frames;
  splits: {"train", "test", "unlabelled"} -> frames;
  sequences: seq -> {"train", "test", "unlabelled", "total", "description": [words]};
  sequence_conditions: each word of the sequences' description.txt -> frames of those sequences (all splits);
  conditions: each condition word of description_frames_test.txt, plus "normal" -> test frames;
  occlusion: "occ0".."occ6" -> test frames;
  lanes: number of lanes (as a string) -> test frames (from description_frames_test.txt);
  files: kind of file ("pc", "label", ...) -> frames that have it.
"""

from __future__ import annotations

import io
import logging
from collections import Counter
from pathlib import Path

from klane import constants as C

log = logging.getLogger(__name__)

SPLITS = ("train", "test", "unlabelled")
FILE_KINDS = ("pc", "bev_tensor", "label", "bev_image", "bev_image_label", "frontal_img")


def dataset_stats(index) -> dict:
    """Counts over a klane.io.DatasetIndex (see the module docstring for the keys)."""
    frames = list(index.frames)
    splits = Counter(rec.split for rec in frames)
    sequences: dict[str, dict] = {}
    for seq in index.sequences:
        sequences[seq] = {s: 0 for s in SPLITS} | {"total": 0, "description": list(index.description(seq))}
    for rec in frames:
        # A test label without any raw file has no sequence: count it under "(none)".
        entry = sequences.setdefault(rec.seq or "(none)", {s: 0 for s in SPLITS} | {"total": 0, "description": []})
        entry[rec.split] = entry.get(rec.split, 0) + 1
        entry["total"] += 1
    seq_words = Counter()
    for entry in sequences.values():
        for word in entry["description"]:
            seq_words[word] += entry["total"]
    test = [rec for rec in frames if rec.split == "test"]
    conditions = Counter()
    occlusion = Counter()
    lanes = Counter()
    for rec in test:
        words = set(rec.conditions)
        conditions.update(words)
        if not words & set(C.SHAPE_CONDITIONS):
            conditions["normal"] += 1
        occlusion.update(w for w in words if w in C.OCC_CONDITIONS)
        if rec.num_lanes is not None:
            lanes[str(rec.num_lanes)] += 1
    files = Counter(kind for rec in frames for kind in FILE_KINDS if rec.has(kind))
    return {
        "root": str(index.root),
        "num_frames": len(frames),
        "splits": {s: splits.get(s, 0) for s in SPLITS},
        "sequences": sequences,
        "sequence_conditions": _ordered(seq_words, C.TIME_CONDITIONS + C.ROAD_CONDITIONS),
        "conditions": _ordered(conditions, C.CONDITION_WORDS[:7] + ("normal",), skip=C.OCC_CONDITIONS),
        "occlusion": {w: occlusion.get(w, 0) for w in C.OCC_CONDITIONS},
        "lanes": dict(sorted(lanes.items(), key=lambda kv: int(kv[0]))),
        "files": {k: files.get(k, 0) for k in FILE_KINDS},
    }


def _ordered(counts: Counter, order: tuple[str, ...], skip: tuple[str, ...] = ()) -> dict[str, int]:
    """Known words in ``order`` (zeros included), then any other word alphabetically."""
    out = {w: counts.get(w, 0) for w in order}
    out.update({w: counts[w] for w in sorted(counts) if w not in out and w not in skip})
    return out


def render_stats_table(stats: dict) -> str:
    """Markdown tables of the counts."""
    n_test = stats["splits"]["test"]
    lines = [f"# Dataset statistics: {stats['root']}", "", f"{stats['num_frames']} frames", ""]
    lines += _table("split", stats["splits"], stats["num_frames"])
    lines += ["", "| sequence | description | train | test | unlabelled | total |", "|---|---|---|---|---|---|"]
    for seq, e in stats["sequences"].items():
        desc = ",".join(e["description"])
        lines.append(f"| {seq} | {desc} | {e['train']} | {e['test']} | {e['unlabelled']} | {e['total']} |")
    lines += [""] + _table("sequence condition (all frames)", stats["sequence_conditions"], stats["num_frames"])
    lines += [""] + _table("test condition", stats["conditions"], n_test)
    lines += [""] + _table("occlusion (test)", stats["occlusion"], n_test)
    lines += [""] + _table("lanes (test)", stats["lanes"], n_test)
    lines += [""] + _table("file present", stats["files"], stats["num_frames"])
    return "\n".join(lines) + "\n"


def _table(title: str, counts: dict[str, int], total: int) -> list[str]:
    rows = [f"| {title} | frames | % |", "|---|---|---|"]
    for key, n in counts.items():
        rows.append(f"| {key} | {n} | {100.0 * n / total:.1f} |" if total else f"| {key} | {n} | - |")
    return rows


def write_stats_charts(stats: dict, out_dir: str | Path, overwrite: bool = True) -> list[Path]:
    """PNG charts of the counts in ``out_dir``: pies (split, time, road, shape) and bars (occlusion, lanes, sequences).

    Returns:
        The paths written: stats_overview.png (all panels on one figure) and one stats_<name>.png per panel.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from klane.io.atomic import atomic_write_bytes

    out_dir = Path(out_dir)
    seq_words = stats["sequence_conditions"]
    cond = stats["conditions"]
    panels = {
        "split": ("pie", "Frames by split", stats["splits"]),
        "time": ("pie", "Time of day (all frames)", {w: seq_words.get(w, 0) for w in C.TIME_CONDITIONS}),
        "road": ("pie", "Road type (all frames)", {w: seq_words.get(w, 0) for w in C.ROAD_CONDITIONS}),
        "shape": (
            "pie",
            "Lane shape (test; a frame may have two)",
            {w: cond.get(w, 0) for w in ("normal",) + C.SHAPE_CONDITIONS},
        ),
        "occlusion": ("bar", "Occluded lane lines (test)", stats["occlusion"]),
        "lanes": ("bar", "Number of lanes (test)", stats["lanes"]),
        "sequences": ("stack", "Frames per sequence", stats["sequences"]),
    }
    written = []
    fig, axes = plt.subplots(2, 4, figsize=(20, 9))
    for ax, (name, (kind, title, data)) in zip(axes.ravel(), panels.items()):
        _draw(ax, kind, title, data)
        single, single_ax = plt.subplots(figsize=(6, 4.5) if kind != "stack" else (10, 4.5))
        _draw(single_ax, kind, title, data)
        written.append(_save(single, out_dir / f"stats_{name}.png", overwrite, atomic_write_bytes))
        plt.close(single)
    axes.ravel()[-1].axis("off")
    fig.suptitle(f"{stats['num_frames']} frames: {stats['root']}")
    written.insert(0, _save(fig, out_dir / "stats_overview.png", overwrite, atomic_write_bytes))
    plt.close(fig)
    return written


def _draw(ax, kind: str, title: str, data: dict) -> None:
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
        ax.bar_label(bars)
        ax.set_ylabel("frames")
    else:  # stacked bars of frames per sequence and split
        seqs = list(data)
        bottom = [0] * len(seqs)
        for split, colour in zip(SPLITS, ("tab:blue", "tab:orange", "tab:grey")):
            heights = [data[s].get(split, 0) for s in seqs]
            ax.bar([s.replace("seq_", "") for s in seqs], heights, bottom=bottom, label=split, color=colour)
            bottom = [b + h for b, h in zip(bottom, heights)]
        ax.set_xlabel("sequence")
        ax.set_ylabel("frames")
        ax.tick_params(axis="x", labelsize=7 if len(seqs) > 15 else 9, rotation=90 if len(seqs) > 15 else 0)
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))


def _save(fig, path: Path, overwrite: bool, write) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    return write(path, buf.getvalue(), overwrite=overwrite)
