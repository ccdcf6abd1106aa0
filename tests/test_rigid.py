"""Rigid-body helpers: registration, SE(3) means, batched log3."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from pincal.exceptions import DataError
from pincal.geometry.rigid import kabsch, se3_mean
from pincal.measurement.tools import PLATFORM_TOOL


def test_kabsch_exact_and_reflection_guard():
    """Registration recovers a pose exactly and never returns a reflection."""
    rng = np.random.default_rng(0)
    T = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(size=3))
    a = PLATFORM_TOOL.markers
    M, rms = kabsch(a, a @ T.rotation.T + T.translation)
    assert M.isApprox(T, 1e-12) and rms < 1e-12
    # mirrored observations: the best proper rotation, det = +1
    b = a.copy()
    b[:, 2] *= -1
    b = np.vstack([b, [0.01, 0.02, 0.03]])
    M, _ = kabsch(np.vstack([a, [0.01, 0.02, -0.03]]), b)
    assert np.linalg.det(M.rotation) == pytest.approx(1.0)
    with pytest.raises(DataError, match="collinear"):
        kabsch(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]]), np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]]))


def test_se3_mean_is_not_euler_average():
    """The SE(3) mean of poses straddling yaw = +-pi is near yaw pi (Euler averaging gives 0)."""
    Rs = np.array([pin.rpy.rpyToMatrix(0, 0, math.pi - 0.1), pin.rpy.rpyToMatrix(0, 0, -math.pi + 0.1)])
    T = se3_mean(Rs, np.zeros((2, 3)))
    assert abs(abs(pin.rpy.matrixToRpy(T.rotation)[2]) - math.pi) < 1e-9


def test_kabsch_rotation_recovers_a_known_rotation():
    """kabsch_rotation (the registration loop's) finds the rotation that made the points, as kabsch does."""
    import pinocchio as pin

    from pincal.geometry.rigid import kabsch, kabsch_rotation

    rng = np.random.default_rng(3)
    for _ in range(20):
        T = pin.SE3.Random()
        a = rng.normal(size=(12, 3))
        b = a @ T.rotation.T + T.translation
        np.testing.assert_allclose(kabsch_rotation(a, b), T.rotation, atol=1e-12)
        np.testing.assert_allclose(kabsch_rotation(a, b), kabsch(a, b)[0].rotation, atol=1e-14)
