"""The one registry of measurement kinds: every module of :mod:`pincal.kinds` with a ``KINDS`` tuple.

A kind is found by its name (:func:`kind`), by a file's header (:func:`detect`), or listed
(:func:`kinds`). The modules are imported when the registry is first asked (a command that reads
a pose set does not pay for the camera model), in the order of :data:`ORDER` first and then
alphabetically: a new kind is a new module, nothing else.
"""

from __future__ import annotations

import difflib
import importlib
import pkgutil
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path
from typing import Any

import pincal.kinds as package
from pincal.exceptions import DataError, UsageError
from pincal.io.text import read_header
from pincal.kinds.base import MeasurementKind
from pincal.kinds.validation import distinct_files

#: Kinds listed first (the pose set's two, then the others in the order people know them).
ORDER = ("pose", "points", "plane", "sphere", "pixels")


@lru_cache(maxsize=1)
def _registry() -> dict[str, MeasurementKind]:
    found: dict[str, MeasurementKind] = {}
    names = sorted(m.name for m in pkgutil.iter_modules(package.__path__) if not m.name.startswith("_"))
    names.sort(key=lambda n: ORDER.index(n) if n in ORDER else len(ORDER))
    for module_name in names:
        module = importlib.import_module(f"{package.__name__}.{module_name}")
        for k in getattr(module, "KINDS", ()):
            if k.name in found:
                raise RuntimeError(f"measurement kind {k.name!r} is defined twice ({module_name})")
            found[k.name] = k
    return found


def kinds() -> tuple[MeasurementKind, ...]:
    """Every kind, in the registry's order."""
    return tuple(_registry().values())


def names() -> tuple[str, ...]:
    """Every kind's name, in the registry's order."""
    return tuple(_registry())


def kind(name: str) -> MeasurementKind:
    """The kind ``name``.

    Raises:
        UsageError: An unknown kind (the known ones listed, the closest suggested).
    """
    registry = _registry()
    if name in registry:
        return registry[name]
    close = difflib.get_close_matches(str(name), registry, n=1)
    hint = f"; did you mean {close[0]}?" if close else ""
    raise UsageError(f"unknown measurement kind {name!r}: expected one of {', '.join(registry)}{hint}")


def detect(header: Sequence[str]) -> MeasurementKind | None:
    """The kind of a CSV header, or None."""
    cols = [c.strip() for c in header]
    for k in _registry().values():
        if k.detect(cols):
            return k
    return None


def read_measurement(path: str | Path, joint_names: Sequence[str] | None = None, minimum: bool = True) -> Any:
    """A file of any kind, told apart by its header (a pose set, markers, plane contacts, ...).

    Args:
        path: The CSV.
        joint_names: The joints wanted, in this order (default: the file's).
        minimum: Require enough observations of each object to identify it (off for verification).

    Raises:
        DataError: A header that is no kind's (the expected shapes are listed).
    """
    header = read_header(path, "measurement file", "a header 'pose,...' or 'config,<joints>,<kind columns>'")
    found = detect(header)
    if found is None:
        shapes = "; ".join(f"{k.name}: {shape(k)}" for k in kinds())
        shown = ",".join(c.strip() for c in header)
        if len(shown) > 200:
            shown = shown[:200] + " ..."
        raise DataError(f"header {shown} is no measurement kind's ({shapes})", str(path))
    return found.read(path, joint_names, minimum)


def read_measurements(
    files: Sequence[str | Path], verify: Sequence[str | Path] = (), joint_names: Sequence[str] | None = None
) -> tuple[list[Any], list[Any]]:
    """The identification and verification files of a calibration, each checked as every reader checks.

    Each file is read by :func:`read_measurement` (its kind's reader, with the checks of
    :mod:`pincal.kinds.validation`); first, no file may be given twice (the same path, a link to
    it, a byte-identical copy), among the identification files or between them and the
    verification files.

    Args:
        files: The identification files.
        verify: The verification files (no minimum of observations per object).
        joint_names: The joints wanted, in this order (default: each file's).

    Raises:
        UsageError: A file given twice (both named, with their roles).
        DataError: What a reader refuses (file, row and column named).
    """

    def role(what: str, k: int, n: int) -> str:
        return f"{what} file" if n == 1 else f"{what} file {k + 1}"

    distinct_files(
        [(role("identification", k, len(files)), f) for k, f in enumerate(files)]
        + [(role("verification", k, len(verify)), f) for k, f in enumerate(verify)]
    )
    return (
        [read_measurement(f, joint_names) for f in files],
        [read_measurement(v, joint_names, minimum=False) for v in verify],
    )


def shape(k: MeasurementKind) -> str:
    """The header a kind's files have, for people."""
    ids = getattr(k, "id_columns", None)
    if ids is None:
        return "pose,<joints>," + ("x,y,z,qx,qy,qz,qw" if k.tool == 6 else "x,y,z")
    return "config,<joints>," + ",".join((*ids, *getattr(k, "value_columns", ())))
