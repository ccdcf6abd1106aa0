"""File helpers: the text layer (UTF-8, BOM, CRLF), CSV rows with line numbers, checked numbers.

pincal writes files only through :mod:`pincal.outputs` (one transaction per command,
:func:`pincal.outputs.write_file` for one file).
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np

from pincal.exceptions import DataError


def read_text(path: str | Path, what: str) -> str:
    """The text of a file: UTF-8, with or without a byte-order mark; any line endings.

    Every reader of pincal goes through here, so that a file in another encoding, or binary
    data, is one line naming the file instead of a bare ``UnicodeDecodeError``.

    Args:
        path: The file.
        what: What it is, for messages ("pose set", "tracker file", ...).

    Raises:
        DataError: Missing file, a folder, unreadable, not UTF-8 text.
    """
    path = Path(path)
    if not path.exists():
        raise DataError(f"{what} not found", str(path))
    if path.is_dir():
        raise DataError(f"{what} is a folder, not a file", str(path))
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise DataError(f"cannot read the {what} ({exc.strerror or exc})", str(path)) from None
    nul = data.find(b"\x00")
    if nul >= 0:
        raise DataError(f"binary data, not a text {what} (NUL byte at offset {nul})", str(path))
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise DataError(
            f"not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}); save the {what} as UTF-8",
            str(path),
        ) from None
    return text.replace("\r\n", "\n").replace("\r", "\n")


#: Longest CSV field accepted [characters]: longer is not a number or a name but a broken file.
MAX_FIELD = 10_000


class CsvWriter:
    r"""``csv.writer(fh, lineterminator="\n")`` that also quotes a field holding a carriage return.

    Python's writer quotes what holds the delimiter, the quote or the line terminator: with
    ``"\n"`` as the terminator it writes ``"a\rb"`` bare, which any reader splits into two rows.
    pincal's CSV files end their lines with ``"\n"`` (DESIGN); a label may hold a ``"\r"``
    (the API accepts any text): that row's fields are quoted by hand, as the csv module quotes.
    """

    def __init__(self, fh: IO[str]):
        self._fh = fh
        self._writer = csv.writer(fh, lineterminator="\n")

    def writerow(self, row: list | tuple) -> None:
        """One row (strings and numbers; None as empty, as the csv module writes them)."""
        if any(isinstance(c, str) and "\r" in c for c in row):
            self._fh.write(",".join(csv_cell(c) for c in row) + "\n")
        else:
            self._writer.writerow(row)


#: What makes a field quoted in pincal's CSV files: the csv module's characters, ``"\r"`` included.
_QUOTED = re.compile('[,"\r\n]')


def csv_cell(value: object) -> str:
    r"""``value`` as one field of a pincal CSV row: quoted (quotes doubled) when it holds ``,"\r\n``."""
    text = "" if value is None else str(value)
    if _QUOTED.search(text):
        return '"' + text.replace('"', '""') + '"'
    return text


def read_csv_rows(path: str | Path, what: str, expected: str) -> list[tuple[int, list[str]]]:
    """Non-blank rows of a CSV file (header first), each with its line number in the file.

    Args:
        path: The file.
        what: What it is, for messages ("pose set", "tracker file", ...).
        expected: What its header should look like, for the empty-file message.

    Raises:
        DataError: Missing, empty or non-text file, a malformed or oversized field.
    """
    src = str(path)
    text = read_text(path, what)
    reader = csv.reader(io.StringIO(text, newline=""))
    rows = []
    try:
        for row in reader:
            if row and any(c.strip() for c in row):
                if any(len(c) > MAX_FIELD for c in row):
                    raise DataError(f"row {reader.line_num}: a field longer than {MAX_FIELD} characters", src)
                rows.append((reader.line_num, row))
    except csv.Error as exc:
        raise DataError(f"row {reader.line_num}: malformed CSV ({exc})", src) from None
    if not rows:
        raise DataError(f"empty file: expected {expected}", src)
    return rows


