"""Rigid-body helpers: batched SO(3)/SE(3) maps, quaternions, RPY, SE(3) means, registration.

Point registration is least-squares Kabsch / Umeyama. The lowest module of pincal: it imports
only numpy, Pinocchio and the exceptions, and every stage (measurement, identification,
outputs) uses it. Conventions as ``docs/notation.md``.

Pinocchio's ``log3`` / ``Jlog3`` act on one rotation at a time; calibration evaluates them on
every pose of a set at every iteration, so the batched forms here are used on the hot path and
checked against Pinocchio in the tests.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from pincal.exceptions import DataError

_NEAR_PI = 1e-6


def skew(w: np.ndarray) -> np.ndarray:
    """``[w]x`` for ``w`` of shape ``(..., 3)``."""
    S = np.zeros(w.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -w[..., 2], w[..., 1]
    S[..., 1, 0], S[..., 1, 2] = w[..., 2], -w[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -w[..., 1], w[..., 0]
    return S


def log3(R: np.ndarray) -> np.ndarray:
    """Rotation vectors [rad] of rotations ``R`` of shape ``(m, 3, 3)``.

    The angle is ``atan2(|vee(R - R^T)| / 2, (tr R - 1) / 2)``, well conditioned everywhere
    (``arccos`` of the trace loses digits near 0 and pi: ``|exp3(log3(R)) - R|`` reached 1e-9
    just outside the near-pi branch); within 1e-3 rad of pi, where ``vee`` no longer fixes the
    axis, Pinocchio's ``log3`` takes over. Worst ``|exp3(log3(R)) - R|`` over 20,000 random
    rotations (a third within 0.3 rad of pi): 2.3e-13.
    """
    tr = np.trace(R, axis1=1, axis2=2)
    vee = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], 1)
    sin = 0.5 * np.linalg.norm(vee, axis=1)
    theta = np.arctan2(sin, 0.5 * (tr - 1.0))
    small = theta < 1e-4
    factor = np.where(small, 0.5 + theta**2 / 12.0, theta / (2.0 * np.where(small, 1.0, sin)))
    out = factor[:, None] * vee
    for i in np.flatnonzero(np.pi - theta < _NEAR_PI * 1e3):
        out[i] = pin.log3(np.ascontiguousarray(R[i]))
    return out


def jlog3(R: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """Right Jacobian of the SO(3) log: ``log3(R exp3(d)) = log3(R) + J d`` to first order.

    ``w``: ``log3(R)`` when the caller has it already (it is not recomputed).
    """
    if w is None:
        w = log3(R)
    theta = np.linalg.norm(w, axis=1)
    S = skew(w)
    small = theta < 1e-4
    th = np.where(small, 1.0, theta)
    coef = np.where(
        small,
        1.0 / 12.0 + theta**2 / 720.0,
        1.0 / th**2 - (1.0 + np.cos(th)) / (2.0 * th * np.sin(th)),
    )
    J = np.eye(3)[None] + 0.5 * S + coef[:, None, None] * (S @ S)
    for i in np.flatnonzero(np.pi - theta < _NEAR_PI * 1e3):
        J[i] = pin.Jlog3(np.ascontiguousarray(R[i]))
    return J


def adjoint(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Action matrices ``Ad(T)`` (twists ``[v; omega]``) of poses ``(R, p)``, shape ``(m, 6, 6)``."""
    m = R.shape[0]
    A = np.zeros((m, 6, 6))
    A[:, :3, :3] = R
    A[:, 3:, 3:] = R
    A[:, :3, 3:] = skew(p) @ R
    return A


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices from unit quaternions ``(qx, qy, qz, qw)`` of shape ``(m, 4)``."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    R = np.empty((q.shape[0], 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - z * w)
    R[:, 0, 2] = 2 * (x * z + y * w)
    R[:, 1, 0] = 2 * (x * y + z * w)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - x * w)
    R[:, 2, 0] = 2 * (x * z - y * w)
    R[:, 2, 1] = 2 * (y * z + x * w)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(qx, qy, qz, qw)``, ``qw >= 0``, from rotations ``(m, 3, 3)``."""
    out = np.empty((R.shape[0], 4))
    for i in range(R.shape[0]):
        c = pin.Quaternion(np.ascontiguousarray(R[i])).coeffs()
        out[i] = c if c[3] >= 0 else -c
    return out


def se3_mean(Rs: np.ndarray, ps: np.ndarray, iterations: int = 20) -> pin.SE3:
    """Intrinsic (Karcher) mean of poses on SE(3), not an average of Euler angles.

    Iterates ``T <- T exp6(mean_i log6(T^-1 T_i))`` from the first pose until the update is
    below 1e-12.
    """
    T = pin.SE3(np.ascontiguousarray(Rs[0]), np.array(ps[0], dtype=float))
    for _ in range(iterations):
        xi = np.zeros(6)
        for R, p in zip(Rs, ps, strict=True):
            xi += pin.log6(T.actInv(pin.SE3(np.ascontiguousarray(R), np.asarray(p, float)))).vector
        xi /= len(Rs)
        T = T * pin.exp6(xi)
        if np.linalg.norm(xi) < 1e-12:
            break
    return T


def xyzrpy_to_se3(xyzrpy: Sequence[float]) -> pin.SE3:
    """``T`` from ``(x, y, z)`` [m] and roll-pitch-yaw ``(rx, ry, rz)`` [rad], ``R = Rz Ry Rx``."""
    x, y, z, rx, ry, rz = (float(v) for v in xyzrpy)
    return pin.SE3(pin.rpy.rpyToMatrix(rx, ry, rz), np.array([x, y, z]))


def se3_to_xyzrpy(T: pin.SE3) -> np.ndarray:
    """``(x, y, z, rx, ry, rz)`` [m, rad] of ``T`` (inverse of :func:`xyzrpy_to_se3`)."""
    return np.concatenate([np.asarray(T.translation, dtype=float), pin.rpy.matrixToRpy(T.rotation)])


def _kabsch_rotation(a0: np.ndarray, b0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # the rotation of centred point sets (b0 ~ R a0) and the singular values of their H
    U, S, Vt = np.linalg.svd(a0.T @ b0)
    V, Ut = Vt.T, U.T
    # det(V U^T) is +-1 to rounding: its sign from the cofactor expansion (numpy's det is an LU)
    (a, b, c), (d_, e, f), (g, h, i) = (V @ Ut).tolist()
    det = a * (e * i - f * h) - b * (d_ * i - f * g) + c * (d_ * h - e * g)
    return V @ np.diag([1.0, 1.0, -1.0 if det < 0.0 else 1.0]) @ Ut, S


def kabsch_rotation(a: np.ndarray, b: np.ndarray, a_centred: np.ndarray | None = None) -> np.ndarray:
    """The rotation of :func:`kabsch` (``b ~ R a + p``) alone, without its checks (loops check once).

    ``a_centred``: ``a - a.mean(axis=0)``, when a loop registers the same ``a`` again and again.
    """
    a0 = a - a.mean(axis=0) if a_centred is None else a_centred
    return _kabsch_rotation(a0, b - b.mean(axis=0))[0]


def kabsch(a: np.ndarray, b: np.ndarray) -> tuple[pin.SE3, float]:
    """Least-squares rigid registration ``T_b_a`` of point sets, and the fit RMS.

    Given points ``a_i`` (in frame A) and ``b_i`` (the same points in frame B), find ``T_b_a``
    minimising ``sum |b_i - T_b_a a_i|^2``: with centroids ``ca``, ``cb`` and
    ``H = sum (a_i - ca)(b_i - cb)^T = U S V^T``, ``R = V diag(1, 1, d) U^T`` where
    ``d = sign(det(V U^T))`` guards against a reflection (Umeyama 1991), and ``p = cb - R ca``.

    Args:
        a: Points in frame A, shape ``(n, 3)``, n >= 3 not collinear.
        b: The same points in frame B, shape ``(n, 3)``.

    Returns:
        ``T_b_a`` and the RMS of the residuals [same unit as the points].

    Raises:
        DataError: Fewer than 3 points, or collinear points (rotation undetermined).
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3:
        raise DataError(f"registration needs two (n, 3) point arrays, got {a.shape} and {b.shape}")
    if a.shape[0] < 3:
        raise DataError(f"registration needs at least 3 points, got {a.shape[0]}")
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    R, S = _kabsch_rotation(a - ca, b - cb)
    if S[1] <= 1e-12 * max(S[0], 1e-300):
        raise DataError("registration points are collinear: the rotation is undetermined")
    p = cb - R @ ca
    resid = b - (a @ R.T + p)
    rms = float(np.sqrt(np.mean(np.sum(resid**2, axis=1))))
    return pin.SE3(R, p), rms
