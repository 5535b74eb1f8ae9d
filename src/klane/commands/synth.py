"""klane synth: generate a synthetic K-Lane dataset (lidar, labels, BEV images, camera)."""

from __future__ import annotations

import argparse

NAME = "synth"
HELP = "generate a synthetic K-Lane dataset (OS2-64 lidar + camera) with K-Lane-Sim"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from klane.sim.presets import PRESETS
    from klane.sim.sensor import SENSORS

    parser.add_argument("out_dir", help="output folder (must be empty unless --overwrite)")
    parser.add_argument("--frames", type=int, default=200, help="number of frames (default 200)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (same seed, same bytes)")
    parser.add_argument(
        "--preset",
        choices=PRESETS,
        default="klane",
        help="klane: 15 sequences in K-Lane's urban/highway, day/night mix; small: short sequences",
    )
    parser.add_argument("--workers", type=int, default=1, help="worker processes (output does not depend on it)")
    parser.add_argument(
        "--pcd-format",
        choices=("ascii", "binary", "binary_compressed"),
        default="ascii",
        help="point cloud encoding (K-Lane's recorder wrote ascii)",
    )
    parser.add_argument("--no-camera", action="store_true", help="skip the front camera images")
    parser.add_argument(
        "--test-split",
        choices=("frames", "drives"),
        default="frames",
        help="frames: about half of every drive's frames are test frames, interleaved (K-Lane's own split; a test "
        "frame has a training neighbour on the same road); drives: whole drives are held out (unseen roads)",
    )
    parser.add_argument(
        "--test-fraction",
        type=float,
        default=0.5,
        metavar="F",
        help="share of the frames in the test split (default 0.5; e.g. 0.1 for a training set whose test drives "
        "validate the training)",
    )
    parser.add_argument(
        "--frame-gap",
        metavar="GAP",
        help="between a drive's consecutive frames: seconds (0.1 = 10 Hz, the default; 2s) or metres driven (15m), "
        "so a drive's frames spread along its road as a labelled dataset samples a recording",
    )
    parser.add_argument(
        "--drive-frames",
        type=int,
        metavar="N",
        help="the most frames one drive (sequence) holds (default 100; small: 6 or fewer): more frames give more "
        "drives of the 15 K-Lane-like groups, not longer ones",
    )
    parser.add_argument(
        "--road",
        choices=("steady", "changing"),
        default="steady",
        help="steady: one lane layout a drive; changing: a drive through changing road (lane widths, lane count, "
        "line styles and urban junction areas change along it; best with --frame-gap)",
    )
    parser.add_argument(
        "--lean",
        action="store_true",
        help="a training set: no camera images, and no pillar tensors (bev_tensor) or BEV images on train frames "
        "(3.4 MB a train frame with --pcd-format binary_compressed, not 25); klane check lists them as missing",
    )
    parser.add_argument(
        "--append",
        action="store_true",
        help="add the drives to the klane tree in OUT_DIR, numbered after its sequences and timed after its "
        "frames (--seed: use another seed than the tree's for new roads); nothing of the old tree is rewritten "
        "but description_frames_test.txt, which gets the new test frames' lines after its own",
    )
    parser.add_argument(
        "--sensor",
        choices=sorted(SENSORS),
        default="os2-64",
        help="lidar model (K-Lane: os2-64; others write clouds of their own size and record it in each sequence's "
        "sensor.txt, so klane check validates them against that sensor and passes)",
    )
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the K-Lane tree in a non-empty OUT_DIR: the new tree is built beside it and swapped in when "
        "complete; refused (naming the file) if the tree holds a file klane did not write",
    )
    parser.add_argument(
        "--shard",
        metavar="I/K",
        help="write shard I of K (0 <= I < K, e.g. $SLURM_ARRAY_TASK_ID/K) of the same tree into a "
        "shared OUT: the sequences I, I+K, ..., the bytes one process writes; the last shard to end "
        "writes the test descriptions and the manifest. Rerun a killed shard alone",
    )


def run(args: argparse.Namespace) -> int:
    from klane.sim import generate

    if args.seed < 0:
        raise ValueError(f"--seed {args.seed}: expected an integer >= 0")
    from klane.sim.presets import DEFAULT_DRIVE_FRAMES, parse_frame_gap

    gap = parse_frame_gap(args.frame_gap) if args.frame_gap is not None else None
    plan_args = {
        "test_split": args.test_split,
        "frame_gap": gap,
        "drive_frames": DEFAULT_DRIVE_FRAMES if args.drive_frames is None else args.drive_frames,
        "test_fraction": args.test_fraction,
        "road": args.road,
    }
    if args.shard is not None:
        changed = (
            gap is not None or args.drive_frames is not None or args.test_split != "frames" or args.road != "steady"
        )
        if args.append or args.lean or changed:
            raise ValueError(
                "--shard writes the default plan; don't combine it with --append, --lean, --frame-gap, "
                "--drive-frames, --test-split drives or --road changing"
            )
        return _run_shard(args)
    out = generate(
        args.out_dir,
        frames=args.frames,
        seed=args.seed,
        preset=args.preset,
        workers=args.workers,
        pcd_format=args.pcd_format,
        camera=not args.no_camera,
        sensor=args.sensor,
        overwrite=args.overwrite,
        progress=True,
        lean=args.lean,
        append=args.append,
        **plan_args,
    )
    print(
        f"{'added drives to the' if args.append else 'wrote a synthetic'} K-Lane tree {'in' if args.append else 'to'} {out}"
    )
    return 0


def _run_shard(args: argparse.Namespace) -> int:
    from klane.sim.shards import generate_shard
    from klane.workers import parse_shard

    if args.overwrite:
        raise ValueError("--shard writes into a new or partly written OUT; don't combine it with --overwrite")
    shard = parse_shard(args.shard)
    finished = generate_shard(
        args.out_dir,
        frames=args.frames,
        seed=args.seed,
        shard=shard,
        preset=args.preset,
        workers=args.workers,
        pcd_format=args.pcd_format,
        camera=not args.no_camera,
        sensor=args.sensor,
        progress=True,
    )
    tail = "; all shards are in: the tree is finished" if finished else "; the last shard to end finishes the tree"
    print(f"wrote shard {shard[0]}/{shard[1]} of a synthetic K-Lane tree to {args.out_dir}{tail}")
    return 0
