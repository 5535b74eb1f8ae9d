"""`klane explain`: block heatmaps and GFC-T attention pictures of a checkpoint on one frame."""

from __future__ import annotations

import argparse
from pathlib import Path

from klane.constants import GRID_COLS, GRID_ROWS
from klane.io import DatasetIndex
from klane.outputs import check_output_folder
from klane.vis import save_png

NAME = "explain"
HELP = "pictures of what a network sees on one frame: BEV + label + prediction, block heatmaps, attention"
DESCRIPTION = (
    "Load a checkpoint, run it on one frame with forward hooks (outputs unchanged) and write PNGs to --out: "
    "explain_<ts>_input.png (BEV with label and prediction), explain_<ts>_features.png (a few channels of every "
    "backbone block), and for GFC-T networks explain_<ts>_attention.png (the query patch's head-averaged attention "
    "per block over the BEV, with the labels and the query box); for RowRef networks also "
    "explain_<ts>_lane_attention.png (lane-to-lane attention of the lane-correlation block). --query ROW,COL is a label cell (row 0 farthest "
    "ahead, col 0 leftmost); by default a cell on an occluded lane, else the centre of the ego lane."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--ckpt", required=True, help="checkpoint (klane-ckpt-1) or a zoo name (sim-drives)")
    parser.add_argument("--data-root", required=True, help="K-Lane tree")
    parser.add_argument("--frame", required=True, metavar="TS", help="the frame's 15-digit time string")
    parser.add_argument("--query", type=parse_query, metavar="ROW,COL", help="query label cell (default: automatic)")
    parser.add_argument("--out", default="explain", help="output folder (default ./explain)")
    parser.add_argument("--overwrite", action="store_true", help="replace existing pictures")


def parse_query(text: str) -> tuple[int, int]:
    """ "ROW,COL" -> (row, col) label cell, inside the 144 x 144 grid."""
    parts = text.split(",")
    try:
        row, col = (int(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--query {text!r}: expected ROW,COL (two integers)") from None
    if not (0 <= row < GRID_ROWS and 0 <= col < GRID_COLS):
        raise argparse.ArgumentTypeError(f"--query {text!r}: row in 0..{GRID_ROWS - 1} and col in 0..{GRID_COLS - 1}")
    return row, col


def run(args: argparse.Namespace) -> int:
    from klane.explain.frame import PICTURES, explain_frame  # torch: only when the command runs
    from klane.models import load_checkpoint
    from klane.models.checkpoint import zoo_file

    if not Path(zoo_file(args.ckpt)).is_file():  # a file, or a zoo name (sim-drives)
        raise FileNotFoundError(f"{args.ckpt}: checkpoint not found")
    out = Path(args.out)  # refuse existing pictures and an unwritable folder before the (slow) forward pass
    check_output_folder(out, [f"explain_{args.frame}_{name}.png" for name in PICTURES], overwrite=args.overwrite)
    model, _ = load_checkpoint(args.ckpt)
    index = DatasetIndex(args.data_root)
    images = explain_frame(model, index, args.frame, query=args.query)
    for name, rgb in images.items():
        path = save_png(out / f"explain_{args.frame}_{name}.png", rgb, overwrite=args.overwrite)
        print(f"wrote {path} ({rgb.shape[1]} x {rgb.shape[0]})")
    return 0
