"""What every measurement reader refuses, in one place: the pose set's rules for every kind.

The pose-set reader (:mod:`pincal.kinds.pose_set`), the table reader of every other kind
(:mod:`pincal.kinds.observations`) and the registry's :func:`pincal.kinds.registry.read_measurements`
call these checks, so that no kind accepts what another refuses:

* numbers that are no measurement (beyond :data:`MAX_JOINT` or :data:`MAX_POSITION_M`) and
  positions that look like millimetres (:func:`check_numbers`);
* repeated rows: the same row twice, one object seen twice in one configuration, or a row copied
  under another label (:func:`repeats`, :func:`check_table_repeats`);
* one file given twice, by the same path, through a link or as a byte-identical copy
  (:func:`distinct_files`).

Joint readings outside the URDF's limits (degrees for radians) need the robot: the pipeline checks
every kind's with :func:`pincal.model.configurations.check_limits`.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pincal.exceptions import DataError, UsageError

#: Positions and joint values beyond these are not measurements but broken data [m, rad].
MAX_POSITION_M = 1e6
MAX_JOINT = 1e6
#: A median distance from the measurement frame beyond this means millimetres, not metres [m].
MM_SUSPECT_M = 50.0


def check_numbers(
    q: np.ndarray,
    joint_names: Sequence[str],
    q_lines: Sequence[int] | np.ndarray,
    positions: np.ndarray | None,
    position_names: Sequence[str],
    p_lines: Sequence[int] | np.ndarray,
    source: str | None,
) -> None:
    """Refuse absurd joint and position values, and positions that look like millimetres.

    Args:
        q: Joint readings, shape ``(n, len(joint_names))`` [rad or m].
        joint_names: Their columns.
        q_lines: The file line of each row of ``q``.
        positions: Positions, shape ``(m, len(position_names))`` [m], or None (a kind without).
        position_names: Their columns (``x, y, z``; ``length``).
        p_lines: The file line of each row of ``positions``.
        source: The file, for messages.

    Raises:
        DataError: The first absurd value (row and column named), or a median distance beyond
            :data:`MM_SUSPECT_M`.
    """
    checks = [(np.asarray(q, dtype=float), list(joint_names), q_lines, MAX_JOINT, "rad or m", "a joint reading")]
    if positions is not None:
        p = np.asarray(positions, dtype=float)
        checks.append((p, list(position_names), p_lines, MAX_POSITION_M, "m", "a position"))
    for values, names, lines, limit, unit, what in checks:
        bad = np.argwhere(np.abs(values) > limit)
        if bad.size:
            r, c = (int(x) for x in bad[0])
            raise DataError(
                f"row {lines[r]}, column {names[c]}: {values[r, c]:g} is beyond {limit:g} {unit}, not {what}; "
                "measurements are in metres and radians",
                source,
            )
    if positions is None or not len(positions):
        return
    columns = tuple(position_names)
    what = "positions" if columns == ("x", "y", "z") else f"{', '.join(columns)} values"
    distance = float(np.median(np.linalg.norm(np.asarray(positions, dtype=float), axis=1)))
    if distance > MM_SUSPECT_M:
        raise DataError(
            f"the {what} look like millimetres: the median is {distance:.1f} m from the measurement frame (more "
            f"than {MM_SUSPECT_M:g} m); measurements are in metres and radians",
            source,
        )


def repeats(*columns: np.ndarray) -> np.ndarray:
    """For each row of the columns stacked side by side, the index of its first equal row (itself if none).

    Linear in the rows (``np.unique`` on the rows' bytes): 100,000 poses in milliseconds.
    """
    parts = [np.asarray(c, dtype=float) for c in columns]
    n = len(parts[0])
    if not n:
        return np.zeros(0, dtype=int)
    X = np.ascontiguousarray(np.hstack([a[:, None] if a.ndim == 1 else a.reshape(n, -1) for a in parts]))
    rows = X.view(np.dtype((np.void, X.dtype.itemsize * X.shape[1]))).ravel()
    _, first, inverse = np.unique(rows, return_index=True, return_inverse=True)
    return np.asarray(first[inverse.ravel()], dtype=int)


def check_table_repeats(
    labels: Sequence[str],
    q: np.ndarray,
    config: np.ndarray,
    id_columns: Sequence[str],
    ids: Sequence[Sequence[str]],
    values: np.ndarray,
    lines: Sequence[int],
    source: str | None,
) -> None:
    """One observation per configuration and object, and no row copied under another label.

    A pose set has one pose per label and refuses the same joints and measurement under two labels
    (:func:`pincal.kinds.pose_set.find_duplicates`); a table kind likewise: a marker, a plane
    contact, a camera's view of a target point is seen once per configuration.

    Raises:
        DataError: The first repeated row, naming the row it repeats.
    """
    n = len(config)
    if not n:
        return
    codes = [np.unique(np.asarray(col, dtype=object).astype(str), return_inverse=True)[1].ravel() for col in ids]
    config = np.asarray(config, dtype=int)
    objects = ", ".join(id_columns)
    same_key = repeats(config, *codes)
    for i in map(int, np.flatnonzero(same_key != np.arange(n))):
        j = int(same_key[i])
        seen = ", ".join(f"{c} {col[i]}" for c, col in zip(id_columns, ids, strict=True))
        if np.array_equal(values[i], values[j]):
            what = "(the same configuration, ids and values): an observation counts once"
        else:
            what = (
                f"with other values (configuration {labels[config[i]]}, {seen}): one observation per configuration "
                f"and {objects}; give a configuration measured again its own label"
            )
        raise DataError(f"row {lines[i]} repeats row {lines[j]} {what}", source)
    copied = repeats(np.asarray(q)[config], *codes, values)
    for i in map(int, np.flatnonzero(copied != np.arange(n))):
        j = int(copied[i])
        raise DataError(
            f"row {lines[i]} repeats row {lines[j]} under another configuration label ({labels[config[i]]} and "
            f"{labels[config[j]]}: the same joints, ids and values): an observation counts once",
            source,
        )


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return a.resolve() == b.resolve()


def _digest(path: Path) -> str | None:
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        return None  # (the reader says what is wrong with it)


def distinct_files(files: Sequence[tuple[str, str | Path]]) -> None:
    """Refuse a measurement file given twice: the same path, a link to it, or a byte-identical copy.

    Data counted twice make a calibration look twice as certain as it is.

    Args:
        files: ``(role, path)`` of each file (``identification file 2``, ``verification file``).

    Raises:
        UsageError: Two files that are one (both spellings and roles named), or whose bytes are
            equal (both named).
    """
    paths = [(role, Path(p)) for role, p in files]
    for k, (role, path) in enumerate(paths):
        for other_role, other in paths[:k]:
            if str(path) == str(other) or _same_file(path, other):
                shown = f"{other} is" if str(path) == str(other) else f"{other} and {path} are one file,"
                raise UsageError(
                    f"{shown} given twice, as the {other_role} and the {role}: each measurement file counts once "
                    "(identification and verification files must differ)"
                )
    sizes: dict[int, list[tuple[str, Path]]] = {}
    for role, path in paths:
        try:
            sizes.setdefault(path.stat().st_size, []).append((role, path))
        except OSError:
            continue
    for group in sizes.values():
        seen: dict[str, tuple[str, Path]] = {}
        for role, path in group if len(group) > 1 else ():
            digest = _digest(path)
            if digest is None:
                continue
            if digest in seen:
                other_role, other = seen[digest]
                raise UsageError(
                    f"{path} ({role}) has the same bytes as {other} ({other_role}): the same measurements would "
                    "count twice; give each file once"
                )
            seen[digest] = (role, path)
