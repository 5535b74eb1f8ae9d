"""``klane export``: a klane checkpoint -> ONNX of the fused (BN- and tail-folded) model."""

from __future__ import annotations

import argparse

NAME = "export"
HELP = "export a checkpoint's fused model to ONNX (opset 17, dynamic batch)"
DESCRIPTION = (
    "Load a klane checkpoint, fuse it (model.fuse(): same outputs, faster) and write ONNX with inputs 'proj' or "
    "'pillars' + 'pillar_indices' and outputs 'conf' (probability) and 'cls_logits', label orientation."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--ckpt", required=True, help="klane checkpoint (.pt)")
    parser.add_argument("--onnx", required=True, metavar="OUT.onnx", help="ONNX file to write")
    parser.add_argument("--opset", type=int, default=17, help="ONNX opset (default 17)")
    parser.add_argument("--no-fuse", action="store_true", help="export the unfused model")
    parser.add_argument("--overwrite", action="store_true", help="replace OUT.onnx if it exists")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from klane.models import load_checkpoint
    from klane.models.export import export_onnx

    if Path(args.onnx).exists() and not args.overwrite:
        raise FileExistsError(f"{args.onnx}: already exists; pass --overwrite to replace it")
    model, ckpt = load_checkpoint(args.ckpt)
    model = model.eval() if args.no_fuse else model.fuse()
    export_onnx(model, args.onnx, opset=args.opset, overwrite=args.overwrite)
    print(f"klane export: {args.ckpt} ({ckpt['config']['model']['name']}) -> {args.onnx}")
    return 0
