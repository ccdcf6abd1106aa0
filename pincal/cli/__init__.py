"""The ``pincal`` command line: argument parsing, then one library call per command.

Errors are one line on stderr; ``--debug`` shows the traceback. Exit statuses (every
command, :data:`EXIT_STATUSES`): 0 success; 1 bad data; 2 usage error; 3 only with
``calibrate --check``: the calibration did not converge or is worse than nominal on the
verification poses; 130 interrupted; 143 terminated.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import sys
import threading
import traceback
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from pincal.cli import bag, calibrate, compensate, demo, design, measure, view
from pincal.cli.common import Parser, VersionAction, add_common, formatter
from pincal.exceptions import PincalError, UsageError

#: Exit statuses of every command (DESIGN's contract), shown by ``pincal --help``.
EXIT_STATUSES = """exit statuses (every command):
  0    success
  1    bad data: a file, row, column or parameter is named with what would be valid; or an
       output could not be written (full disk, closed pipe), and none was
  2    usage error: a flag, value or path on the command line
  3    only with 'calibrate --check': the solver did not converge, or the calibrated model
       is worse than the nominal one on the verification poses
  130  interrupted (Ctrl-C): no output was written (a Ctrl-C during the final writing
       lets it finish: then 0, "interrupted after writing every output")
  143  terminated (SIGTERM); likewise

units: SI in every file (m, rad, s), quaternions scalar-last (qx, qy, qz, qw); tables and
reports show mm and mrad."""

COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "calibrate": calibrate.run,
    "demo": demo.run,
    "simulate": measure.run_simulate,
    "prepare": measure.run_prepare,
    "base-frame": measure.run_base_frame,
    "view": view.run,
    "compensate": compensate.run,
    "import-mocap": measure.run_import_mocap,
    "import-bag": bag.run,
    "design": design.run,
}


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every command (light: no kinematics or scipy import)."""
    parser = Parser(
        prog="pincal",
        description="Pinocchio-based kinematic calibration.",
        formatter_class=formatter,
        epilog=EXIT_STATUSES,
    )
    parser.add_argument("--version", action=VersionAction)
    add_common(parser, top=True)
    sub = parser.add_subparsers(dest="command", parser_class=Parser, metavar="COMMAND")
    demo.add_parser(sub)
    calibrate.add_parser(sub)
    view.add_parser(sub)
    compensate.add_parser(sub)
    measure.add_parsers(sub)
    bag.add_parser(sub)
    design.add_parser(sub)
    return parser


class _Formatter(logging.Formatter):
    """Progress as it is; warnings and errors with their level."""

    def format(self, record: logging.LogRecord) -> str:
        text = super().format(record)
        return f"{record.levelname.lower()}: {text}" if record.levelno >= logging.WARNING else text


class _OncePerCommand(logging.Filter):
    """Each distinct message once per command, and only at the command's level or above.

    ``--quiet`` shows errors only; a record logged with ``extra={"always": True}`` (the verdict
    that the calibration did not help) is shown at any level.
    """

    def __init__(self, level: int):
        super().__init__()
        self.level = level
        self.seen: set[tuple[int, str]] = set()

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno < self.level and not getattr(record, "always", False):
            return False
        key = (record.levelno, record.getMessage())
        if key in self.seen:
            return False
        self.seen.add(key)
        return True


class _Handler(logging.StreamHandler):
    """Lines on stderr; above the progress bars while any shows (tqdm.write), so that none is cut."""

    def emit(self, record: logging.LogRecord) -> None:
        from pincal.io.progress import enabled

        if not enabled():
            super().emit(record)
            return
        try:
            from tqdm import tqdm

            tqdm.write(self.format(record), file=self.stream)
        except Exception:  # (as logging's own handlers do)
            self.handleError(record)


