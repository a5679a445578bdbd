"""The ``dldrl`` command line.

Each subcommand lives in ``pipeline/cli/<name>.py`` and exposes
``add_parser(subparsers)`` (which registers its own sub-parser) and
``run(args) -> int`` (the exit status). Bad input exits with status 2 and one
``dldrl: error: <message>`` line on stderr, never a traceback: the message already
names the file, the instance and the field.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Callable, Sequence
from types import ModuleType

from models import allocator
from models.errors import InputError

COMMANDS = [
    "generate",
    "convert",
    "check",
    "solve",
    "plot",
    "curves",
    "pretrain",
    "its",
    "labels",
    "evaluate",
    "register",
    "bench",
    "demo",
    "ship",
]

RunFn = Callable[[argparse.Namespace], int]


def _command_modules() -> list[ModuleType]:
    """The command modules of :data:`COMMANDS`, in that order."""
    return [importlib.import_module(f"pipeline.cli.{name}") for name in COMMANDS]


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every available subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="dldrl",
        description="DL-DRL: deep reinforcement learning for multi-UAV task scheduling.",
    )
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)"
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module in _command_modules():
        before = set(subparsers.choices)
        module.add_parser(subparsers)
        # Bind run() to the sub-parser(s) the module just added, whatever it named them.
        for name in set(subparsers.choices) - before:
            subparsers.choices[name].set_defaults(_run=module.run)
    return parser


def _error(message: str) -> int:
    print(f"dldrl: error: {message}", file=sys.stderr)
    return 2


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status instead of exiting."""
    try:
        allocator.choice()
    except InputError as exc:
        return _error(str(exc))
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse exits 2 on bad usage, 0 for --help
        return exc.code if isinstance(exc.code, int) else 2
    level = [logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)]
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    run: RunFn = args._run
    try:
        return int(run(args))
    except InputError as exc:
        return _error(str(exc))
    except OSError as exc:  # a missing input, an --out under a regular file, a full disk
        return _error(f"{exc.filename}: {exc.strerror}" if exc.filename else str(exc))
    except KeyboardInterrupt:
        _error("interrupted")
        return 130  # the shell's convention for SIGINT


def console() -> None:
    """The ``dldrl`` command: under jemalloc where it is at hand (the process
    re-executes itself once, :mod:`models.allocator`), then :func:`main`."""
    allocator.reexec_with_jemalloc()
    raise SystemExit(main())


if __name__ == "__main__":
    console()
