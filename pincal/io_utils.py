"""File helpers: atomic writes, so that no output is ever left half-written."""

from __future__ import annotations

import contextlib
import csv
import math
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO

from pincal.exceptions import DataError, UsageError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: str = "w", inputs: tuple[Path, ...] = ()) -> Iterator[IO]:
    """Open a temporary file beside ``path`` and move it onto ``path`` only on success.

    Args:
        path: Destination.
        mode: ``"w"`` (text) or ``"wb"``.
        inputs: Files that must not be overwritten (raises :class:`UsageError` if ``path`` is one).
    """
    path = Path(path)
    for src in inputs:
        if src.exists() and path.exists() and os.path.samefile(src, path):
            raise UsageError(f"refusing to overwrite the input file {src} with an output")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    # mkstemp creates 0600; an output file gets the usual permissions (0666 less the umask)
    os.chmod(tmp, 0o666 & ~_umask())
    try:
        with os.fdopen(fd, mode) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_text(path: str | Path, text: str, inputs: tuple[Path, ...] = ()) -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic_write(path, "w", inputs) as fh:
        fh.write(text)


def write_bytes(path: str | Path, data: bytes, inputs: tuple[Path, ...] = ()) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_write(path, "wb", inputs) as fh:
        fh.write(data)


def read_csv_rows(path: str | Path, what: str, expected: str) -> list[list[str]]:
    """Non-blank rows of a CSV file (header first).

    Args:
        path: The file.
        what: What it is, for messages ("pose set", "tracker file", ...).
        expected: What its header should look like, for the empty-file message.

    Raises:
        DataError: Missing or empty file.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{what} not found", str(path))
    with path.open(newline="") as fh:
        rows = [r for r in csv.reader(fh) if r and any(c.strip() for c in r)]
    if not rows:
        raise DataError(f"empty file: expected {expected}", str(path))
    return rows


def parse_number(text: str, row: int, column: str, source: str | None) -> float:
    """A finite number from a CSV field; DataError naming the file, row and column otherwise."""
    text = text.strip()
    try:
        v = float(text)
    except ValueError:
        raise DataError(f"row {row}, column {column}: {text!r} is not a number", source) from None
    if not math.isfinite(v):
        raise DataError(f"row {row}, column {column}: value {text} is not finite", source)
    return v