@contextlib.contextmanager
def _logging_to_stderr(args: argparse.Namespace) -> Iterator[None]:
    """Print the ``pincal`` logger's records on stderr for one command, then restore it."""
    level = logging.ERROR if args.quiet else logging.DEBUG if args.verbose else logging.INFO
    handler = _Handler(sys.stderr)
    handler.setFormatter(_Formatter("%(message)s"))
    handler.addFilter(_OncePerCommand(level))
    logger = logging.getLogger("pincal")
    saved = (logger.level, logger.propagate)
    logger.addHandler(handler)
    logger.setLevel(logging.DEBUG)
    logger.propagate = False
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.setLevel(saved[0])
        logger.propagate = saved[1]


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that staged outputs are discarded on the way out."""


def _terminated(*_: object) -> None:
    raise Terminated


@contextlib.contextmanager
def _signals() -> Iterator[None]:
    """Ctrl-C and SIGTERM raise inside the command (outputs are discarded), then are restored."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.default_int_handler), signal.signal(signal.SIGTERM, _terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous[0])
        signal.signal(signal.SIGTERM, previous[1])


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``pincal`` command (exit statuses in ``pincal --help``)."""
    from pincal.io.transaction import landed

    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    before = landed()
    try:
        with _signals(), _stdout_may_close():
            return _run(argv)
    except KeyboardInterrupt as exc:
        what = "terminated" if isinstance(exc, Terminated) else "interrupted"
        if landed() > before:
            # the signal came during the commit (held until it was done) or after it: every
            # output is complete, and the status says so
            print(f"pincal: {what} after writing every output (they are complete)", file=sys.stderr)
            return 0
        print(f"pincal: {what}", file=sys.stderr)
        return 143 if isinstance(exc, Terminated) else 130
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
    except OSError as exc:  # printing the tables onto a full disk or a closed pipe, an unreadable file
        if debug:
            traceback.print_exc()
        _quiet_stdout()
        where = f" {exc.filename}" if exc.filename else ""
        print(f"pincal: error:{where} {exc.strerror or exc}", file=sys.stderr)
        return 1
    except MemoryError:
        if debug:
            traceback.print_exc()
        # the estimates (pincal.io.budget) refuse what the free memory cannot hold; what they miss
        # (memory taken by another program meanwhile) still ends here, not as an internal error
        print(
            "pincal: error: out of memory: this machine could not hold what was asked; ask for less (the size "
            "options: --candidates, --samples, --poses, --verify, or smaller files); no output was written",
            file=sys.stderr,
        )
        return 1
    except Exception as exc:
        if debug:
            traceback.print_exc()
        print(
            f"pincal: internal error: {type(exc).__name__}: {exc} (rerun with --debug for the traceback)",
            file=sys.stderr,
        )
        return 1


class _ReaderMayLeave:
    """Standard output for people's text: a reader that leaves (``pincal ... | head``) ends the text only.

    The first write the closed pipe refuses points the descriptor at /dev/null and the command
    goes on: the outputs it writes to files still land (``--json r.json | head`` keeps r.json).
    An output written *to* standard output (``--json -``) goes through ``buffer`` and still fails
    as an error: its reader wanted all of it.
    """

    def __init__(self, stream: Any):
        self._stream = stream

    def write(self, text: str) -> int:
        try:
            return int(self._stream.write(text))
        except BrokenPipeError:
            self._leave()
            return len(text)

    def flush(self) -> None:
        try:
            self._stream.flush()
        except BrokenPipeError:
            self._leave()

    def _leave(self) -> None:
        _to_devnull(self._stream)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


@contextlib.contextmanager
def _stdout_may_close() -> Iterator[None]:
    """:class:`_ReaderMayLeave` around ``sys.stdout`` for one command."""
    saved = sys.stdout
    sys.stdout = _ReaderMayLeave(saved)
    try:
        yield
    finally:
        sys.stdout = saved


def _quiet_stdout() -> None:
    # after a failed write to standard output, the interpreter's own flush at exit would fail
    # again (a second message): point the descriptor at /dev/null
    try:
        sys.stdout.flush()
    except OSError:
        pass
    _to_devnull(sys.stdout)


def _to_devnull(stream: Any) -> None:
    """Point ``stream``'s descriptor at /dev/null (what is still written there goes nowhere)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, stream.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass


def _run(argv: list[str]) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    from pincal.geometry.linalg import one_blas_thread
    from pincal.io.progress import showing

    # pincal's matrices are tall and narrow or small: a threaded BLAS only adds its overhead
    # (default threads 1.3-1.5x slower than one at 60 to 60,000 poses, docs/benchmarks.md)
    bars = not args.quiet and (args.progress or sys.stderr.isatty())
    with _logging_to_stderr(args), one_blas_thread(), showing(bars):
        return COMMANDS[args.command](args)