@dataclass(frozen=True)
class NumericTable:
    """A CSV read in one vectorised pass (:func:`read_numeric_table`).

    Attributes:
        header: The header's fields (stripped).
        lines: Each row's line number in the file, shape ``(k,)``.
        text: Each row's first text fields (the labels), stripped.
        values: The other fields as numbers, shape ``(k, len(header) - text columns)``.
    """

    header: list[str]
    lines: np.ndarray
    text: list[list[str]]
    values: np.ndarray


def read_numeric_table(path: str | Path, what: str, text_columns: int = 1) -> NumericTable | None:
    """A CSV of text labels then finite numbers, read in one vectorised pass, or None.

    None whenever the fast pass cannot vouch for the file (quotes, ragged or over-long rows,
    blank, non-numeric or non-finite fields, no data rows): the caller then reads it cell by
    cell with :func:`read_csv_rows` and :func:`parse_number`, which name the first bad row and
    column. Numbers are parsed as Python's ``float`` parses them (correctly rounded), so both
    paths give the same bits.

    Raises:
        DataError: What :func:`read_text` refuses (missing, binary, not UTF-8).
    """
    text = read_text(path, what)
    if '"' in text:
        return None
    header: list[str] | None = None
    lines: list[int] = []
    fields: list[list[str]] = []
    values: list[np.ndarray] = []
    at = 0  # the file's line index of the piece's first line
    for piece in _pieces(text):
        kept = [i for i, line in enumerate(piece) if line and not line.isspace()]
        if header is None and kept:
            header = [c.strip() for c in piece[kept[0]].split(",")]
            if len(piece[kept[0]]) > MAX_FIELD or len(header) <= text_columns:
                return None
            kept = kept[1:]
        if kept:
            body = [piece[i] for i in kept] if kept[-1] - kept[0] + 1 != len(kept) else piece[kept[0] : kept[-1] + 1]
            table = _numbers(body, len(header or ()), text_columns)
            if table is None:
                return None
            fields += table[0]
            values.append(table[1])
            lines += [at + i + 1 for i in kept]
        at += len(piece)
    if header is None or not values:
        return None
    return NumericTable(header, np.array(lines), fields, np.concatenate(values) if len(values) > 1 else values[0])


#: Characters per piece of a CSV parsed at a time: the lines of a million poses (260 MB) are never
#: all Python strings at once (the read's peak memory was twice the file).
PIECE_CHARS = 1 << 24


def _pieces(text: str) -> Iterator[list[str]]:
    r"""``text.split("\n")`` in consecutive pieces of about :data:`PIECE_CHARS` characters (cut at newlines)."""
    start = 0
    while True:
        cut = text.find("\n", start + PIECE_CHARS)
        if cut < 0:
            yield text[start:].split("\n")
            return
        yield text[start:cut].split("\n")
        start = cut + 1


def _numbers(body: list[str], width: int, text_columns: int) -> tuple[list[list[str]], np.ndarray] | None:
    """The text fields and the numbers of data rows (:func:`read_numeric_table`'s pass), or None."""
    if max(map(len, body)) > MAX_FIELD:
        return None
    if text_columns == 1:  # the pose set's case: one C-level partition per row
        parts = [line.partition(",") for line in body]
        if any(not sep for _, sep, _ in parts):
            return None
        fields = [[label.strip()] for label, _, _ in parts]
        rest = [tail for _, _, tail in parts]
        del parts
    else:
        fields, rest = [], []
        for line in body:
            cut = line.split(",", text_columns)
            if len(cut) <= text_columns:
                return None
            fields.append([x.strip() for x in cut[:text_columns]])
            rest.append(cut[text_columns])
    try:  # every row the same number of fields, every field a number: numpy's parser says
        values = np.loadtxt(rest, delimiter=",", dtype=float, comments=None, ndmin=2, quotechar=None)
    except ValueError:  # a ragged row, a blank or non-numeric field: the precise reader says which
        return None
    if values.shape != (len(rest), width - text_columns) or not np.isfinite(values).all():
        return None
    return fields, values


#: Bytes read to find a CSV's header without reading the file (a header is far shorter).
HEADER_BYTES = 1 << 16


