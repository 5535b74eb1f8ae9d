"""``klane split ROOT``: move labelled frames or whole sequences into the test split (or back), all or nothing."""

from __future__ import annotations

import argparse

NAME = "split"
HELP = "move labelled frames or whole sequences into the test split with their conditions (or back to train)"
DESCRIPTION = (
    "Make test frames of labelled frames, as the published dataset lays them out: each label moves from "
    "train/seq_N/bev_tensor_label/ to test/ and description_frames_test.txt gets its line (the sequence's "
    "time and road words, then --conditions, and the label's lane count); the raw data stays in train/seq_N/. "
    "--to train moves them back (their lines go; every other line stays byte for byte). All or nothing: a "
    "failure, or a kill, leaves the tree as it was (the next klane split finishes the undo; klane split ROOT alone "
    "does only that)."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("root", metavar="ROOT", help="the K-Lane root (holds train/, test/)")
    parser.add_argument(
        "--seq",
        action="append",
        default=[],
        metavar="N",
        help="move every labelled frame of sequence N (or seq_N); repeatable",
    )
    parser.add_argument(
        "--frame",
        action="append",
        default=[],
        metavar="TS",
        help="move the frame with 15-digit time string TS; repeatable",
    )
    parser.add_argument("--to", choices=("test", "train"), default="test", help="the split to move into (default test)")
    parser.add_argument(
        "--conditions",
        default="",
        metavar="WORDS",
        help="test frames' words beyond the sequence's time and road: exactly one of occ0..occ6, and lightcurve, "
        "curve or merging where they apply (e.g. occ0 or curve,occ1); required with --to test",
    )


def run(args: argparse.Namespace) -> int:
    from klane.errors import InputError
    from klane.io.split import split_frames

    if not args.seq and not args.frame:  # nothing named: finish undoing a killed split, if there is one
        from klane.io.split import undo_unfinished

        if undo_unfinished(args.root):
            print(f"undid an unfinished klane split of {args.root}; the tree is as it was before it")
            return 0
        raise InputError("nothing to move: name labelled frames (--frame TS) or sequences (--seq N)")
    words = [w for w in args.conditions.split(",") if w.strip()]
    if args.to == "test" and not words:
        raise InputError("--conditions: required with --to test (e.g. --conditions occ0)")
    result = split_frames(args.root, seqs=args.seq, frames=args.frame, to=args.to, conditions=words)
    print(result.render())
    return 0
