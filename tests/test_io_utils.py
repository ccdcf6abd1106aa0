"""File helpers: the text layer and atomic writes."""

from __future__ import annotations

from pathlib import Path

import pytest

from pincal.exceptions import UsageError
from pincal.io.text import write_text

ROOT = Path(__file__).resolve().parents[1]


def test_atomic_write_leaves_nothing(tmp_path):
    """A failed write leaves neither a truncated file nor a temporary one."""
    target = tmp_path / "out.json"
    target.write_text("old")

    class Boom(Exception):
        pass

    from pincal.io.text import atomic_write

    with pytest.raises(Boom):
        with atomic_write(target) as fh:
            fh.write("half")
            raise Boom
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]
    write_text(target, "new")
    assert target.read_text() == "new"
    assert target.stat().st_mode & 0o644 == 0o644  # readable like any file, not mkstemp's 0600
    with pytest.raises(UsageError):
        write_text(target, "x", inputs=(target,))
