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

import math
from collections.abc import Sequence
from functools import lru_cache

import numpy as np
import pinocchio as pin

from pincal.model.parameters import Motion

# unit twists [v; omega] of the elementary motions
_TWISTS = {m: np.eye(6)[(0 if m.is_translation else 3) + m.axis] for m in Motion}


def _motion_rt(kind: Motion, value: float) -> tuple[np.ndarray, np.ndarray]:
    """Rotation and translation of an elementary motion."""
    R = np.eye(3)
    p = np.zeros(3)
    axis = kind.axis
    if kind.is_translation:
        p[axis] = value
    else:
        c, s = math.cos(value), math.sin(value)
        i, j = (axis + 1) % 3, (axis + 2) % 3
        R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R, p


def motion(kind: Motion | str, value: float) -> pin.SE3:
    """Elementary motion ``exp6(xi_kind * value)`` [value in m or rad]."""
    R, p = _motion_rt(Motion(kind), float(value))
    return pin.SE3(R, p)


@lru_cache(maxsize=4096)
def _chain(kinds: tuple[Motion, ...], values: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    # Placement (R, p) and body Jacobian of a chain; cached because most targets keep their
    # values between the evaluations of a solve (fixed parameters, the nominal start). In
    # Python floats: 3 x 3 numpy products cost microseconds each, and a solve runs this per
    # target per evaluation.
    n = len(kinds)
    G = [[0.0] * n for _ in range(6)]
    R = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]  # tail M_{k+1} ... M_n
    p = [0.0, 0.0, 0.0]
    for k in range(n - 1, -1, -1):
        kind, a = kinds[k], kinds[k].axis
        # Ad(tail^-1) xi = [R^T (v + w x p) ; R^T w]: columns of R^T are the rows of R
        if kind.is_translation:  # v = e_a, w = 0
            for r in range(3):
                G[r][k] = R[a][r]
            p[a] += values[k]
        else:  # v = 0, w = e_a: w x p, then the rotation about axis a applied to the tail
            c = [0.0, 0.0, 0.0]
            i, j = (a + 1) % 3, (a + 2) % 3
            c[i], c[j] = -p[j], p[i]
            for r in range(3):
                G[r][k] = c[0] * R[0][r] + c[1] * R[1][r] + c[2] * R[2][r]
                G[3 + r][k] = R[a][r]
            co, si = math.cos(values[k]), math.sin(values[k])
            Ri, Rj = R[i], R[j]
            R[i] = [co * x - si * y for x, y in zip(Ri, Rj, strict=True)]
            R[j] = [si * x + co * y for x, y in zip(Ri, Rj, strict=True)]
            p[i], p[j] = co * p[i] - si * p[j], si * p[i] + co * p[j]
    Rt, pt, Gt = np.array(R), np.array(p), np.array(G).reshape(6, n)
    for arr in (Rt, pt, Gt):
        arr.setflags(write=False)
    return Rt, pt, Gt


def _key(kinds: Sequence[Motion], values: Sequence[float]) -> tuple[tuple[Motion, ...], tuple[float, ...]]:
    # the cache key; Motion(k) costs a microsecond, so motions already typed are kept as they are
    motions = tuple(k if type(k) is Motion else Motion(k) for k in kinds)
    if isinstance(values, np.ndarray):
        return motions, tuple(values.astype(float).tolist())
    return motions, tuple(float(v) for v in values)


def chain_placement(kinds: Sequence[Motion], values: Sequence[float]) -> pin.SE3:
    """Product of the elementary motions of a chain."""
    R, p, _ = _chain(*_key(kinds, values))
    return pin.SE3(R, p)


def chain_transform(kinds: tuple[Motion, ...], values: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(R, p, Gamma)`` of a chain at once (read-only arrays): placement and body Jacobian.

    ``kinds`` must be a tuple of :class:`Motion` and ``values`` a tuple of floats (the cache
    key as it is: no conversion, for the hot path).
    """
    return _chain(kinds, values)


def chain_jacobian(kinds: Sequence[Motion], values: Sequence[float]) -> np.ndarray:
    """Body Jacobian ``Gamma`` of a chain, shape ``(6, n)``: ``P(v+dv) = P(v) exp6(Gamma dv)``."""
    return _chain(*_key(kinds, values))[2]
