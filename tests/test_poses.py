"""Pose-set files and bad input: clear errors naming file, row and column; nothing half-written."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from conftest import assert_close
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pincal.exceptions import DataError
from pincal.kinds.pose_set import read_pose_set, write_pose_set

HEADER = "pose,j1,j2,j4,j5,x,y,z,qx,qy,qz,qw\n"


def test_round_trip(pose_file, linkage):
    """A written pose set reads back identically."""
    ps = read_pose_set(pose_file, linkage.joint_names)
    path2 = pose_file.with_name("again.csv")
    write_pose_set(path2, ps)
    assert path2.read_text() == pose_file.read_text()


def _write(tmp_path, text, name="bad.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_missing_joint_column(tmp_path, linkage):
    """Missing or misnamed joint columns list the expected ones."""
    p = _write(tmp_path, "pose,j1,j2,j4,x,y,z,qx,qy,qz,qw\na,0,0,0,1,0,0,0,0,0,1\n")
    with pytest.raises(DataError, match=r"bad.csv: joint columns j1, j2, j4 do not match .* j1, j2, j4, j5"):
        read_pose_set(p, linkage.joint_names)


def test_nan_named_by_row_and_column(tmp_path, linkage):
    """NaN or infinite values name the row and column."""
    p = _write(tmp_path, HEADER + "a,0,0,0,0,1,0,0,0,0,0,1\nb,0,nan,0,0,1,0,0,0,0,0,1\n")
    with pytest.raises(DataError, match="row 3, column j2: value nan is not finite"):
        read_pose_set(p, linkage.joint_names)
    p = _write(tmp_path, HEADER + "a,0,0,0,0,1,0,inf,0,0,0,1\n")
    with pytest.raises(DataError, match="row 2, column z"):
        read_pose_set(p, linkage.joint_names)
    p = _write(tmp_path, HEADER + "a,0,0,0,0,1,0,zero,0,0,0,1\n")
    with pytest.raises(DataError, match="row 2, column z: 'zero' is not a number"):
        read_pose_set(p, linkage.joint_names)


def test_quaternion_norm(tmp_path, linkage, caplog):
    """Quaternions far from unit norm are rejected; slightly off ones renormalised with a warning."""
    p = _write(tmp_path, HEADER + "a,0,0,0,0,1,0,0,0,0,0,1.5\n")
    with pytest.raises(DataError, match="row 2: quaternion norm 1.500000 is far from 1"):
        read_pose_set(p, linkage.joint_names)
    p = _write(tmp_path, HEADER + "a,0,0,0,0,1,0,0,0,0,0,1.0001\n")
    with caplog.at_level(logging.WARNING, logger="pincal"):
        ps = read_pose_set(p, linkage.joint_names)
    assert "renormalised" in caplog.text
    assert_close(np.linalg.norm(ps.quaternion, axis=1), [1.0], atol=1e-15)


def test_empty_and_header_only(tmp_path, linkage):
    """Empty files and header-only files are clear errors."""
    with pytest.raises(DataError, match="empty file"):
        read_pose_set(_write(tmp_path, ""), linkage.joint_names)
    with pytest.raises(DataError, match="header only"):
        read_pose_set(_write(tmp_path, HEADER), linkage.joint_names)
    with pytest.raises(DataError, match="missing columns y"):
        read_pose_set(_write(tmp_path, "pose,j1,j2,j4,j5,x,z\na,0,0,0,0,1,1\n"), linkage.joint_names)


def test_rotations_are_pinocchios_computed_once_and_read_only(pose_file, linkage):
    """``PoseSet.rotation`` is each quaternion's matrix as Pinocchio makes it, cached and frozen."""
    import pinocchio as pin

    ps = read_pose_set(pose_file, linkage.joint_names)
    R = ps.rotation
    for q, Ri in zip(ps.quaternion, R, strict=True):
        x, y, z, w = q
        assert_close(Ri, pin.Quaternion(w, x, y, z).normalized().toRotationMatrix(), atol=1e-12)
    assert ps.rotation is R
    with pytest.raises(ValueError, match="read-only"):
        R[0, 0, 0] = 2.0


_CORRUPTIONS = [
    lambda f: f,  # as written
    lambda f: f + ",7",  # one field too many
    lambda f: f.rsplit(",", 1)[0],  # one too few
    lambda f: f.replace(",", ",,", 1),  # a blank field
    lambda f: f.replace(f.split(",")[2], "nan"),  # not finite
    lambda f: f.replace(f.split(",")[3], " 1e-3 "),  # spaces around a number
    lambda f: f.replace(f.split(",")[3], "1_000"),  # Python's float reads it, numpy's parser does not
    lambda f: f.replace(f.split(",")[0], '"p,1"'),  # a quoted label with a comma
    lambda f: f.replace(f.split(",")[4], "abc"),  # not a number
    lambda f: f + "\n",  # a blank line after it
    lambda f: "   \n" + f,  # a whitespace line before it
]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    rows=st.lists(st.tuples(st.integers(0, len(_CORRUPTIONS) - 1), st.integers(0, 10**6)), min_size=1, max_size=6),
    crlf=st.booleans(),
    bom=st.booleans(),
)
def test_the_vectorised_read_is_the_precise_one(tmp_path, linkage, rows, crlf, bom, monkeypatch):
    """Whatever the file, the one-pass reader gives the cell-by-cell reader's poses, or its very error."""
    from pincal.kinds import pose_set

    rng = np.random.default_rng(rows[0][1])
    names = list(linkage.joint_names)
    header = "pose," + ",".join(names) + ",x,y,z,qx,qy,qz,qw"
    lines = [header]
    for k, (corruption, seed) in enumerate(rows):
        r = np.random.default_rng(seed)
        q = r.normal(size=4)
        q /= np.linalg.norm(q)
        values = [*r.uniform(-1, 1, size=len(names)), *r.normal(size=3), *q]
        lines.append(_CORRUPTIONS[corruption](f"p{k}," + ",".join(repr(float(v)) for v in values)))
    text = ("\r\n" if crlf else "\n").join(lines) + "\n"
    path = tmp_path / f"fuzz{rng.integers(10**9)}.csv"
    path.write_bytes(("\ufeff" if bom else "").encode() + text.encode())

    def read():
        try:
            return read_pose_set(path, names)
        except DataError as exc:
            return str(exc)

    fast = read()
    with monkeypatch.context() as m:
        m.setattr(pose_set, "read_numeric_table", lambda *a, **k: None)
        precise = read()
    if isinstance(precise, str):
        assert fast == precise
    else:
        assert not isinstance(fast, str), fast
        assert fast.labels == precise.labels and fast.lines == precise.lines
        for a, b in ((fast.q, precise.q), (fast.position, precise.position), (fast.quaternion, precise.quaternion)):
            np.testing.assert_array_equal(a, b)
