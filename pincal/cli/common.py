"""Pieces shared by the commands: the parser class, common flags, checked argument types."""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from pincal.exceptions import UsageError

if TYPE_CHECKING:
    from pincal.model.robot import Robot

log = logging.getLogger("pincal")


@contextlib.contextmanager
def heartbeat(what: str) -> Iterator[None]:
    """A progress bar ``<what>: elapsed`` while the block runs (shown after 2 s, when progress is on)."""
    from pincal.io.progress import stage

    with stage(what):
        yield


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are :class:`UsageError` (one line, exit status 2)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        """Raise instead of printing the usage and exiting."""
        raise UsageError(f"{self.prog}: {message}")


class VersionAction(argparse.Action):
    """``--version``, looked up only when asked.

    The lookup reads the package metadata: ~30 ms that every other command would pay.
    """

    def __init__(self, option_strings: list[str], dest: str = argparse.SUPPRESS, **_: object):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, help="show the version and exit")

    def __call__(self, parser: argparse.ArgumentParser, *_: object) -> None:
        """Print ``pincal VERSION (Pinocchio VERSION)`` and exit 0."""
        from importlib.metadata import version

        import pincal

        # on stdout, as argparse's own
        print(f"pincal {pincal.__version__} (Pinocchio {version('pin')}, numpy {version('numpy')})")
        parser.exit()


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Descriptions and examples as written; every option's default stated.

    An option whose help does not say its default gets ``(default: VALUE)``, as argparse's
    ``ArgumentDefaultsHelpFormatter`` does, but only for a default that means something (not
    None, False or an empty list: those options are off unless given).
    """

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if "default" in text or default in (None, False, [], argparse.SUPPRESS) or not action.option_strings:
            return text
        return f"{text} (default: %(default)s)"


def formatter(prog: str) -> argparse.HelpFormatter:
    """Help layout: descriptions and examples as written, defaults stated (:class:`HelpFormatter`)."""
    return HelpFormatter(prog, max_help_position=32)


def add_common(p: argparse.ArgumentParser, top: bool = False) -> None:
    """``-q``, ``-v``, ``--progress`` and ``--debug``, on the ``pincal`` parser (``top``) and on each command's.

    A command's flags default to nothing (``argparse.SUPPRESS``): argparse lets a subparser's
    defaults overwrite what the main parser read, so ``pincal -q calibrate`` was not quiet.
    """
    default = False if top else argparse.SUPPRESS
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "-q",
        "--quiet",
        action="store_true",
        default=default,
        help="print only errors and the final summary (default: progress too)",
    )
    g.add_argument("-v", "--verbose", action="store_true", default=default, help="print every note and progress detail")
    p.add_argument(
        "--progress",
        action="store_true",
        default=default,
        help="progress bars on stderr even when it is not a terminal (default: only on a terminal)",
    )
    p.add_argument("--debug", action="store_true", default=default, help="show tracebacks on errors")


#: What ``--help`` says about xacro wherever a robot file is named.
XACRO_NOTE = (
    "a .xacro file is a program (xacro runs its Python expressions): pincal expands only a file named here, "
    "never one a result JSON names; $(env VAR) is refused and $(optenv VAR D) gives D"
)


def add_robot(p: argparse.ArgumentParser, default: str | None = "linkage") -> None:
    """``--robot``, ``--frame`` and ``--package-path``."""
    p.add_argument(
        "--robot",
        default=default,
        help=f"linkage{' (default)' if default == 'linkage' else ''}, ur5, panda, or the path of a .urdf or "
        f".urdf.xacro file; {XACRO_NOTE}",
    )
    add_frame(p)


def add_frame(p: argparse.ArgumentParser) -> None:
    """``--frame`` and ``--package-path`` (for commands whose robot comes from elsewhere too)."""
    p.add_argument(
        "--frame",
        default=None,
        help="measured frame (default: linkage ee, ur5 tool0, panda panda_hand; for a URDF file, the link "
        "of the last joint the data move, which the command names)",
    )
    add_package_path(p)


def add_package_path(p: argparse.ArgumentParser) -> None:
    """``--package-path DIR``: where ``package://`` meshes are looked for."""
    p.add_argument(
        "--package-path",
        type=Path,
        action="append",
        default=[],
        metavar="DIR",
        help="folder holding the ROS packages of package:// meshes (repeatable; searched before "
        "ROS_PACKAGE_PATH, AMENT_PREFIX_PATH and the URDF's own folders)",
    )


def load_cli_robot(args: argparse.Namespace, joints: Sequence[str] | None = None, spec: str | None = None) -> Robot:
    """The robot of ``--robot`` (or ``spec``), ``--frame`` and ``--package-path``.

    Without ``--frame``, a robot loaded from a file is measured at the link of the last of
    ``joints`` (default: all its joints) along the chain, and the command says which.
    """
    from pincal.calibration.pipeline import frame_for_data
    from pincal.model.robot import KNOWN_ROBOTS, load_robot

    spec = spec or args.robot or "linkage"
    robot = load_robot(spec, args.frame, getattr(args, "package_path", None) or None)
    if args.frame is None and str(spec) not in KNOWN_ROBOTS:
        robot = frame_for_data(robot, robot.joint_names if joints is None else joints)
    return robot


def add_result_robot(p: argparse.ArgumentParser) -> None:
    """``--robot`` of the commands that open a result JSON (view, compensate)."""
    p.add_argument(
        "--robot",
        default=None,
        metavar="ROBOT",
        help="the robot description to use instead of the URDF the result stores (it must expand to the same "
        "URDF), or for a result written before pincal stored it whose robot is a xacro file; "
        f"{XACRO_NOTE}",
    )


def _number(text: str, integer: bool) -> float:
    try:
        value = int(text) if integer else float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not {'a whole number' if integer else 'a number'}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def _whole(text: str) -> int:
    """A whole number, also written like ``1e5`` or ``100_000``."""
    try:
        return int(text)
    except ValueError:
        pass
    value = _number(text, False)
    if value != int(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number")
    return int(value)


def at_least(minimum: int, maximum: int | None = None, cost: str = ""):
    """An argparse type: a whole number >= ``minimum`` (and <= ``maximum``, ``cost`` saying what it takes there)."""

    def check(text: str) -> int:
        value = _whole(text)
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{value} is below the minimum {minimum}")
        if maximum is not None and value > maximum:
            at = f" ({cost} at the maximum)" if cost else ""
            raise argparse.ArgumentTypeError(f"{value:,} is above the maximum {maximum:,}{at}")
        return value

    check.__name__ = f"whole number >= {minimum}" + (f" and <= {maximum}" if maximum is not None else "")
    return check


def finite(text: str) -> float:
    """An argparse type: a finite number."""
    return _number(text, False)


def positive(text: str) -> float:
    """An argparse type: a finite number > 0."""
    value = _number(text, False)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text} must be > 0")
    return value
