"""`klane heuristic`: the paper's threshold + DBSCAN + line-fit baseline over a split, one prediction file a frame."""

from __future__ import annotations

import argparse

NAME = "heuristic"
HELP = "run the heuristic lane baseline (no training) and write one prediction npz per frame"
DESCRIPTION = (
    "Run the classical baseline of the K-Lane paper (bright ground points, DBSCAN, line fit) on every frame of a "
    "split and write PRED_DIR/<ts>.npz, the files `klane evaluate` reads. Parameters default to values tuned on "
    "K-Lane-Sim train frames; --set overrides them (e.g. --set threshold=25 fit_order=2)."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data-root", required=True, help="K-Lane tree (real or synthetic)")
    parser.add_argument("--out", required=True, help="prediction folder (created)")
    parser.add_argument("--split", default="test", choices=("train", "test", "unlabelled"), help="default: test")
    parser.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    parser.add_argument("--overwrite", action="store_true", help="replace existing prediction files")
    parser.add_argument("--set", nargs="*", default=[], metavar="NAME=VALUE", help="detector parameters")


def parse_params(items: list[str]) -> dict:
    """NAME=VALUE strings -> keyword arguments of HeuristicDetector (values parsed as Python literals)."""
    import ast
    import dataclasses

    from klane.heuristic import HeuristicParams

    known = {f.name for f in dataclasses.fields(HeuristicParams)}
    params = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or name not in known:
            raise ValueError(f"--set {item!r}: expected NAME=VALUE with NAME one of {sorted(known)}")
        try:
            params[name] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            params[name] = value  # a bare word such as reflectivity
    return params


def run(args: argparse.Namespace) -> int:
    from klane.heuristic import HeuristicDetector, predict_split
    from klane.io import DatasetIndex

    if args.workers < 1:
        raise ValueError(f"--workers {args.workers}; expected >= 1")
    detector = HeuristicDetector(**parse_params(args.set))
    index = DatasetIndex(args.data_root)
    summary = predict_split(
        index, args.out, split=args.split, detector=detector, workers=args.workers, overwrite=args.overwrite,
        progress=True,
    )  # fmt: skip
    fps = 1.0 / summary.seconds_per_frame if summary.seconds_per_frame > 0 else float("inf")
    print(
        f"wrote {summary.written} predictions to {args.out} ({summary.seconds_per_frame * 1000:.1f} ms a frame, "
        f"{fps:.1f} FPS detection on one core); {len(summary.skipped)} frames without a point cloud skipped"
    )
    return 0
