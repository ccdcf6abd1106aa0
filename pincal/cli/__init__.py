"""The ``pincal`` command line: argument parsing, then one library call per command.

Errors are one line on stderr: exit code 2 for usage errors, 1 for data errors, 130 when
interrupted; ``--debug`` shows the traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import sys
import traceback
from collections.abc import Callable, Iterator, Sequence

from pincal.cli import calibrate, demo, design, measure, view
from pincal.cli.common import Parser, add_common, formatter
from pincal.exceptions import PincalError, UsageError

COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "calibrate": calibrate.run,
    "demo": demo.run,
    "simulate": measure.run_simulate,
    "prepare": measure.run_prepare,
    "base-frame": measure.run_base_frame,
    "view": view.run,
    "import-mocap": measure.run_import_mocap,
    "design": design.run,
}


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every command."""
    parser = Parser(prog="pincal", description="Pinocchio-based kinematic calibration.", formatter_class=formatter)
    add_common(parser)
    sub = parser.add_subparsers(dest="command", parser_class=Parser, metavar="COMMAND")
    demo.add_parser(sub)
    calibrate.add_parser(sub)
    view.add_parser(sub)
    measure.add_parsers(sub)
    design.add_parser(sub)
    return parser


class _Formatter(logging.Formatter):
    """Progress as it is; warnings and errors with their level."""

    def format(self, record: logging.LogRecord) -> str:
        text = super().format(record)
        return f"{record.levelname.lower()}: {text}" if record.levelno >= logging.WARNING else text


@contextlib.contextmanager
def _logging_to_stderr(args: argparse.Namespace) -> Iterator[None]:
    """Print the ``pincal`` logger's records on stderr for one command, then restore it."""
    level = logging.WARNING if args.quiet else logging.DEBUG if args.verbose else logging.INFO
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_Formatter("%(message)s"))
    logger = logging.getLogger("pincal")
    saved = (logger.level, logger.propagate)
    logger.addHandler(handler)
    logger.setLevel(level)
    logger.propagate = False
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.setLevel(saved[0])
        logger.propagate = saved[1]


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``pincal`` command."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return 2
        with _logging_to_stderr(args):
            return COMMANDS[args.command](args)
    except UsageError as exc:
        if debug:
            traceback.print_exc()
        print(f"pincal: error: {exc}", file=sys.stderr)
        return 2
    except PincalError as exc:
        if debug:
            traceback.print_exc()
        print(f"pincal: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("pincal: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 -- a bug, still one line unless --debug
        if debug:
            traceback.print_exc()
        print(
            f"pincal: internal error: {type(exc).__name__}: {exc} (rerun with --debug for the traceback)",
            file=sys.stderr,
        )
        return 1
