"""``klane app``: the local web app (browse, visualise, calibrate, annotate, label, explain)."""

from __future__ import annotations

import argparse

NAME = "app"
HELP = "start the local web app on a K-Lane tree (browse, visualise, calibrate, annotate, label lanes)"
DESCRIPTION = (
    "Serve the klane web app for one K-Lane tree and print its URL. Binds to 127.0.0.1 unless --host says "
    "otherwise. Inference is optional: the page offers the heuristic, the checkpoints of --ckpt / --ckpt-dir and the "
    "prediction folders of --pred-dir."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data-root", required=True, help="the K-Lane tree (train/, test/, descriptions)")
    model = parser.add_mutually_exclusive_group()
    model.add_argument(
        "--ckpt",
        action="append",
        default=[],
        help="a klane checkpoint or zoo name (sim-drives) to offer (repeatable); the first is loaded (with no "
        "--ckpt, --model or --pred-dir: the shipped sim-drives pre-labeller)",
    )
    model.add_argument("--model", choices=["heuristic"], help="start with the model-free heuristic detector")
    parser.add_argument(
        "--ckpt-dir", action="append", default=[], help="offer every checkpoint (*.pt, *.pth, *.ckpt) under it"
    )
    parser.add_argument(
        "--pred-dir",
        action="append",
        default=[],
        metavar="PRED",
        help="offer a folder of <ts>.npz predictions of any method beside the models (repeatable; named by the "
        "folder): drawn over the BEV and camera and scored against the label; the first is active when no --ckpt "
        "or --model is given",
    )
    parser.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    parser.add_argument("--port", type=int, default=8765, help="port (default 8765)")
    parser.add_argument(
        "--allow-host",
        action="append",
        default=[],
        metavar="NAME",
        help="a host name (or IP) the page may be opened by, besides the loopback names and --host (repeatable); "
        "other Host headers are refused, also with --host 0.0.0.0",
    )


def run(args: argparse.Namespace) -> int:
    from klane.app.guard import LOOPBACK_HOSTS, allowed_hosts_for
    from klane.app.models import build_catalog
    from klane.app.server import bind, create_app, serve

    if not 0 < args.port < 65536:
        raise ValueError(f"--port {args.port}: expected 1..65535")
    allowed = allowed_hosts_for(args.host, args.allow_host)
    sock = bind(args.host, args.port)  # a busy port fails here, in one line, before the URL is printed
    with sock:
        models = build_catalog(
            args.ckpt, args.ckpt_dir, start_heuristic=args.model == "heuristic", pred_dirs=args.pred_dir
        )
        app = create_app(args.data_root, models=models, allowed_hosts=allowed)
        host = f"[{args.host}]" if ":" in args.host else args.host
        n = len(app.state.klane.index.frames)
        print(
            f"klane app: {n} frames from {args.data_root}; open http://{host}:{args.port}/ (Ctrl-C to stop)", flush=True
        )
        if args.host not in LOOPBACK_HOSTS:
            print(
                f"klane app: listening on {args.host}: anyone who can reach this address can edit the tree", flush=True
            )
            print(f"klane app: answering the Host names {', '.join(allowed)} (add more with --allow-host)", flush=True)
        serve(app, host=args.host, port=args.port, sock=sock)
    return 0
