"""``klane upgrade ROOT``: rewrite an older klane tree's labelling images in the released forms, in place."""

from __future__ import annotations

import argparse

NAME = "upgrade"
HELP = "rewrite an older klane tree's bev_image / bev_image_label files in the released K-Lane forms, in place"
DESCRIPTION = (
    "Rewrite, in place, the labelling images an older klane wrote: each RGB bev_image becomes the released "
    "(1152, 576) float32 intensity raster, recomputed from the frame's point cloud; each bev_image_label in the "
    "older RGB lane colours has its colours remapped to the labelling tool's BGR colours, pixel for pixel (nothing "
    "redrawn). Files already in the released form, labels and every other file stay byte-identical; each file is "
    "replaced atomically, holding the tree lock klane app's saves take, and klane-manifest.json records the run. A "
    "file to rewrite that is a link or lies outside the tree is refused before anything is written; a killed "
    "upgrade is finished by running it again. Exit status 0 when done, 1 if some file could not be upgraded "
    "(named), 2 for bad arguments."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("root", metavar="ROOT", help="the K-Lane root (holds train/, test/)")
    parser.add_argument("--dry-run", action="store_true", help="list what would be rewritten; write nothing")


def run(args: argparse.Namespace) -> int:
    from klane.io.upgrade import upgrade_tree  # numpy: only when the command runs (fast --help)

    report = upgrade_tree(args.root, dry_run=args.dry_run)
    print(report.render())
    return 0 if report.ok else 1
