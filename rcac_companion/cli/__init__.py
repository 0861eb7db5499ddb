"""The ``rcac-companion`` command: one module per command over the library.

Each command module (``learn``, ``validate``, ``tune``, ``params``, ``fly``, ``sim_vehicle``,
``replay``, ``report``, ``identify``) defines ``add_parser(sub)``, its arguments next to the
code that runs them, and ``common`` holds what they share. The convention: errors the user
can act on are raised as :class:`~rcac_companion.errors.RcacError` and printed by
:func:`main` as one line, ``rcac-companion: error: ...``, with exit status 1 (2 for bad usage,
130 for Ctrl-C); no traceback.

Only the standard library is imported to build the parser, so ``--help`` is quick; numpy,
scipy, matplotlib, MAVSDK and Rerun load inside the command that needs them. The CLI may
import every stage; no stage imports the CLI.
"""

from __future__ import annotations

import argparse
import sys

from rcac_companion import __version__
from rcac_companion.cli import (
    fly,
    identify,
    learn,
    params,
    replay,
    report,
    sim_vehicle,
    tune,
    validate,
)
from rcac_companion.cli.common import EXIT_FAILURE, Parser
from rcac_companion.errors import RcacError

COMMANDS = (learn, validate, tune, params, fly, sim_vehicle, replay, report, identify)


def build_parser() -> argparse.ArgumentParser:
    """The whole command line: every command's ``add_parser``, in the order of ``--help``."""
    parser = Parser(
        prog="rcac-companion",
        description="Learn multirotor P-PI gains with CT-RCAC and carry them to PX4.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for command in COMMANDS:
        command.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``rcac-companion``; returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # usage errors, --help, --version
        return int(exc.code or 0)
    try:
        return args.func(args)
    except RcacError as exc:
        print(f"rcac-companion: error: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    except BrokenPipeError:  # e.g. piped into head
        return EXIT_FAILURE
    except OSError as exc:  # an output path that cannot be written, a disk that is full
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        print(f"rcac-companion: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_FAILURE
    except MemoryError:
        print("rcac-companion: error: out of memory (a shorter run or fewer seeds will fit)",
              file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        print("rcac-companion: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
