"""Motion-capture imports: the body frame comes from the points, the same for every export."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from pincal.exceptions import DataError
from pincal.geometry.rigid import quat_to_matrix
from pincal.measurement.mocap import MocapPostures, body_template, to_pose_set

BODY = np.array([[0.0, 0.0, 0.0], [0.15, 0.01, 0.0], [0.13, 0.1, 0.01], [0.03, 0.1, -0.003]])


def _postures(rng, n=12, noise=0.0):
    poses = [pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(size=3)) for _ in range(n)]
    points = np.array([BODY @ T.rotation.T + T.translation for T in poses])
    points += rng.normal(scale=noise, size=points.shape)
    return MocapPostures(points, ("j1",), np.zeros((n, 1))), poses


def test_two_exports_of_one_body_share_its_frame():
    """Two sessions with different postures give the same body frame (and template) to the noise."""
    a, poses_a = _postures(np.random.default_rng(0), noise=2e-4)
    b, poses_b = _postures(np.random.default_rng(1), noise=2e-4)
    ta, tb = body_template(a.points), body_template(b.points)
    assert np.abs(ta - tb).max() < 5e-4
    assert np.allclose(ta[0], 0) and abs(ta[1, 1]) < 1e-12 and abs(ta[1, 2]) < 1e-12 and abs(ta[2, 2]) < 1e-12
    # T_mocap_body of each posture = T_mocap_true * C with the same constant C in both sessions
    for data, poses in ((a, poses_a), (b, poses_b)):
        R = quat_to_matrix(to_pose_set(data, (1, 2, 3, 4)).quaternion)
        C = [pose.rotation.T @ Rk for pose, Rk in zip(poses, R, strict=True)]
        assert max(np.abs(Ck - C[0]).max() for Ck in C) < 1e-2
        if data is a:
            C_a = C[0]
    assert np.abs(C[0] - C_a).max() < 1e-2


def test_collinear_points_define_no_frame():
    """Three collinear first points are refused with a clear message."""
    pts = np.array([[[0, 0, 0], [0.1, 0, 0], [0.2, 0, 0], [0, 0.1, 0]]] * 3, dtype=float)
    with pytest.raises(DataError, match="collinear"):
        body_template(pts)
