"""klane train: train a preset (or a config .py file) into a run folder; --resume continues a killed run."""

from __future__ import annotations

import argparse
import math
import traceback
from pathlib import Path

from klane.config import TRAIN_PRECISIONS, apply_overrides, load_preset, preset_names
from klane.errors import KlaneError

NAME = "train"
HELP = "train a network from a preset (klane/presets/) or a .py config; --resume RUN_DIR continues a run exactly"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", help="a preset (" + ", ".join(preset_names()) + "; docs/training.md) or the "
                        "path of a .py file defining config()")
    parser.add_argument("--data-root", help="K-Lane tree to train on (overrides data.data_root)")
    parser.add_argument("--out", help="run folder (default runs/<config name>-<time>, rank 0's time on every rank)")
    parser.add_argument("--epochs", type=int, help="override train.epochs")
    parser.add_argument("--cache-dir", metavar="DIR",
                        help="folder for the exact input cache (overrides data.cache_dir; default: a folder of the "
                        "data root under $XDG_CACHE_HOME/klane or ~/.cache/klane; 'none': no cache)")
    parser.add_argument("--set", dest="overrides", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                        help="override config fields, e.g. train.lr=3e-4 model.backbone.hidden_dim=128")
    parser.add_argument("--resume", metavar="RUN_DIR", help="continue the run in RUN_DIR from its last.pt")
    parser.add_argument("--overwrite", action="store_true",
                        help="start a new run in an --out that holds one; the old run's last.pt, best.pt and "
                        "metrics.jsonl are kept beside it as numbered backups (last.pt.1.bak, ...)")
    parser.add_argument("--precision", choices=TRAIN_PRECISIONS,
                        help="override train.precision: auto (bf16 autocast on CUDA, fp32 on CPU; the default), fp32, "
                        "bf16 or fp16 (autocast with a GradScaler, for GPUs without bf16)")
    parser.add_argument("--dist-timeout", type=float, metavar="SECONDS",
                        help="DDP collective timeout (overrides train.dist_timeout_s, default 1800; also with "
                        "--resume)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from klane.train import resume, train  # torch: only when the command runs

    if args.resume:
        given = [o for o, v in (("--config", args.config), ("--set", args.overrides), ("--epochs", args.epochs),
                                ("--data-root", args.data_root), ("--out", args.out), ("--cache-dir", args.cache_dir),
                                ("--overwrite", args.overwrite), ("--precision", args.precision))
                 if v not in (None, [], False)]  # fmt: skip
        if given:
            raise ValueError(f"--resume continues a run with its saved config; don't combine it with {given[0]}")
        _check_timeout(args.dist_timeout)
        result = resume(args.resume, dist_timeout_s=args.dist_timeout)
    else:
        if not args.config:
            raise ValueError("give --config NAME_OR_PATH (a preset or a .py file), or --resume RUN_DIR")
        if args.epochs is not None and args.epochs < 1:
            raise ValueError(f"--epochs {args.epochs}: expected a positive number of epochs")
        cfg = _load_config(args.config)
        extra = list(args.overrides)
        if args.data_root:
            extra.append(f"data.data_root={args.data_root!r}")
        if args.cache_dir:
            extra.append(f"data.cache_dir={args.cache_dir!r}")
        if args.epochs is not None:
            extra.append(f"train.epochs={args.epochs}")
        if args.no_progress:
            extra.append("train.progress=False")
        if args.precision:
            extra.append(f"train.precision={args.precision!r}")
        if args.dist_timeout is not None:
            _check_timeout(args.dist_timeout)
            extra.append(f"train.dist_timeout_s={args.dist_timeout!r}")
        cfg = apply_overrides(cfg, extra)
        result = train(cfg, args.out, overwrite=args.overwrite)  # no --out: runs/<name>-<time>, one for all ranks
    best = "n/a" if result.best_f1 is None else f"{result.best_f1:.2f}"
    print(f"trained {result.epochs} epochs ({result.steps} steps) in {result.run_dir}; best val conf F1 {best}")
    return 0


def _check_timeout(seconds: float | None) -> None:
    from klane.constants import MAX_DIST_TIMEOUT_S

    if seconds is not None and not (math.isfinite(seconds) and 0 < seconds <= MAX_DIST_TIMEOUT_S):
        raise ValueError(f"--dist-timeout {seconds}: expected a positive number of seconds, at most "
                         f"{MAX_DIST_TIMEOUT_S:.0e}")  # fmt: skip


def _load_config(name_or_path: str):
    """``--config``: a preset name or a .py file defining config(); a file that fails to run is named, with the line
    and the error, instead of a traceback (a bug in a preset file is the user's input, not klane's)."""
    path = Path(name_or_path)
    if path.is_file() and path.suffix != ".py":
        raise ValueError(f"--config {name_or_path}: expected a preset name or a .py file defining config(), "
                         f"not a {path.suffix or 'suffix-less'} file")  # fmt: skip
    try:
        return load_preset(name_or_path)
    except SyntaxError as exc:
        raise ValueError(f"--config {name_or_path}: line {exc.lineno}: {exc.msg}") from None
    except (ValueError, FileNotFoundError, KlaneError):
        raise
    except Exception as exc:
        frame = traceback.extract_tb(exc.__traceback__)[-1]
        if Path(frame.filename).resolve() != path.resolve():
            raise  # it failed inside klane: a bug, with its traceback
        raise ValueError(f"--config {name_or_path}: line {frame.lineno}: {type(exc).__name__}: {exc}") from None
