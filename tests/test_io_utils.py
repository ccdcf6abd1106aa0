"""File helpers: the text layer; and one writer of files for the whole package (issue 25)."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from pincal.exceptions import UsageError
from pincal.io.text import json_text, read_text
from pincal.io.transaction import WriteError, write_file

ROOT = Path(__file__).resolve().parents[1]

#: Ways of writing a file that bypass pincal.io.transaction (its transaction is the only writer).
OTHER_WRITERS = re.compile(
    r"os\.replace\(|os\.rename\(|mkstemp|mkdtemp|NamedTemporaryFile|shutil\.copy|"
    r"(?<!outputs)\.write_(?:text|bytes)\(|\bopen\([^)]*['\"][wax]b?['\"]"
)


def test_one_writer():
    """No module but pincal/io/transaction.py writes files by itself: io_utils' atomic writer is retired."""
    import pincal.io.text

    assert not hasattr(pincal.io.text, "atomic_write") and not hasattr(pincal.io.text, "write_text")
    offenders = [
        f"{path.relative_to(ROOT)}:{n}: {line.strip()}"
        for path in sorted((ROOT / "pincal").rglob("*.py"))
        if path.relative_to(ROOT).as_posix() != "pincal/io/transaction.py"
        for n, line in enumerate(path.read_text().splitlines(), 1)
        if OTHER_WRITERS.search(line)
    ]
    assert offenders == []


def test_one_file_write_leaves_nothing(tmp_path, monkeypatch):
    """A failed write leaves neither a truncated file nor a scratch one; the folder is never created."""
    import errno

    import pincal.io.transaction as outputs

    target = tmp_path / "out.json"
    target.write_text("old")

    def full(fd, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    with monkeypatch.context() as m:
        m.setattr(outputs, "_write_all", full)
        with pytest.raises(WriteError, match=f"cannot write {target}: No space left on device"):
            write_file(target, "half")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]
    write_file(target, "new")
    assert target.read_text() == "new"
    assert target.stat().st_mode & 0o644 == 0o644  # readable like any file, not a scratch file's 0600
    with pytest.raises(UsageError, match="refusing to overwrite input"):
        write_file(target, "x", inputs=(target,))
    with pytest.raises(UsageError, match="the folder .*missing does not exist"):
        write_file(tmp_path / "missing" / "x.csv", "x")  # like rsync and git: no folder made up
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]


def test_text_layer(tmp_path):
    """UTF-8 with a byte-order mark and CRLF line ends reads as plain text."""
    path = tmp_path / "a.csv"
    path.write_bytes("\ufeffpose,j1\r\na,1\r".encode())
    assert read_text(path, "pose set") == "pose,j1\na,1\n"


def _strict(value):
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(v) for v in value]
    return value


_json_leaves = st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=6)
_json_values = st.recursive(
    _json_leaves,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=4), inner, max_size=4),
    max_leaves=30,
)


@given(_json_values)
def test_json_text_is_the_strict_json_of_the_value(value):
    """Whatever the nesting, json_text reads back as the value with NaN and infinities as null."""
    text = json_text(value)
    assert json.loads(text) == _strict(value)


def test_json_text_puts_a_matrix_a_row_a_line_and_numpy_values_as_numbers():
    """Rows of numbers on one line each (the per-pose residuals), numpy arrays and scalars as JSON numbers."""
    text = json_text({"m": np.arange(6.0).reshape(3, 2), "k": np.int64(3), "v": [1.0, float("nan")]})
    assert text.splitlines() == [
        "{",
        '  "m": [',
        "    [0.0, 1.0],",
        "    [2.0, 3.0],",
        "    [4.0, 5.0]",
        "  ],",
        '  "k": 3,',
        '  "v": [1.0, null]',
        "}",
    ]


def test_a_numeric_table_read_in_pieces_is_the_one_read_whole(tmp_path, monkeypatch):
    """Pieces of a few characters (cut at newlines, blank lines between): the same header, lines, labels, numbers."""
    import pincal.io.text as text_module
    from pincal.io.text import read_numeric_table

    rows = ["", "pose,a,b", "p1,0.1,2", "", "  ", "p2,1e-3,-4.5", "p3,7,8", "", "p4,0.30000000000000004,1"]
    path = tmp_path / "t.csv"
    path.write_text("\n".join(rows) + "\n")
    whole = read_numeric_table(path, "table")
    assert whole is not None and whole.lines.tolist() == [3, 6, 7, 9]
    for chars in (1, 5, 13, 40):
        monkeypatch.setattr(text_module, "PIECE_CHARS", chars)
        cut = read_numeric_table(path, "table")
        assert cut is not None and cut.header == whole.header == ["pose", "a", "b"]
        assert cut.lines.tolist() == whole.lines.tolist() and cut.text == whole.text
        assert np.array_equal(cut.values, whole.values)
    path.write_text("pose,a,b\np1,1,2\np2,x,3\n")  # a bad field in a later piece: the precise reader's turn
    monkeypatch.setattr(text_module, "PIECE_CHARS", 3)
    assert read_numeric_table(path, "table") is None


@given(st.lists(st.text(min_size=0, max_size=12), min_size=1, max_size=6))
def test_csv_writer_rows_read_back_as_written(cells):
    r"""CsvWriter's rows read back with the csv module as the same cells: a carriage return included.

    Python's writer with ``lineterminator="\n"`` leaves ``"a\rb"`` unquoted (a reader then splits
    the row); pincal's quotes it, and otherwise writes what the csv module writes.
    """
    import csv
    import io

    from pincal.io.text import CsvWriter

    fh = io.StringIO()
    w = CsvWriter(fh)
    w.writerow(cells)
    w.writerow(["next", 1.5])
    rows = list(csv.reader(io.StringIO(fh.getvalue(), newline="")))
    if cells == [""]:
        assert rows[0] in ([], [""])  # (the csv module writes a lone empty cell as '""' and an empty line alike)
    else:
        assert rows[0] == cells
    assert rows[-1] == ["next", "1.5"]
    if not any("\r" in c for c in cells):  # otherwise what the csv module writes, byte for byte
        plain = io.StringIO()
        writer = csv.writer(plain, lineterminator="\n")
        writer.writerow(cells)
        writer.writerow(["next", 1.5])
        assert fh.getvalue() == plain.getvalue()


def test_a_label_with_a_carriage_return_round_trips_through_the_output_csvs(tmp_path):
    """Configurations and a compensation CSV whose label holds a carriage return read back with it, row for row."""
    import csv

    from pincal.model.configurations import ConfigurationSet, write_configurations

    q = np.array([[0.1, 0.2], [0.3, 0.4]])
    cs = ConfigurationSet(("j1", "j2"), ("a\rb", "c"), q)
    write_configurations(tmp_path / "q.csv", cs)
    with (tmp_path / "q.csv").open(newline="") as fh:
        rows = list(csv.reader(fh))
    assert [r[0] for r in rows] == ["config", "a\rb", "c"] and rows[1][1:] == ["0.1", "0.2"]
