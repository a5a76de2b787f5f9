"""The `canest` command: one argparse parser, a subcommand per job.

Each subcommand lives in `canest.commands.<name>` and exposes `register(subparsers) -> None`,
which adds its parser and sets `func(args) -> int` as a default. To add one, write the module
and add its name to `COMMANDS`.

Exit codes: 0 success; 1 a failure the command reports itself; 2 a usage error (bad option,
unknown scenario or estimator, invalid configuration: any `CanestError` or `ValueError`);
130 interrupted (Ctrl-C).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Sequence

from canest import __version__
from canest.errors import CanestError

COMMANDS: list[str] = [
    "demo",
    "run",
    "emulate",
    "simulate",
    "replay",
    "check",
    "monitor",
    "fleet",
]
"""Subcommand modules under `canest.commands`, in the order `canest --help` lists them."""

log = logging.getLogger("canest")


def build_parser(command: str | None = "") -> argparse.ArgumentParser:
    """The `canest` parser. `command` "" (the default): every subcommand in full; a name: that
    one in full, the others by their one-line help only; None: all by their help only (what
    `canest --help` shows, without importing what the commands' options need)."""
    parser = argparse.ArgumentParser(
        prog="canest",
        description="Estimate a vehicle's lateral velocity, yaw rate and tire cornering "
        "stiffness from yaw rate, lateral acceleration, speed and steering angle.",
        epilog="Run 'canest COMMAND --help' for the options of a command.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument(
        "-v",
        "--verbose",
        action="count",
        default=0,
        help="log more to stderr (-v info, -vv debug); give it before COMMAND",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        module = importlib.import_module(f"canest.commands.{name}")
        if command == "" or command == name:
            module.register(sub)
        else:
            sub.add_parser(name, help=module.HELP)
    return parser


def _setup_logging(verbose: int) -> None:
    level = logging.WARNING if verbose <= 0 else logging.INFO if verbose == 1 else logging.DEBUG
    logging.basicConfig(
        level=level, stream=sys.stderr, format="%(name)s: %(levelname)s: %(message)s"
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Run the `canest` command with `argv` (default: sys.argv[1:]); return the exit code."""
    args_in = sys.argv[1:] if argv is None else list(argv)
    first = next((a for a in args_in if not a.startswith("-")), None)
    parser = build_parser(first if first in COMMANDS else None)
    try:
        args = parser.parse_args(args_in)
    except SystemExit as exit_:  # --help, --version, usage errors (argparse prints them)
        code = exit_.code
        return code if isinstance(code, int) else (0 if code is None else 2)
    _setup_logging(args.verbose)
    try:
        return int(args.func(args))
    except (CanestError, ValueError) as err:
        log.debug("error details", exc_info=True)
        print(f"canest: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # quietly: a progress bar ends its own line on the way out
        return 130
    except BrokenPipeError:
        # The reader of stdout went away (`canest ... | head`): no traceback at exit either.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1
