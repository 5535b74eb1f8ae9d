"""klane demo: synthetic data -> train a CPU-sized LLDN-GFC -> evaluate -> pictures, in one command."""

from __future__ import annotations

import argparse
from pathlib import Path

from klane.config import check_field
from klane.outputs import check_output_folder

NAME = "demo"
# what a demo writes
ENTRIES = {"data", "run", "predictions", "pictures", "unseen", "metrics.json", "table.md", "demo.json"}
HELP = "synthesise a small K-Lane-Sim set, train a CPU-sized LLDN-GFC, evaluate it and draw pictures"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="klane-demo", help="output folder (default ./klane-demo); re-runs resume")
    parser.add_argument("--frames", type=int, default=80, help="synthetic frames (about half are test frames)")
    parser.add_argument("--epochs", type=int, default=None, help="override the demo preset's epochs")
    parser.add_argument("--seed", type=int, default=2021, help="seed of the synthetic data")
    parser.add_argument("--pictures", type=int, default=3, help="test frames to draw")
    parser.add_argument(
        "--unseen-frames",
        type=int,
        default=32,
        metavar="N",
        help="also score the network on drives it never saw: a fresh klane-preset tree of N frames (another seed), "
        "beside the heuristic (default 32; 0: skip)",
    )
    parser.add_argument("--overwrite", action="store_true", help="run again in an --out that holds a finished demo")
    parser.add_argument(
        "--set",
        dest="overrides",
        nargs="+",
        action="extend",
        default=[],
        metavar="KEY=VALUE",
        help="override fields of the demo preset (klane/presets/demo.py)",
    )


def run(args: argparse.Namespace) -> int:
    from klane.demo import run_demo

    if args.frames < 4:
        raise ValueError(f"--frames {args.frames}: need at least 4 (train and test frames)")
    check_field("train.epochs", args.epochs, "--epochs")  # the config's range, written once
    for option, value, least in (
        ("--seed", args.seed, 0),
        ("--pictures", args.pictures, 0),
        ("--unseen-frames", args.unseen_frames, 0),
    ):
        if value is not None and value < least:
            raise ValueError(f"{option} {value}: expected an integer >= {least}")
    out = Path(args.out)
    if foreign := [p for p in (out.iterdir() if out.is_dir() else ()) if p.name not in ENTRIES and p.name[0] != "."]:
        raise ValueError(f"{foreign[0]}: not a klane demo file; --out {out} must be a new folder or an earlier demo's")
    check_output_folder(out, ("demo.json",), overwrite=args.overwrite)  # a killed demo resumes; a finished one asks
    result = run_demo(
        args.out,
        frames=args.frames,
        epochs=args.epochs,
        seed=args.seed,
        pictures=args.pictures,
        overrides=tuple(args.overrides),
        unseen_frames=args.unseen_frames,
    )
    print(result.table)
    total = result.metrics["total"]
    times = ", ".join(f"{k[:-2]} {v:.0f} s" for k, v in result.timings.items())
    print(f"test conf F1 {total['conf']:.1f}, cls F1 {total['cls']:.1f} ({times})")
    print(
        f"wrote {result.out_dir}/metrics.json, table.md, demo.json and {len(result.pictures)} pictures in "
        f"{result.out_dir}/pictures"
    )
    return 0
