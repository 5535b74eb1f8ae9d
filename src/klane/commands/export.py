"""``klane export``: a klane checkpoint -> ONNX of the fused (BN- and tail-folded) model, and/or its weights as
safetensors (no pickle: any safetensors reader can load them, and ``--ckpt W.safetensors`` works everywhere)."""

from __future__ import annotations

import argparse

from klane.outputs import check_output_file

NAME = "export"
HELP = "export a checkpoint: the fused model as ONNX (opset 17, dynamic batch) and/or its weights as safetensors"
DESCRIPTION = (
    "Load a klane checkpoint. --onnx OUT: fuse it (model.fuse(): same outputs, faster) and write ONNX with inputs "
    "'proj' or 'pillars' + 'pillar_indices' and outputs 'conf' (probability; a RowRef network's decoded 0/1 map) "
    "and 'cls_logits' (RowRef networks also 'row_ext' and 'row_cls'), label orientation. Before it is written, "
    "onnxruntime (when installed) runs it on two random frames and must give the torch model's decoded map. "
    "--safetensors OUT: write the (unfused) weights as safetensors with the network's config in the metadata."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--ckpt", required=True, help="klane checkpoint (.pt or .safetensors) or zoo name (sim-drives)")
    parser.add_argument("--onnx", metavar="OUT.onnx", help="ONNX file to write")
    parser.add_argument("--safetensors", metavar="OUT.safetensors", help="safetensors weights file to write")
    parser.add_argument("--opset", type=int, default=17, help="ONNX opset (default 17)")
    parser.add_argument("--no-fuse", action="store_true", help="export the unfused model to ONNX")
    parser.add_argument("--no-check", action="store_true", help="do not compare onnxruntime's map with torch's")
    parser.add_argument("--overwrite", action="store_true", help="replace existing output files")


def onnx_opsets() -> tuple[int, int]:
    """The lowest and highest ONNX opset this torch's exporter takes (7..23 in torch 2.13)."""
    try:
        from torch.onnx import _constants

        return int(_constants.ONNX_MIN_OPSET), int(_constants.ONNX_MAX_OPSET)
    except (ImportError, AttributeError):  # a torch without the private table: the range torch 2.x documents
        return 7, 17


def require_onnx() -> None:
    """--onnx needs the onnx package (torch's exporter builds the graph with it): say which extra installs it."""
    try:
        import onnx  # noqa: F401
    except ImportError:
        raise ValueError("--onnx needs the onnx package, which is not installed: pip install 'klane[onnx]'") from None


def run(args: argparse.Namespace) -> int:
    from klane.export.checked import export_onnx_checked
    from klane.models import load_checkpoint  # torch: only when the command runs
    from klane.models.checkpoint import export_safetensors

    outputs = [p for p in (args.onnx, args.safetensors) if p]
    if not outputs:
        raise ValueError("give --onnx OUT.onnx and/or --safetensors OUT.safetensors")
    if args.onnx:
        require_onnx()  # before the opset check, which would otherwise be blamed
    low, high = onnx_opsets()
    if args.onnx and not low <= args.opset <= high:
        raise ValueError(f"--opset {args.opset}: this torch exports ONNX opsets {low}..{high} (default 17)")
    for option, path in (("--onnx", args.onnx), ("--safetensors", args.safetensors)):  # before the slow work
        if path:
            check_output_file(path, overwrite=args.overwrite, option=option)
    model, ckpt = load_checkpoint(args.ckpt)
    name = ckpt["config"]["model"]["name"]
    if args.safetensors:
        export_safetensors(args.safetensors, model, overwrite=args.overwrite)
        print(f"klane export: {args.ckpt} ({name}) -> {args.safetensors}")
    if args.onnx:
        net = model.eval() if args.no_fuse else model.fuse()
        _, check = export_onnx_checked(
            net, args.onnx, opset=args.opset, overwrite=args.overwrite, check=not args.no_check
        )
        print(f"klane export: {args.ckpt} ({name}) -> {args.onnx}")
        if not args.no_check:
            print(f"klane export: {check.summary()}")
    return 0
