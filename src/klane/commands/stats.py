"""`klane stats`: frames per split, sequence, condition, occlusion level and lane count, as a table and charts."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from klane.atomic import atomic_write_text
from klane.io import DatasetIndex
from klane.io.stats import dataset_stats, render_stats_table
from klane.outputs import check_output_folder

OUTPUTS = ("stats.json", "stats.md", "stats_*.png")  # what --out receives

NAME = "stats"
HELP = "dataset statistics of a K-Lane tree (table, JSON, PNG charts)"
DESCRIPTION = (
    "Count the frames of a K-Lane tree (real or synthetic) per split, sequence, condition word, occlusion level "
    "and lane count, from the folder listing and the text files only (no point cloud is read). Prints a Markdown "
    "table (or JSON with --json); with --out it writes stats.json, stats.md and PNG charts there instead and prints "
    "one line (JSON still with --json)."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("root", help="K-Lane tree")
    parser.add_argument("--out", help="folder for stats.json, stats.md and stats_*.png (created)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of the table")
    parser.add_argument("--overwrite", action="store_true", help="replace stats files already in --out")


def run(args: argparse.Namespace) -> int:
    from klane.vis.stats import write_stats_charts  # matplotlib: only with --out

    if not Path(args.root).is_dir():
        raise FileNotFoundError(f"{args.root}: no such folder; expected a K-Lane tree (train/, test/)")
    if args.out:
        check_output_folder(args.out, OUTPUTS, overwrite=args.overwrite)
    stats = dataset_stats(DatasetIndex(args.root))
    text = json.dumps(stats, indent=2)
    table = render_stats_table(stats)
    if args.json:
        print(text)
    elif not args.out:  # with --out the table is in stats.md: the terminal gets the summary line only
        print(table, end="")
    if args.out:
        out = Path(args.out)
        atomic_write_text(out / "stats.json", text + "\n", overwrite=args.overwrite)
        atomic_write_text(out / "stats.md", table, overwrite=args.overwrite)
        charts = write_stats_charts(stats, out, overwrite=args.overwrite)
        # stdout holds only the JSON with --json (pipe it to jq); the note goes to stderr
        splits = ", ".join(f"{n} {split}" for split, n in stats["splits"].items())
        print(
            f"{stats['num_frames']} frames ({splits}): wrote stats.json, stats.md and {len(charts)} charts to {out}",
            file=sys.stderr if args.json else None,
        )
    return 0
