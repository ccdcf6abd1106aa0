"""Encoder logs (the DAQ stream)."""

from __future__ import annotations

import pytest

from pincal.exceptions import DataError
from pincal.measurement.encoders import read_encoder_csv

BAD_LOGS = [
    ("time_s,j1,j2,j4\n0,0,0,0\n", "joint columns j1, j2, j4 do not match the expected j1, j2, j4, j5"),
    ("time_s,j1,j2,j4,j5\n0,0,0,0,0\n0.01,0,nan,0,0\n", "row 3, column j2: nan is not an integer count"),
    ("time_s,j1,j2,j4,j5\n0,0,0,0,0\n0,0,1.5,0,0\n", "row 3, column j2: 1.5 is not an integer count"),
    ("time_s,j1,j2,j4,j5\n0,0,0,0,0\n0,0,1,0,0\n", "row 3, column time_s: duplicated timestamp"),
    ("", "empty file"),
]


@pytest.mark.parametrize("text,message", BAD_LOGS)
def test_encoder_log_bad_input(tmp_path, linkage, text, message):
    """Bad encoder logs: missing columns, NaN, non-integer counts, duplicated timestamps."""
    p = tmp_path / "e.csv"
    p.write_text(text)
    with pytest.raises(DataError, match=message):
        read_encoder_csv(p, linkage.joint_names)
