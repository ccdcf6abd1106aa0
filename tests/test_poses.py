"""Pose-set files and bad input: clear errors naming file, row and column; nothing half-written."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from conftest import assert_close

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
