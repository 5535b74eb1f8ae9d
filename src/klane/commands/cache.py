"""klane cache: fill the exact input cache of a tree before training, in shards over hosts or array-job tasks."""

from __future__ import annotations

import argparse

NAME = "cache"
HELP = "fill the input cache of a K-Lane tree ahead of training; --shard I/N fills one shard of a shared folder"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data-root", required=True, help="the K-Lane tree")
    parser.add_argument(
        "--cache-dir",
        metavar="DIR",
        default="",
        help="cache folder, shared by every shard and given to klane train --cache-dir (default: the "
        "data root's user cache folder, as klane train uses)",
    )
    parser.add_argument(
        "--input",
        choices=("proj", "pillars"),
        default="proj",
        help="the network input to cache (proj for proj* networks, pillars for pillars*)",
    )
    parser.add_argument(
        "--split",
        dest="splits",
        action="append",
        metavar="SPLIT",
        help="a split to cache (repeatable; default train and test, what training reads)",
    )
    parser.add_argument(
        "--shard",
        default="0/1",
        metavar="I/N",
        help="fill shard I of N (0 <= I < N, e.g. $SLURM_ARRAY_TASK_ID/4): every N-th frame by time "
        "stamp from the I-th; run all N, at once or one after another, into one --cache-dir",
    )
    parser.add_argument("--workers", type=int, default=1, help="worker processes (entries do not depend on it)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from klane.data.dataset import resolve_cache_dir
    from klane.data.prepare import fill_cache
    from klane.workers import parse_shard

    shard = parse_shard(args.shard)
    if args.workers < 1:
        raise ValueError(f"--workers {args.workers}: expected at least 1")
    if not Path(args.data_root).is_dir():
        raise FileNotFoundError(f"--data-root {args.data_root}: not a folder")
    if args.cache_dir.lower() == "none":
        raise ValueError("--cache-dir none: klane cache fills a cache; give a folder")
    folder = resolve_cache_dir(args.data_root, args.cache_dir)
    if folder is None:
        raise ValueError(f"{args.data_root}: its user cache folder cannot be written; give --cache-dir DIR")
    Path(folder).mkdir(parents=True, exist_ok=True)
    splits = tuple(args.splits or ("train", "test"))
    done = fill_cache(args.data_root, folder, args.input, splits, shard, args.workers, progress=not args.no_progress)
    print(
        f"{folder}: shard {shard[0]}/{shard[1]}: built {done.built}, kept {done.kept} of its {done.shard} frames "
        f"({done.frames} in all)"
    )
    return 0
