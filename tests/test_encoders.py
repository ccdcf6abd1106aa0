"""Encoder logs (the DAQ stream)."""

from __future__ import annotations

import pytest

from pincal.exceptions import DataError
from pincal.measurement.encoders import read_encoder_csv


def test_encoder_log_bad_input(tmp_path, linkage):
    """Bad encoder logs: missing columns, NaN, non-integer counts, duplicated timestamps."""
    p = tmp_path / "e.csv"
    p.write_text("time_s,j1,j2,j4\n0,0,0,0\n")
    with pytest.raises(DataError, match="joint columns j1, j2, j4 do not match the expected j1, j2, j4, j5"):
        read_encoder_csv(p, linkage.joint_names)
    p.write_text("time_s,j1,j2,j4,j5\n0,0,0,0,0\n0.01,0,nan,0,0\n")
    with pytest.raises(DataError, match="row 3, column j2: nan is not an integer count"):
        read_encoder_csv(p, linkage.joint_names)
    p.write_text("time_s,j1,j2,j4,j5\n0,0,0,0,0\n0,0,1.5,0,0\n")
    with pytest.raises(DataError, match="row 3, column j2: 1.5 is not an integer count"):
        read_encoder_csv(p, linkage.joint_names)
    p.write_text("time_s,j1,j2,j4,j5\n0,0,0,0,0\n0,0,1,0,0\n")
    with pytest.raises(DataError, match="row 3, column time_s: duplicated timestamp"):
        read_encoder_csv(p, linkage.joint_names)
    p.write_text("")
    with pytest.raises(DataError, match="empty file"):
        read_encoder_csv(p, linkage.joint_names)
