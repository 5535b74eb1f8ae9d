"""klane train: train a preset (or a config .py file) into a run folder; --resume continues a killed run."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import shlex
import traceback
from pathlib import Path

from klane.config import TRAIN_PRECISIONS, ExperimentConfig, apply_overrides, check_field, load_preset, preset_names
from klane.errors import KlaneError

NAME = "train"
HELP = "train a network from a preset (klane/presets/) or a .py config; --resume RUN_DIR continues a run exactly"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        help="a preset (" + ", ".join(preset_names()) + "; docs/training.md) or the "
        "path of a .py file defining config()",
    )
    parser.add_argument("--data-root", help="K-Lane tree to train on (overrides data.data_root)")
    parser.add_argument("--out", help="run folder (default runs/<config name>-<time>, rank 0's time on every rank)")
    parser.add_argument("--epochs", type=int, help="override train.epochs")
    parser.add_argument(
        "--cache-dir",
        metavar="DIR",
        help="folder for the exact input cache (overrides data.cache_dir; default: a folder of the "
        "data root under $XDG_CACHE_HOME/klane or ~/.cache/klane; 'none': no cache)",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        nargs="+",
        action="extend",
        default=[],
        metavar="KEY=VALUE",
        help="override config fields, e.g. train.lr=3e-4 model.backbone.hidden_dim=128",
    )
    parser.add_argument(
        "--resume",
        metavar="RUN_DIR|auto",
        help="continue the run in RUN_DIR from its last.pt; 'auto' (with --config and --out): "
        "continue the run in --out when it holds one of this experiment, else start it, so the same "
        "command line restarted by torchrun or requeued by SLURM continues the job "
        "(a folder named auto: ./auto)",
    )
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="start a new run in an --out that holds one; the old run's last.pt, best.pt and "
        "metrics.jsonl are kept beside it as numbered backups (last.pt.1.bak, ...)",
    )
    parser.add_argument(
        "--precision",
        choices=TRAIN_PRECISIONS,
        help="override train.precision: auto (bf16 autocast on CUDA, fp32 on CPU; the default), fp32, "
        "bf16 or fp16 (autocast with a GradScaler, for GPUs without bf16)",
    )
    parser.add_argument(
        "--dist-timeout",
        type=float,
        metavar="SECONDS",
        help="DDP collective timeout (overrides train.dist_timeout_s, default 1800; also with --resume)",
    )
    parser.add_argument(
        "--plugin",
        dest="plugins",
        action="append",
        default=[],
        metavar="MODULE",
        help="allow the config's out-of-tree code from MODULE (a model.name or data.source "
        "'MODULE:callable'), imported from sys.path; a name in a config, checkpoint or run folder "
        "never imports anything without it (also with --resume)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    check_field("train.epochs", args.epochs, "--epochs")  # the config's ranges, before torch is imported
    check_field("train.dist_timeout_s", args.dist_timeout, "--dist-timeout")
    auto = args.resume == "auto"
    if auto and not (args.config and args.out):
        raise ValueError(
            "--resume auto needs --config and --out: the command line that starts the run, rerun as "
            "it is to continue it"
        )
    if auto and args.overwrite:
        raise ValueError("--resume auto continues or starts the run in --out; don't combine it with --overwrite")
    if args.resume and not auto:
        given = [
            o
            for o, v in (
                ("--config", args.config),
                ("--set", args.overrides),
                ("--epochs", args.epochs),
                ("--data-root", args.data_root),
                ("--out", args.out),
                ("--cache-dir", args.cache_dir),
                ("--overwrite", args.overwrite),
                ("--precision", args.precision),
            )
            if v not in (None, [], False)
        ]
        if given:
            raise ValueError(f"--resume continues a run with its saved config; don't combine it with {given[0]}")
        from klane.train import resume  # torch: only when the command runs

        with _resume_hint(args.resume, args.plugins, resuming=True):
            result = resume(args.resume, dist_timeout_s=args.dist_timeout, plugins=args.plugins)
    else:
        if not args.config:
            raise ValueError("give --config NAME_OR_PATH (a preset or a .py file), or --resume RUN_DIR")
        cfg = with_options(apply_overrides(_load_config(args.config), args.overrides), args)
        from klane.train.trainer import Trainer  # torch: only once the config is known to be good

        # --resume auto: continue the run in --out when it holds one of this experiment, else start it; no --out:
        # runs/<name>-<time>, one for all ranks
        trainer = Trainer(
            cfg, args.out, resume="auto" if auto else False, overwrite=args.overwrite, plugins=args.plugins
        )
        with _resume_hint(trainer.run_dir, args.plugins):
            result = trainer.fit()
    best = "n/a" if result.best_f1 is None else f"{result.best_f1:.2f}"
    print(f"trained {result.epochs} epochs ({result.steps} steps) in {result.run_dir}; best val conf F1 {best}")
    return 0


def with_options(cfg: ExperimentConfig, args: argparse.Namespace) -> ExperimentConfig:
    """``cfg`` with the options given on the command line (after ``--set``), as typed values through
    dataclasses.replace: the config's own checks apply to them."""
    data = {"data_root": args.data_root, "cache_dir": args.cache_dir}
    train = {
        "epochs": args.epochs,
        "precision": args.precision,
        "dist_timeout_s": args.dist_timeout,
        "progress": False if args.no_progress else None,
    }
    data = {k: v for k, v in data.items() if v}
    train = {k: v for k, v in train.items() if v is not None}
    if "dist_timeout_s" in train:
        train["dist_timeout_s"] = float(train["dist_timeout_s"])
    return dataclasses.replace(
        cfg, data=dataclasses.replace(cfg.data, **data), train=dataclasses.replace(cfg.train, **train)
    )


@contextlib.contextmanager
def _resume_hint(run_dir, plugins=(), resuming: bool = False):
    """Ctrl-C: the interrupt's message (klane.cli prints it, exit status 130) says the exact command that continues
    the run, or, before its first checkpoint, how to start over."""
    try:
        yield
    except KeyboardInterrupt:
        folder = Path(run_dir)
        if (folder / "last.pt").exists():
            extra = "".join(f" --plugin {shlex.quote(p)}" for p in plugins)  # a run of out-of-tree code needs them
            raise KeyboardInterrupt(
                f"interrupted; continue with: klane train --resume {shlex.quote(str(folder))}{extra}"
            )
        if not resuming:
            raise KeyboardInterrupt(
                f"interrupted before the first checkpoint of {folder}; start again with the same "
                "command and --overwrite"
            )
        raise


def _load_config(name_or_path: str):
    """``--config``: a preset name or a .py file defining config(); a file that fails to run is named, with the line
    and the error, instead of a traceback (a bug in a preset file is the user's input, not klane's)."""
    path = Path(name_or_path)
    if path.is_file() and path.suffix != ".py":
        raise ValueError(
            f"--config {name_or_path}: expected a preset name or a .py file defining config(), "
            f"not a {path.suffix or 'suffix-less'} file"
        )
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
