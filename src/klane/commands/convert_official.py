"""``klane convert-official``: a published K-Lane checkpoint (.pth) -> a klane checkpoint (.pt)."""

from __future__ import annotations

import argparse

from klane.outputs import check_output_file

NAME = "convert-official"
HELP = "convert a published LLDN-GFC checkpoint (Proj28-GFC-T3 grid-seg or RowRef) into a klane checkpoint"
DESCRIPTION = (
    "Load a checkpoint of the published K-Lane implementation (bare state dict or {'net': ...}, with or without "
    "the 'module.' prefix; read with weights_only, so a file that would run code is refused), check every key and "
    "shape, say which published checkpoint it is (its layout; its size and SHA-256 are printed), and write it in "
    "klane's checkpoint format. Proj28_GFC-T3_RowRef_82_73.pth (the checkpoint the "
    "published validation script loads) is --name proj28-gfc-t3-rowref; its unsaved lane embeddings are replayed "
    "as a published run draws them."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("src", metavar="IN.pth", help="published checkpoint")
    parser.add_argument("dst", metavar="OUT.pt", help="klane checkpoint to write")
    parser.add_argument(
        "--name",
        default=None,
        help="network of the checkpoint (default: the one whose published layout the file has): proj28-gfc-t3 "
        "(Proj28_GFC-T3_Seg_82_11.pth, LLDN-GFC, 82.12 conf F1) or proj28-gfc-t3-rowref "
        "(Proj28_GFC-T3_RowRef_82_73.pth, RLLDN-LC)",
    )
    parser.add_argument("--overwrite", action="store_true", help="replace OUT.pt if it exists")


def run(args: argparse.Namespace) -> int:
    from klane.errors import InputError
    from klane.models import count_parameters, save_checkpoint  # torch: only when the command runs
    from klane.models.checkpoint import model_config_dict
    from klane.models.official import load_official
    from klane.models.published import read_state, recognise

    check_output_file(args.dst, overwrite=args.overwrite, option="OUT.pt")  # before the load
    state = read_state(args.src)  # read once: recognised, then converted
    found = recognise(args.src, state)
    print(found.render())
    name = args.name
    if name is None:
        if found.checkpoint is None:
            raise InputError(f"{found.render()}; name its network with --name")
        name = found.checkpoint.name
    try:
        model = load_official(state, name)
    except ValueError as exc:
        hint = (
            f" (the file has the layout of {found.checkpoint.file}: --name {found.checkpoint.name})"
            if (found.checkpoint is not None and found.checkpoint.name != name)
            else ""
        )
        raise InputError(f"{args.src}: {str(exc).removeprefix('official state dict: ')}{hint}") from None
    source = {
        "official": str(args.src),
        "size": found.size,
        "sha256": found.sha256,
        "published": found.checkpoint.file if found.checkpoint else None,
    }
    config = {"model": model_config_dict(model), "source": source}
    save_checkpoint(args.dst, model, config, epoch=0, overwrite=args.overwrite)
    print(f"klane convert-official: {args.src} -> {args.dst} ({model.name}, {count_parameters(model):,} parameters)")
    return 0