def read_header(path: str | Path, what: str, expected: str) -> list[str]:
    """The first non-blank row of a CSV file, read without reading the whole file.

    The same checks and messages as :func:`read_csv_rows` on that row; a header not complete in
    the first :data:`HEADER_BYTES` (a file that is no table) falls back to reading the whole file.
    """
    path = Path(path)
    if path.is_file():
        try:
            with open(path, "rb") as fh:
                head = fh.read(HEADER_BYTES)
        except OSError:
            head = b""
        cut = head.find(b"\n")
        while 0 <= cut < len(head) and b"\x00" not in head[:cut]:
            try:
                text = head[: cut + 1].decode("utf-8-sig")
            except UnicodeDecodeError:
                break
            rows = [r for r in csv.reader(io.StringIO(text, newline="")) if r and any(c.strip() for c in r)]
            if rows and all(len(c) <= MAX_FIELD for c in rows[0]):
                return rows[0]
            cut = head.find(b"\n", cut + 1)
    return read_csv_rows(path, what, expected)[0][1]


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


def freeze_field(obj: object, name: str, dtype: type | None = None) -> None:
    """Make the array field ``name`` of a frozen dataclass a read-only copy (data objects never change)."""
    value = getattr(obj, name)
    if value is None:
        return
    arr = np.array(value, dtype=dtype)
    arr.setflags(write=False)
    object.__setattr__(obj, name, arr)


_CONTAINERS = (dict, list, tuple, np.ndarray)


def _numpy(value: object) -> object:
    """What json's encoder cannot encode itself: numpy scalars and arrays."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


def _compact(value: object) -> str:
    """``value`` as compact strict JSON (the C encoder); NaN and infinities as ``null``."""
    try:
        return json.dumps(value, separators=(", ", ": "), allow_nan=False, default=_numpy)
    except ValueError:  # a NaN or an infinity somewhere: null, as the strict contract says
        return json.dumps(_finite(value), separators=(", ", ": "), allow_nan=False)


def _finite(value: object) -> object:
    if isinstance(value, np.ndarray | np.generic):
        value = _numpy(value)
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def json_text(value: object, indent: int = 2) -> str:
    """Strict, readable JSON: nested objects indented, a list of numbers on one line, a matrix a row a line.

    ``json.dumps(indent=...)`` puts every number of a list on a line of its own and runs the
    pure-Python encoder (1M numbers: seconds); here the leaves go through the C encoder. Non-finite
    floats become ``null`` (strict JSON has no NaN); numpy scalars and arrays become numbers and
    lists.

    Args:
        value: Dicts, lists, tuples, strings, numbers, booleans, None, numpy values.
        indent: Spaces per level.
    """
    out: list[str] = []
    _emit(value, out, 0, indent)
    return "".join(out) + "\n"


def _matrix(rows: list | tuple, inner: str) -> str | None:
    """Rows of numbers a row a line, encoded at once; None unless ``rows`` is a matrix of numbers."""
    if not all(isinstance(r, (list, tuple)) for r in rows):
        return None
    text = _compact(rows)
    if '"' in text or text.count("[") != len(rows) + 1:  # a string or a deeper level: not numbers only
        return None
    return "[\n" + inner + text[1:-1].replace("], [", "],\n" + inner + "[")


def _emit(value: object, out: list[str], level: int, indent: int) -> None:
    pad, inner = " " * (indent * level), " " * (indent * (level + 1))
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, dict):
        if not value:
            out.append("{}")
            return
        out.append("{\n")
        for i, (k, v) in enumerate(value.items()):
            out.append(f"{inner}{_compact(str(k))}: ")
            _emit(v, out, level + 1, indent)
            out.append(",\n" if i < len(value) - 1 else "\n")
        out.append(pad + "}")
    elif isinstance(value, (list, tuple)) and any(isinstance(v, _CONTAINERS) for v in value):
        matrix = _matrix(value, inner)
        if matrix is not None:
            out.append(matrix + "\n" + pad + "]")
            return
        out.append("[\n")
        for i, v in enumerate(value):
            out.append(inner)
            _emit(v, out, level + 1, indent)
            out.append(",\n" if i < len(value) - 1 else "\n")
        out.append(pad + "]")
    else:
        out.append(_compact(value))
