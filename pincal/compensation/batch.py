"""Inverse kinematics of many targets at once: the solver of one target, run in lockstep over all of them.

:meth:`pincal.compensation.inverse_kinematics.InverseKinematics.solve` runs the project's bounded
Levenberg-Marquardt (:func:`pincal.estimation.solvers.levenberg_marquardt`) on one target: 0.4 ms
of Python per target, 42 s for 100,000. :func:`solve_batch` runs the same algorithm for every
target at once: each target keeps its own state (start clipped into the limits, damping ``mu``
and its growth ``nu``, the active set on the limits, the four stopping tests, the iteration cap),
and one step of every target still running is one numpy operation over the batch (the damped
``n x n`` systems by one batched LAPACK solve, and the active-set passes of the targets a bound
stops by one batched solve per set of free joints: :func:`bounded_steps`). Only the kinematics stay per configuration:
Pinocchio's ``computeFrameJacobian`` (aligned with the base: the rows are then one product by a
constant per target, :meth:`_Kinematics.__call__`), which also updates the frame's placement
``oMf``, in a plain loop; the frame pose goes to ``ref`` as the one-target solver's does
(:meth:`InverseKinematics.from_base`, to the bit). The residual and
its Jacobian are those of :meth:`InverseKinematics.residual` (``docs/compensation.md``)::

    r = [p_t - p; L log3(R^T R_t)],   D = [-R J_v; -L Jlog3(R_e) R_e^T J_w]

with ``log3`` and ``Jlog3`` evaluated for the whole batch (their closed forms with Taylor
expansions near 0, Pinocchio's own functions within :data:`_NEAR_PI` of pi). The answers are the
loop's to rounding (``tests/test_compensate.py`` checks 1e-9 on the configurations and the same
iteration counts and statuses); a target whose bounded step needs the active-set iteration goes
through the one-target routine of the solver itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from pincal.compensation.inverse_kinematics import MIN_DAMPING, SINGULAR, InverseKinematics
from pincal.estimation.solvers import FTOL_ROUNDING

#: ``levenberg_marquardt``'s initial damping relative to ``max diag(D^T D)`` and its default tolerances.
_TAU, _GTOL, _XTOL, _FTOL = 1e-9, 1e-12, 1e-12, 1e-10

#: Rotations within this of pi [rad] get Pinocchio's log3 and Jlog3 (the closed form loses the axis there).
_NEAR_PI = 0.1

#: Below this angle [rad] ``theta / sin(theta)`` is its Taylor expansion (0/0 at 0).
_SMALL = 1e-4
#: Below this angle [rad] Jlog3's ``alpha`` is its Taylor expansion: the closed form cancels
#: (``1 / theta^2`` against ``(1 + cos) / (2 theta sin)``, an error ~ eps / theta^2 of ``1/12``).
_SMALL_ALPHA = 1e-2


@dataclass(frozen=True)
class BatchSolution:
    """The inverse kinematics of ``n`` targets (the fields of ``n`` :class:`IKSolution`, as arrays).

    Attributes:
        q: Configurations found, shape ``(n, nq)`` [rad or m].
        position_error: ``|p_t - p(q)|``, shape ``(n,)`` [m].
        rotation_error: ``|log3(R(q)^T R_t)|``, shape ``(n,)`` [rad], or None (position-only targets).
        iterations: Damped least-squares steps tried per target, shape ``(n,)``.
        converged: Whether a tolerance test ended each solve, shape ``(n,)``.
        at_limit: Per target, the joints on a limit (described as :meth:`InverseKinematics.limits` does).
        singular: Whether the residual Jacobian nearly loses rank at ``q``, shape ``(n,)``.
    """

    q: np.ndarray
    position_error: np.ndarray
    rotation_error: np.ndarray | None
    iterations: np.ndarray
    converged: np.ndarray
    at_limit: tuple[tuple[str, ...], ...]
    singular: np.ndarray

    def within(self, position_tolerance: float, rotation_tolerance: float) -> np.ndarray:
        """Which targets are reached within the tolerances [m, rad]."""
        ok = self.position_error <= position_tolerance
        if self.rotation_error is not None:
            ok &= self.rotation_error <= rotation_tolerance
        return ok


def _skew(w: np.ndarray) -> np.ndarray:
    """``[w]x`` of each row of ``w`` (shape ``(n, 3)`` -> ``(n, 3, 3)``)."""
    S = np.zeros((len(w), 3, 3))
    S[:, 0, 1], S[:, 0, 2], S[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    S[:, 1, 0], S[:, 2, 0], S[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    return S


def log3_jlog3(R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``log3(R)`` and ``Jlog3(R)`` (Pinocchio's conventions) of each rotation of ``R`` ``(n, 3, 3)``.

    ``v = vee(R - R^T) / 2 = sin(theta) a`` and ``cos(theta) = (tr R - 1) / 2`` give
    ``theta = atan2(|v|, cos)`` and ``log3 = theta / sin(theta) v``;
    ``Jlog3 = I + [w]x / 2 + alpha (w w^T - theta^2 I)`` with
    ``alpha = 1 / theta^2 - (1 + cos) / (2 theta sin)`` (its Taylor series near 0).
    """
    v = 0.5 * np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    c = np.clip(0.5 * (R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2] - 1.0), -1.0, 1.0)
    s = np.sqrt(np.einsum("ij,ij->i", v, v))
    theta = np.arctan2(s, c)
    small = theta < _SMALL
    t2 = theta * theta
    with np.errstate(divide="ignore", invalid="ignore"):
        factor = np.where(small, 1.0 + t2 / 6.0 + 7.0 * t2 * t2 / 360.0, theta / s)
        alpha = np.where(small, 1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30240.0, 1.0 / t2 - (1.0 + c) / (2.0 * theta * s))
    w = factor[:, None] * v
    J = alpha[:, None, None] * np.einsum("ni,nj->nij", w, w) + 0.5 * _skew(w)
    J[:, [0, 1, 2], [0, 1, 2]] += (1.0 - alpha * t2)[:, None]
    for i in np.flatnonzero(theta > np.pi - _NEAR_PI):
        w[i] = pin.log3(R[i])
        J[i] = pin.Jlog3(R[i])
    return w, J


