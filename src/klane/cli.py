"""The `klane` command line: one subcommand per module in klane/commands/.

Each command module defines ``NAME`` (the subcommand), ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int``. Handlers import their heavy dependencies (torch, the app) inside ``run`` so that
``klane --help`` stays fast.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import logging
import os
import pkgutil
import re
import sys

import klane
import klane.commands
from klane.errors import CommandError, KlaneError

__all__ = ["CommandError", "build_parser", "input_error_message", "main"]

# Built-in errors klane's readers and commands raise for bad input (their message names the file or option).
_INPUT_ERRORS = (ValueError, FileNotFoundError, FileExistsError)
# Errors of the operating system about a named path the user gave (read-only folder, a directory for a file).
_PATH_ERRORS = (PermissionError, IsADirectoryError, NotADirectoryError)
# Errors of the operating system about where output goes (full disk, read-only mount): the user's to fix.
_DISK_ERRNOS = {errno.ENOSPC, errno.EROFS, errno.EDQUOT, errno.EFBIG, errno.EACCES, errno.EPERM}
# Errors of the operating system about the path itself (a name too long, a loop of links, a folder where a file
# goes, a device): whatever the command, the path is the user's to fix.
_PATH_ERRNOS = {
    errno.ENAMETOOLONG,
    errno.ELOOP,
    errno.ENOTDIR,
    errno.EISDIR,
    errno.ENOTEMPTY,
    errno.ENXIO,
    errno.ENODEV,
    errno.EBUSY,
    errno.ETXTBSY,
    errno.EXDEV,
    errno.EMLINK,
}
_ERRNO_HINTS = {
    errno.ENAMETOOLONG: " (at most 255 bytes a name, 4096 a path)",
    errno.ELOOP: " (a symbolic link that leads back to itself)",
}
# How torch re-raises an error of a DataLoader worker: "Caught ValueError in DataLoader worker process 0.\nOriginal
# Traceback ...", the worker's traceback ending in the original "ValueError: <message>" line.
_WORKER_ERROR = re.compile(r"^Caught \w+ in DataLoader worker process \d+\.")
_LAST_LINE = re.compile(r"^[\w.]+: (?P<message>.+)$")


def _worker_message(text: str) -> str | None:
    """The original one-line message of an error met inside a DataLoader worker (it names the file)."""
    if not _WORKER_ERROR.match(text):
        return None
    lines = [line for line in text.splitlines() if line.strip()]
    match = _LAST_LINE.match(lines[-1].strip()) if lines else None
    return match.group("message") if match else None


def input_error_message(exc: BaseException) -> str | None:
    """The one-line message of an input error, or None when ``exc`` is a bug (it keeps its traceback).

    Input errors are klane's own (klane.errors, which also covers config keys and types), ValueError,
    FileNotFoundError, FileExistsError, PermissionError / IsADirectoryError / NotADirectoryError naming a
    file, an OSError about the path itself (a name too long, a loop of links, ...), and a full or read-only disk.
    One met inside a DataLoader worker gives the worker's original message. A
    TypeError or KeyError that is not klane's is a bug.
    """
    text = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)
    inner = _worker_message(text)  # torch re-raises a worker's error as the same type with a longer message
    if isinstance(exc, OSError) and exc.errno in _DISK_ERRNOS:
        where = f"{exc.filename}: " if exc.filename is not None else ""
        return f"{where}{exc.strerror or exc}"
    if isinstance(exc, OSError) and exc.errno in _PATH_ERRNOS and exc.filename is not None:
        return f"{exc.filename}: {exc.strerror or exc}{_ERRNO_HINTS.get(exc.errno, '')}"
    if isinstance(exc, (KlaneError, *_INPUT_ERRORS)):
        if inner is not None:
            return inner
        if isinstance(exc, OSError) and exc.filename is not None and not str(exc).startswith(str(exc.filename)):
            return f"{exc.filename}: {exc.strerror or exc}"
        return str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    if isinstance(exc, _PATH_ERRORS) and exc.filename is not None:
        return f"{exc.filename}: {exc.strerror or exc}"
    return None


def _command_modules() -> list:
    modules = []
    for info in sorted(pkgutil.iter_modules(klane.commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"klane.commands.{info.name}")
        if hasattr(module, "NAME") and hasattr(module, "run"):
            modules.append(module)
    return modules


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser of every subcommand; with ``only`` (the subcommand given) the others get their name and help but
    not their options, whose choices may import a package (``klane synth``'s presets import K-Lane-Sim): an
    argument error of one command costs that command's options only."""
    parser = argparse.ArgumentParser(
        prog="klane", description="klane: lidar lane detection devkit (K-Lane format, benchmark, networks, sim, app)."
    )
    parser.add_argument("--version", action="version", version=f"klane {klane.__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module in _command_modules():
        p = sub.add_parser(module.NAME, help=module.HELP, description=getattr(module, "DESCRIPTION", module.HELP))
        if only is None or module.NAME == only:
            module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


# Third-party loggers whose INFO lines are noise to a user (matplotlib's "Using categorical units ..." per chart);
# their warnings still show, and --verbose shows everything.
_QUIET_LOGGERS = ("matplotlib", "PIL")


def _configure_logging(verbose: bool) -> None:
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if not verbose:
        for name in _QUIET_LOGGERS:
            logging.getLogger(name).setLevel(logging.WARNING)


def _closed_pipe() -> int:
    """stdout's reader went away (``klane infer ... | head``): stop quietly, as Unix tools do. stdout is pointed at
    /dev/null so that the interpreter's final flush does not raise a second BrokenPipeError."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):  # stdout without a file descriptor (a test's capture)
        pass
    return 141  # 128 + SIGPIPE, what a shell reports for a tool killed by a closed pipe


def _subcommand(argv: list[str]) -> str | None:
    """The subcommand word of ``argv`` (the first word after klane's own flags), or None."""
    for word in argv:
        if word not in ("-v", "--verbose"):
            return None if word.startswith("-") else word
    return None


def main(argv: list[str] | None = None) -> int:
    parser = build_parser(only=_subcommand(sys.argv[1:] if argv is None else argv))
    args = parser.parse_args(argv)
    _configure_logging(args.verbose)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 0
    try:
        code = int(args._run(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, inside the handler below, not at interpreter exit
        return code
    except KeyboardInterrupt as exc:  # a command may say what to do next (klane train: the --resume command)
        _say(f"klane {args.command}: {exc.args[0] if exc.args else 'interrupted'}")
        return 130
    except BrokenPipeError:
        return _closed_pipe()
    except Exception as exc:
        message = input_error_message(exc)
        if message is None or os.environ.get("KLANE_TRACEBACK"):  # a bug, or asked to debug: the traceback
            raise
        _say(f"klane {args.command}: {message}")
        return 2


def _say(line: str) -> None:
    """One line on stderr in one write: ranks of a torchrun job share it, and print's separate newline let their
    lines run together."""
    sys.stderr.write(line + "\n")
    sys.stderr.flush()
