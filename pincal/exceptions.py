"""Exceptions raised by pincal.

Every error a user can cause is a :class:`PincalError`. Subclasses carry the offending data
and say what would have been valid, so that the command line can print them as one line.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable, Sequence


def did_you_mean(name: str, names: Iterable[str]) -> str:
    """``; did you mean X?`` (or ``X or Y``) for the names closest to ``name`` (difflib), else ''."""
    close = difflib.get_close_matches(str(name), list(names), n=3, cutoff=0.6)
    return f"; did you mean {' or '.join(close)}?" if close else ""


def _names(names: Iterable[str], most: int = 40) -> str:
    names = list(names)
    shown = ", ".join(names[:most])
    if len(names) > most:
        shown += f", ... ({len(names) - most} more)"
    return shown


class PincalError(Exception):
    """Base class of every pincal error."""


class UsageError(PincalError):
    """The caller asked for something pincal cannot do (command-line exit code 2)."""


class RobotFileError(PincalError):
    """A robot description is missing or cannot be read.

    Attributes:
        path: The file that failed.
        reason: Why it failed.
    """

    def __init__(self, path: str, reason: str):
        self.path = path
        self.reason = reason
        super().__init__(f"{path}: {reason}")


class UnknownRobotError(UsageError):
    """A robot name that is neither a known robot nor an existing URDF file."""

    def __init__(self, name: str, known: Sequence[str]):
        self.name = name
        self.known = tuple(known)
        super().__init__(f"unknown robot {name!r}: expected one of {_names(known)} or the path of a .urdf file")


class FrameNotFound(PincalError):
    """A frame name that the model does not have.

    Attributes:
        name: The requested frame.
        frames: The frames of the model.
    """

    def __init__(self, name: str, frames: Sequence[str]):
        self.name = name
        self.frames = tuple(frames)
        super().__init__(
            f"frame {name!r} does not exist{did_you_mean(name, self.frames)} (choose one with --frame); the "
            f"model's {len(self.frames)} frames are: {_names(self.frames)}"
        )


class JointNotFound(PincalError):
    """A joint name that the model does not have.

    Attributes:
        name: The requested joint.
        joints: The joints of the model.
    """

    def __init__(self, name: str, joints: Sequence[str]):
        self.name = name
        self.joints = tuple(joints)
        super().__init__(
            f"joint {name!r} does not exist{did_you_mean(name, self.joints)}; the model's joints are: {_names(joints)}"
        )


class ConfigurationError(PincalError):
    """A joint configuration of the wrong shape or with non-finite values."""


class ParameterError(PincalError):
    """A calibration parameter set that is inconsistent (unknown name, bad bounds, ...)."""


class OutputError(PincalError):
    """An output could not be written (disk full, closed pipe, ...): nothing staged has landed."""


class DataError(PincalError):
    """Input data (a pose set, a log, a tracker export) that cannot be used.

    Attributes:
        path: The file concerned, when there is one.
    """

    def __init__(self, message: str, path: str | None = None):
        self.path = path
        super().__init__(f"{path}: {message}" if path else message)


class IdentifiabilityError(PincalError):
    """The free parameters cannot be identified from the data and ``strict`` was asked for."""