@dataclass
class _Kinematics:
    """Residuals and Jacobians of a batch of targets under one :class:`InverseKinematics`."""

    ik: InverseKinematics
    position: np.ndarray  # (n, 3)
    rotation: np.ndarray | None  # (n, 3, 3)

    def __post_init__(self) -> None:
        ik = self.ik
        self._model, self._data, self._fid = ik._model, ik._model.createData(), ik._fid
        E, c = ik._E, ik._c
        self._plain = E.shape[0] == E.shape[1] and np.array_equal(E, np.eye(len(E))) and not np.any(c)
        self._R_ref_base = ik._R_ref_base
        # R_t^T R_ref_base per target: the rotation rows' constant factor (see __call__)
        self._C = None if self.rotation is None else np.transpose(self.rotation, (0, 2, 1)) @ ik._R_ref_base

    def __call__(self, idx: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(r, D)`` of the targets ``idx`` at configurations ``q`` (one row each).

        With Pinocchio's Jacobian aligned with the base, ``J_a = R_base_ee J`` (``J`` the body
        Jacobian of the module docstring), the rows need no rotation per configuration:
        ``R J_v = R_ref_base J_a,v`` and ``R_e^T J_w = (R_t^T R_ref_base) J_a,w``.
        """
        ik, model, data, fid = self.ik, self._model, self._data, self._fid
        E, c = ik._E, ik._c
        plain = self._plain  # no mimic joint: q_twin = q and J = J_twin (a product by I adds only zeros)
        q_twin = q if plain else q @ E.T + c
        m = len(idx)
        H = np.empty((m, 4, 4))
        Ja = np.empty((m, 6, model.nv))
        frame_jacobian, aligned = pin.computeFrameJacobian, pin.LOCAL_WORLD_ALIGNED
        T_base_ee = data.oMf[fid]  # a reference into ``data``: the frame's placement after each pass
        for k, x in enumerate(q_twin):  # Pinocchio's passes are per configuration
            Ja[k] = frame_jacobian(model, data, x, fid, aligned)  # which also updates the frame's oMf
            H[k] = T_base_ee.homogeneous
        R, p = ik.from_base(H)  # T_ref_ee = T_ref_base T_base_ee, as one target's
        J = Ja if plain else Ja @ E
        r_p = self.position[idx] - p
        if self.rotation is None:  # (through the body Jacobian: a redundant robot's self-motion, which
            # only rounding moves, stays within 1e-8 rad of the one-target solver's)
            return r_p, -R @ (np.transpose(H[:, :3, :3], (0, 2, 1)) @ J[:, :3])
        assert self._C is not None
        D = np.empty((m, 6, J.shape[2]))
        np.matmul(-self._R_ref_base, J[:, :3], out=D[:, :3])
        R_e = np.transpose(R, (0, 2, 1)) @ self.rotation[idx]
        w, Jl = log3_jlog3(R_e)
        L = ik.length
        r = np.empty((m, 6))
        r[:, :3], r[:, 3:] = r_p, L * w
        np.matmul(-L * Jl, self._C[idx] @ J[:, 3:], out=D[:, 3:])
        return r, D


@dataclass
class _Lockstep:
    """The state of every target's solve (``levenberg_marquardt``'s locals, one row per target)."""

    kin: _Kinematics
    z: np.ndarray  # (n, nq): scale 1, so z is x
    lo: np.ndarray
    hi: np.ndarray
    bounded: bool

    def __post_init__(self) -> None:
        n, nq = self.z.shape
        self.eye, self.diag = np.eye(nq), (np.arange(nq), np.arange(nq))
        self.r, self.D = self.kin(np.arange(n), self.z)
        self.F = 0.5 * np.einsum("ij,ij->i", self.r, self.r)
        self.A = np.transpose(self.D, (0, 2, 1)) @ self.D
        self.g = np.einsum("nki,nk->ni", self.D, self.r)
        self.mu = _TAU * np.maximum(self._diag_max(self.A), 1e-300)
        self.mu_min = MIN_DAMPING * self.mu / _TAU
        self.nu = np.full(n, 2.0)
        self.evals = np.ones(n, dtype=int)
        self.converged = np.zeros(n, dtype=bool)

    def _diag_max(self, A: np.ndarray) -> np.ndarray:
        return A[:, self.diag[0], self.diag[1]].max(axis=1) if A.shape[1] else np.ones(len(A))

    def iterate(self, i: np.ndarray) -> np.ndarray:
        """One iteration of the targets ``i`` still running; the targets still running after it."""
        zi, gi, Ai, Fi = self.z[i], self.g[i], self.A[i], self.F[i]
        pg = zi - np.clip(zi - gi, self.lo, self.hi)
        done = (np.max(np.abs(pg), axis=1, initial=0.0) <= _GTOL * np.maximum(1.0, Fi)) & np.isfinite(Fi)
        self.converged[i[done]] = True
        keep = ~done
        i, zi, gi, Ai, Fi = i[keep], zi[keep], gi[keep], Ai[keep], Fi[keep]
        z_new = _trial_steps(Ai, gi, self.mu[i], zi, self.lo, self.hi, self.bounded, self.eye)
        v = z_new - zi
        predicted = -np.einsum("ij,ij->i", gi, v) - 0.5 * np.einsum("ni,nij,nj->n", v, Ai, v)
        step = np.sqrt(np.einsum("ij,ij->i", v, v)) <= _XTOL * (np.sqrt(np.einsum("ij,ij->i", zi, zi)) + _XTOL)
        rounding = ~step & (self.nu[i] == 2.0) & (np.abs(predicted) <= FTOL_ROUNDING * Fi)
        self.converged[i[step | rounding]] = True
        keep = ~(step | rounding)
        i, z_new, Fi, predicted = i[keep], z_new[keep], Fi[keep], predicted[keep]
        rho = np.full(i.size, -1.0)  # a step the model says goes uphill: not evaluated
        up = predicted > 0
        if up.any():
            rho[up] = self._try(i[up], z_new[up], Fi[up], predicted[up])
        a, ra = i[rho > 0], rho[rho > 0]
        self.mu[a] = np.maximum(self.mu[a] * np.maximum(1.0 / 3.0, 1.0 - (2.0 * ra - 1.0) ** 3), self.mu_min[a])
        self.nu[a] = 2.0
        rejected = i[rho <= 0]
        self.mu[rejected] *= self.nu[rejected]
        self.nu[rejected] *= 2.0
        stalled = rejected[self.mu[rejected] > 1e20 * np.maximum(1.0, self._diag_max(self.A[rejected]))]
        still = np.ones(len(self.z), dtype=bool)
        still[stalled] = False
        still[a[self.converged[a]]] = False
        return i[still[i]]

    def _try(self, e: np.ndarray, z_new: np.ndarray, F: np.ndarray, predicted: np.ndarray) -> np.ndarray:
        """Evaluate the trial points of targets ``e``, keep the better ones; their ``rho``."""
        r_t, D_t = self.kin(e, z_new)
        self.evals[e] += 1
        F_t = 0.5 * np.einsum("ij,ij->i", r_t, r_t)
        rho = (F - F_t) / predicted
        better = rho > 0
        b = e[better]
        small = F[better] - F_t[better] <= _FTOL * F[better]
        self.z[b], self.r[b], self.D[b], self.F[b] = z_new[better], r_t[better], D_t[better], F_t[better]
        self.A[b] = np.transpose(D_t[better], (0, 2, 1)) @ D_t[better]
        self.g[b] = np.einsum("nki,nk->ni", D_t[better], r_t[better])
        self.converged[b[small]] = True
        return rho


def solve_batch(
    ik: InverseKinematics, start: np.ndarray, position: np.ndarray, rotation: np.ndarray | None = None
) -> BatchSolution:
    """:meth:`InverseKinematics.solve` for every target, all at once (see the module docstring).

    Args:
        ik: The inverse kinematics (model, parameters, limits, iteration cap).
        start: Starting configurations, shape ``(n, nq)`` [rad or m] (clipped into the limits).
        position: Target positions in ``ref``, shape ``(n, 3)`` [m].
        rotation: Target rotations ``R_ref_ee``, shape ``(n, 3, 3)``, or None (position-only targets).
    """
    start = np.atleast_2d(np.asarray(start, dtype=float))
    kin = _Kinematics(ik, np.asarray(position, dtype=float), None if rotation is None else np.asarray(rotation))
    bounded = bool(np.isfinite(ik.lower).any() or np.isfinite(ik.upper).any())
    state = _Lockstep(kin, np.clip(start, ik.lower, ik.upper), ik.lower, ik.upper, bounded)
    running = np.arange(len(start))
    for _ in range(ik.max_iterations):
        if not running.size:
            break
        running = state.iterate(running)
    # the final statistics at the solution: its residual and Jacobian are the last evaluated
    r, z = state.r, state.z
    singular = _singular(state.D, state.A)
    rot = None if rotation is None else np.sqrt(np.einsum("ij,ij->i", r[:, 3:], r[:, 3:])) / ik.length
    return BatchSolution(
        q=z,
        position_error=np.sqrt(np.einsum("ij,ij->i", r[:, :3], r[:, :3])),
        rotation_error=rot,
        iterations=state.evals - 1,
        converged=state.converged,
        at_limit=limits_batch(ik, z),
        singular=singular,
    )


def _singular(D: np.ndarray, A: np.ndarray) -> np.ndarray:
    """Whether each ``D`` (``(n, k, nq)``) has ``sigma_min <= SINGULAR sigma_max`` over its ``min(k, nq)`` values.

    From the eigenvalues of ``A = D^T D`` (or ``D D^T`` when ``D`` is wide), the squared singular
    values: 0.6 of an SVD's time over 100,000 targets. Their rounding (``eps lambda_max``) is ten
    orders below the test's ``SINGULAR^2 lambda_max``.
    """
    if not D.shape[1] or not D.shape[2]:
        return np.zeros(len(D), dtype=bool)
    G = A if D.shape[1] >= D.shape[2] else D @ np.transpose(D, (0, 2, 1))
    lam = np.linalg.eigvalsh(G)
    return np.maximum(lam[:, 0], 0.0) <= SINGULAR**2 * lam[:, -1]


def _trial_steps(
    A: np.ndarray,
    g: np.ndarray,
    mu: np.ndarray,
    z: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    bounded: bool,
    eye: np.ndarray,
) -> np.ndarray:
    """Each target's damped step inside the box (``_trial_step`` of the solver, for a batch)."""
    v = np.linalg.solve(A + mu[:, None, None] * eye, -g[:, :, None])[:, :, 0]
    if not bounded:
        return z + v
    active = ((z <= lo) & (g > 0)) | ((z >= hi) & (g < 0))
    t = z + v
    hard = np.flatnonzero(active.any(axis=1) | ((t < lo) | (t > hi)).any(axis=1))
    if hard.size:  # a bound in the way: the solver's own active-set iteration, for all of them at once
        v[hard] = bounded_steps(A[hard], g[hard], mu[hard], z[hard], lo, hi, active[hard])
    return np.clip(z + v, lo, hi)


