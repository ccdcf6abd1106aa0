"""Encoder logs (the DAQ stream): ``time_s,<independent joints>`` with raw integer counts."""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pincal.exceptions import DataError
from pincal.io.text import CsvWriter, freeze_field, parse_number, read_csv_rows
from pincal.io.transaction import write_file
from pincal.measurement.config import EncoderConfig

#: Largest count magnitude that a float64 (and the angle conversion) represents exactly.
MAX_COUNT = 2**53


@dataclass(frozen=True, eq=False)
class EncoderLog:
    """Raw encoder counts on the DAQ clock.

    Attributes:
        joints: Joint names (columns after ``time_s``).
        time: DAQ time [s], strictly increasing, shape ``(n,)``.
        counts: Raw counts, shape ``(n, n_joints)``.
        source: File it was read from.
    """

    joints: tuple[str, ...]
    time: np.ndarray
    counts: np.ndarray
    source: str | None = None

    def __post_init__(self) -> None:
        for name in ("time", "counts"):
            freeze_field(self, name)

    def angles(self, encoders: dict[str, EncoderConfig]) -> np.ndarray:
        """Joint angles [rad] after joint-level calibration (eqs. (8)-(11)), shape ``(n, nj)``."""
        missing = [j for j in self.joints if j not in encoders]
        if missing:
            raise DataError(
                f"no encoder configuration for joints {', '.join(missing)}; configured: {', '.join(encoders)}",
                self.source,
            )
        return np.stack([encoders[j].to_radians(self.counts[:, k]) for k, j in enumerate(self.joints)], 1)


def read_encoder_csv(path: str | Path, joints: Sequence[str] | None = None) -> EncoderLog:
    """Read an encoder log.

    Args:
        path: CSV file ``time_s,<joints>``.
        joints: Expected joint columns (any order); the result follows this order.

    Raises:
        DataError: Missing or empty file, wrong columns, non-integer or NaN counts, unsorted or
            duplicated timestamps (file, row and column named).
    """
    src = str(path)
    rows = read_csv_rows(path, "encoder log", "a header 'time_s,<joints>'")
    header = [c.strip() for c in rows[0][1]]
    if header[0] != "time_s":
        raise DataError(f"first column must be 'time_s', got {header[0]!r}", src)
    cols = header[1:]
    if joints is not None:
        if sorted(cols) != sorted(joints):
            raise DataError(
                f"joint columns {', '.join(cols) or '(none)'} do not match the expected {', '.join(joints)}", src
            )
        order = [cols.index(j) for j in joints]
        cols = list(joints)
    else:
        order = list(range(len(cols)))
    if len(rows) < 2:
        raise DataError("no samples: the file has a header only", src)
    n = len(rows) - 1
    time = np.empty(n)
    counts = np.empty((n, len(cols)), dtype=np.int64)
    lines = [line for line, _ in rows[1:]]
    for i, (line, row) in enumerate(rows[1:]):
        if len(row) != len(header):
            raise DataError(f"row {line} has {len(row)} fields, the header has {len(header)}", src)
        time[i] = parse_number(row[0], line, "time_s", src)
        for k, c in enumerate(order):
            text = row[1 + c].strip()
            try:
                v = float(text)
            except ValueError:
                raise DataError(f"row {line}, column {cols[k]}: {text!r} is not a count", src) from None
            if not math.isfinite(v) or v != int(v):
                raise DataError(f"row {line}, column {cols[k]}: {text} is not an integer count", src)
            if abs(v) > MAX_COUNT:
                raise DataError(
                    f"row {line}, column {cols[k]}: count {text} overflows (more than 2^53 in magnitude)", src
                )
            counts[i, k] = int(v)
    dt = np.diff(time)
    if np.any(dt <= 0):
        i = int(np.flatnonzero(dt <= 0)[0])
        kind = "duplicated" if dt[i] == 0 else "unsorted"
        raise DataError(f"row {lines[i + 1]}, column time_s: {kind} timestamp ({time[i + 1]} after {time[i]})", src)
    return EncoderLog(tuple(cols), time, counts, src)


def write_encoder_csv(path: str | Path, log: EncoderLog) -> None:
    """Write an encoder log atomically."""
    fh = io.StringIO()
    w = CsvWriter(fh)
    w.writerow(["time_s", *log.joints])
    for t, c in zip(log.time, log.counts, strict=True):
        w.writerow([f"{t:.4f}", *(str(int(v)) for v in c)])
    write_file(path, fh.getvalue())
