"""Placement chains: products of elementary motions and their exact body Jacobians.

A chain is ``P(v) = M_1(v_1) M_2(v_2) ... M_n(v_n)`` with ``M_k(v) = exp6(xi_k v)`` and
``xi_k`` a unit twist along or about a coordinate axis. Its body (right) Jacobian gives
``P(v + dv) = P(v) exp6(Gamma dv)`` to first order, with column

    Gamma_k = Ad[(M_{k+1} ... M_n)^-1] xi_k,

the elementary twist carried to the end of the chain. DH rows (eq. (1): ``rz tz tx rx``),
Hayati rows (eq. (2): ``rz tx rx ry``), joint offsets (``rz``) and 6-D corrections
(``tx ty tz rz ry rx``, i.e. ``Trans * Rz Ry Rx``) are all chains.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pinocchio as pin

_TWISTS = {
    "tx": np.array([1.0, 0, 0, 0, 0, 0]),
    "ty": np.array([0, 1.0, 0, 0, 0, 0]),
    "tz": np.array([0, 0, 1.0, 0, 0, 0]),
    "rx": np.array([0, 0, 0, 1.0, 0, 0]),
    "ry": np.array([0, 0, 0, 0, 1.0, 0]),
    "rz": np.array([0, 0, 0, 0, 0, 1.0]),
}


def motion(kind: str, value: float) -> pin.SE3:
    """Elementary motion ``exp6(xi_kind * value)`` [value in m or rad]."""
    if kind[0] == "t":
        p = np.zeros(3)
        p["xyz".index(kind[1])] = value
        return pin.SE3(np.eye(3), p)
    axis = "xyz".index(kind[1])
    c, s = np.cos(value), np.sin(value)
    R = np.eye(3)
    i, j = (axis + 1) % 3, (axis + 2) % 3
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return pin.SE3(R, np.zeros(3))


def chain_placement(kinds: Sequence[str], values: Sequence[float]) -> pin.SE3:
    """Product of the elementary motions of a chain."""
    P = pin.SE3.Identity()
    for kind, value in zip(kinds, values, strict=True):
        P = P * motion(kind, float(value))
    return P


def chain_jacobian(kinds: Sequence[str], values: Sequence[float]) -> np.ndarray:
    """Body Jacobian ``Gamma`` of a chain, shape ``(6, n)``: ``P(v+dv) = P(v) exp6(Gamma dv)``."""
    n = len(kinds)
    G = np.zeros((6, n))
    tail = pin.SE3.Identity()  # M_{k+1} ... M_n
    for k in range(n - 1, -1, -1):
        G[:, k] = tail.toActionMatrixInverse() @ _TWISTS[kinds[k]]
        tail = motion(kinds[k], float(values[k])) * tail
    return G