def bounded_steps(
    A: np.ndarray, g: np.ndarray, mu: np.ndarray, z: np.ndarray, lo: np.ndarray, hi: np.ndarray, active: np.ndarray
) -> np.ndarray:
    """The solver's ``_bounded_step`` of each target (rows of ``g``, ``z``, ``active``; ``A`` ``(k, n, n)``).

    The same active-set passes, in lockstep: in each pass the targets still crossing a bound are
    grouped by their set of free variables, and each group's reduced systems ``A_ff + mu I`` go to
    one batched LAPACK solve (the same ``gesv`` per system as the one-target routine, and the same
    products for the held moves: the steps are the routine's to the bit, ``tests/test_compensate.py``).
    """
    k, n = z.shape
    v = np.zeros((k, n))
    held = active.copy()
    live = np.arange(k)
    weights = 1 << np.arange(n)
    for sweep in range(n + 1):
        live = live[~held[live].all(axis=1)]
        if not live.size:
            break
        keys = (~held[live]).astype(np.int64) @ weights
        for key in np.unique(keys):
            idx = live[keys == key]
            free = (key & weights) != 0
            fi, hd = np.flatnonzero(free), np.flatnonzero(~free)
            Ai = A[idx]
            B, x = Ai[:, fi[:, None], hd], v[idx][:, hd]
            if sweep:  # held moves: the routine's matrix-vector product, target by target, on fresh copies
                # (BLAS rounds a product of views at other alignments differently in the last bit)
                moves = np.stack([B[j].copy() @ x[j].copy() for j in range(idx.size)])
            else:  # only the active variables are held, at zero moves
                moves = np.zeros((idx.size, fi.size))
            rhs = -g[idx][:, fi] - moves
            Af = Ai[:, fi[:, None], fi] + mu[idx, None, None] * np.eye(fi.size)
            v[idx[:, None], fi] = np.linalg.solve(Af, rhs[:, :, None])[:, :, 0]
        t = z[live] + v[live]
        cross = ~held[live] & ((t < lo) | (t > hi))
        moving = cross.any(axis=1)
        rows, cols = np.nonzero(cross)
        tr = t[rows, cols]
        v[live[rows], cols] = np.where(tr < lo[cols], lo[cols], hi[cols]) - z[live[rows], cols]
        held[live[rows], cols] = True
        live = live[moving]
    return v


def limits_batch(ik: InverseKinematics, q: np.ndarray, outside: bool = False) -> tuple[tuple[str, ...], ...]:
    """:meth:`InverseKinematics.limits` of each configuration of ``q`` (the descriptions only where needed)."""
    q = np.atleast_2d(q)
    lo, hi = ik.lower, ik.upper
    slack_lo, slack_hi = 1e-12 * (1.0 + np.abs(lo)), 1e-12 * (1.0 + np.abs(hi))
    if outside:
        flagged = (q < lo - slack_lo) | (q > hi + slack_hi)
    else:
        flagged = (q <= lo + slack_lo) | (q >= hi - slack_hi)
    rows = flagged.any(axis=1)
    out: list[tuple[str, ...]] = [()] * len(q)
    for k in np.flatnonzero(rows):
        out[k] = ik.limits(q[k], outside)
    return tuple(out)
