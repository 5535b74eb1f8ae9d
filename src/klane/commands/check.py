"""``klane check DATA_ROOT``: validate a K-Lane tree and name every broken frame."""

from __future__ import annotations

import argparse
import json

NAME = "check"
HELP = "validate a K-Lane tree: layout, names, shapes, dtypes, label invariants, point counts, descriptions"
DESCRIPTION = (
    "Validate every file of a K-Lane tree and print a summary, then every broken frame by sequence and time "
    "string with the reason. Exit status 1 if anything is broken, 0 if the tree is clean, 2 for bad arguments. By "
    "default point clouds are checked by header and line count; --quick checks only headers and sizes, --deep "
    "parses every value; the default and --deep depths also compare each label with the labelling tool's count of "
    "its bev_image_label. Every depth reports an unfinished klane writer (klane-manifest.json) and what the "
    "published loaders would fail on, and finishes a label save cut short by a kill (its journal, under the tree "
    "lock, as klane app would; reported when it cannot)."
)
DEFAULT_MAX_POINTS_TEXT = "1048576"  # klane.io.pcd_header.DEFAULT_MAX_POINTS, without importing numpy for --help


def parse_max_points(text: str) -> int:
    """argparse type of --max-points (check, import-bag): a positive integer."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value}; expected a positive number of points")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("data_root", metavar="DATA_ROOT", help="the K-Lane root (holds train/, test/)")
    depth = parser.add_mutually_exclusive_group()
    depth.add_argument("--quick", action="store_true", help="headers and sizes only; do not load large pickles")
    depth.add_argument("--deep", action="store_true", help="parse every point cloud in full")
    parser.add_argument(
        "--max-points",
        type=parse_max_points,
        default=None,
        metavar="N",
        help="report a point cloud whose header claims more than N points without reading it, so memory stays "
        f"bounded (default {DEFAULT_MAX_POINTS_TEXT})",
    )
    parser.add_argument("--json", metavar="OUT", help="also write the report as JSON to OUT")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --json file")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from klane.atomic import atomic_write_text  # numpy: only when the command runs (fast --help)
    from klane.io.check import check_tree
    from klane.io.pcd import DEFAULT_MAX_POINTS
    from klane.outputs import check_output_file

    if args.json:
        check_output_file(args.json, overwrite=args.overwrite, option="--json")
    depth = "quick" if args.quick else "deep" if args.deep else "default"
    max_points = DEFAULT_MAX_POINTS if args.max_points is None else args.max_points
    report = check_tree(args.data_root, depth=depth, progress=not args.no_progress, max_points=max_points)
    print(report.render())
    if args.json:
        atomic_write_text(args.json, json.dumps(report.to_json(), indent=2) + "\n", overwrite=args.overwrite)
    return 0 if report.ok else 1
