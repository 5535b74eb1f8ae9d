"""The `klane` command line: one subcommand per module in klane/commands/.

Each command module defines ``NAME`` (the subcommand), ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int``. Handlers import their heavy dependencies (torch, the app) inside ``run`` so that
``klane --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys

import klane
import klane.commands


class CommandError(Exception):
    """A user-facing error: printed as one line, exit status 2, no traceback."""


def _command_modules() -> list:
    modules = []
    for info in sorted(pkgutil.iter_modules(klane.commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"klane.commands.{info.name}")
        if hasattr(module, "NAME") and hasattr(module, "run"):
            modules.append(module)
    return modules


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="klane", description="klane: lidar lane detection devkit (K-Lane format, benchmark, networks, sim, app)."
    )
    parser.add_argument("--version", action="version", version=f"klane {klane.__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module in _command_modules():
        p = sub.add_parser(module.NAME, help=module.HELP, description=getattr(module, "DESCRIPTION", module.HELP))
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s"
    )
    if not getattr(args, "_run", None):
        parser.print_help()
        return 0
    try:
        return int(args._run(args) or 0)
    except (CommandError, ValueError, FileNotFoundError, FileExistsError, KeyError, TypeError) as exc:
        # Bad input from the user: one clear line, no traceback (set KLANE_TRACEBACK=1 to debug).
        import os

        if os.environ.get("KLANE_TRACEBACK"):
            raise
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"klane {args.command}: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"klane {args.command}: interrupted", file=sys.stderr)
        return 130
