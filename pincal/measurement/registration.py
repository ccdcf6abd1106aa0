"""Least-squares rigid registration of point sets (Kabsch / Umeyama without scale).

Given points ``a_i`` (in frame A) and ``b_i`` (the same points in frame B), find ``T_b_a``
minimising ``sum |b_i - T_b_a a_i|^2``: with centroids ``ca``, ``cb`` and
``H = sum (a_i - ca)(b_i - cb)^T = U S V^T``, ``R = V diag(1, 1, d) U^T`` where
``d = sign(det(V U^T))`` guards against a reflection (Umeyama 1991), and ``p = cb - R ca``.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from pincal.exceptions import DataError


def kabsch(a: np.ndarray, b: np.ndarray) -> tuple[pin.SE3, float]:
    """``T_b_a`` and the fit RMS [same unit as the points].

    Args:
        a: Points in frame A, shape ``(n, 3)``, n >= 3 not collinear.
        b: The same points in frame B, shape ``(n, 3)``.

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
    H = (a - ca).T @ (b - cb)
    U, S, Vt = np.linalg.svd(H)
    if S[1] <= 1e-12 * max(S[0], 1e-300):
        raise DataError("registration points are collinear: the rotation is undetermined")
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    p = cb - R @ ca
    resid = b - (a @ R.T + p)
    rms = float(np.sqrt(np.mean(np.sum(resid**2, axis=1))))
    return pin.SE3(R, p), rms
