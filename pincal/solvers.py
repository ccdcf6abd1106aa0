"""Least-squares solvers: Levenberg-Marquardt (eq. (7)) and a bounded trust-region solve.

Both minimise ``F(x) = 1/2 |r(x)|^2`` over the free parameters, in scaled variables
``z = x / s`` (``s`` = 1 for metres, ``1/L`` for radians) so that the identity in eq. (7) weighs
metres and radians alike.

Levenberg-Marquardt (``method="lm"``), eq. (7): at iteration k solve
``(J_k^T J_k + mu_k I) v_k = -J_k^T r_k`` (the paper's ``J^T e = (J^T J + mu I) v`` with
``e = -r``). Damping schedule (Nielsen 1999; Madsen, Nielsen and Tingleff 2004, Alg. 3.16):
``mu_0 = 1e-9 * max diag(J^T J)`` (Gauss-Newton in practice: a calibration starts near its
optimum, and the schedule raises mu at once if it does not; a larger mu_0 lets the damping
dominate the weakest identifiable directions, whose curvature is 1e-6 of the largest on real
data, and convergence along them crawls: 12 instead of 5 iterations on FIGAROH's TIAGo
placements, 7 instead of 5 on the paper problem); gain ratio
``rho = (F(x) - F(x+v)) / (L(0) - L(v))`` with
the linear model ``L``; if ``rho > 0`` the step is taken and ``mu <- mu * max(1/3, 1 -
(2 rho - 1)^3)``, ``nu <- 2``, else ``mu <- mu * nu``, ``nu <- 2 nu``. Bounds, if any, are
honoured with an active set: variables on a bound whose descent direction leaves the box are
held, the step is solved for the others and projected onto the box. Robust losses need ``trf``.

Trust region (``method="trf"``): :func:`scipy.optimize.least_squares` with the exact Jacobian,
bounds, ``x_scale = s`` and an optional robust loss (``huber``, ``soft_l1``, ``cauchy``).

A solve is ``converged`` only when a tolerance test ended it; hitting the iteration cap or a
stall (no acceptable step with a huge damping) is reported as not converged.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.optimize

from pincal.exceptions import UsageError

Fun = Callable[[np.ndarray, bool], tuple[np.ndarray, np.ndarray | None]]
LOSSES = ("linear", "huber", "soft_l1", "cauchy")
METHODS = ("lm", "trf")
_TAU = 1e-9  # initial damping relative to max diag(J^T J)


@dataclass(frozen=True)
class SolverResult:
    """Outcome of a solve.

    Attributes:
        x: Solution.
        cost: ``1/2 |r|^2`` at ``x`` (robust cost for robust losses).
        iterations: Iterations (LM) or Jacobian evaluations (trf).
        evaluations: Residual evaluations.
        converged: Whether a tolerance test ended the solve.
        status: Why it stopped.
        seconds: Wall time [s].
        method: ``lm`` or ``trf``.
    """

    x: np.ndarray
    cost: float
    iterations: int
    evaluations: int
    converged: bool
    status: str
    seconds: float
    method: str

    def __post_init__(self) -> None:
        x = np.array(self.x, dtype=float)
        x.setflags(write=False)
        object.__setattr__(self, "x", x)


def _bounded_step(
    A: np.ndarray, g: np.ndarray, mu: float, z: np.ndarray, lo: np.ndarray, hi: np.ndarray, active: np.ndarray
) -> np.ndarray:
    """Damped step ``(A + mu I) v = -g`` with the ``active`` variables held and the box kept.

    A variable the step would carry across its bound is stopped on it, and the step is solved
    again for the others with that move fixed (until no variable crosses): clipping the full
    step instead can turn it uphill, and LM then rejects step after step, raising mu, until the
    step is too short to reach the bound (measured: 24 instead of 5 iterations on 60,000 poses).
    """
    n = z.size
    v = np.zeros(n)
    held = active.copy()
    for _ in range(n + 1):
        free = ~held
        if not free.any():
            break
        Af = A[np.ix_(free, free)]
        rhs = -g[free] - A[np.ix_(free, held)] @ v[held]
        v[free] = scipy.linalg.solve(Af + mu * np.eye(Af.shape[0]), rhs, assume_a="pos")
        t = z + v
        cross = free & ((t < lo) | (t > hi))
        if not cross.any():
            break
        v[cross] = np.where(t[cross] < lo[cross], lo[cross], hi[cross]) - z[cross]
        held |= cross
    return v


def levenberg_marquardt(
    fun: Fun,
    x0: np.ndarray,
    scale: np.ndarray,
    lower: np.ndarray | None = None,
    upper: np.ndarray | None = None,
    max_iterations: int = 100,
    gtol: float = 1e-12,
    xtol: float = 1e-12,
    ftol: float = 1e-10,
    min_damping: float = 0.0,
) -> SolverResult:
    """Levenberg-Marquardt as in eq. (7), damping schedule in the module docstring.

    ``min_damping`` keeps ``mu >= min_damping * max diag(J_0^T J_0)``: for problems whose
    ``J^T J`` is singular by construction (redundant inverse kinematics), so that the damped
    system stays well above rounding however long the solve.
    """
    t0 = time.perf_counter()
    n = x0.size
    lo = np.full(n, -np.inf) if lower is None else lower / scale
    hi = np.full(n, np.inf) if upper is None else upper / scale
    z = np.clip(x0 / scale, lo, hi)
    r, J = fun(z * scale, True)
    assert J is not None
    Jz = J * scale[None, :]
    F = 0.5 * float(r @ r)
    A = Jz.T @ Jz
    g = Jz.T @ r
    mu = _TAU * max(float(np.max(np.diag(A))) if n else 1.0, 1e-300)
    mu_min = min_damping * mu / _TAU
    nu = 2.0
    evals, status, converged = 1, "max_iterations", False
    it = 0
    for it in range(1, max_iterations + 1):  # noqa: B007 -- the count is reported
        pg = z - np.clip(z - g, lo, hi)  # projected gradient (= g without active bounds)
        if np.max(np.abs(pg), initial=0.0) <= gtol * max(1.0, F):
            status, converged = "gradient", True
            break
        # Active set: variables on a bound whose descent direction leaves the box do not move;
        # the step is solved for the others (a plain projection of the full step stalls).
        active = ((z <= lo) & (g > 0)) | ((z >= hi) & (g < 0))
        v = _bounded_step(A, g, mu, z, lo, hi, active)
        z_new = np.clip(z + v, lo, hi)
        v = z_new - z
        if np.linalg.norm(v) <= xtol * (np.linalg.norm(z) + xtol):
            status, converged = "step", True
            break
        # The Jacobian comes with the trial residual: one kinematics pass per trial, reused if
        # the step is accepted (steps are rarely rejected).
        r_new, J_new = fun(z_new * scale, True)
        evals += 1
        F_new = 0.5 * float(r_new @ r_new)
        lin = r + Jz @ v
        predicted = F - 0.5 * float(lin @ lin)
        rho = (F - F_new) / predicted if predicted > 0 else -1.0
        if rho > 0:
            small = F - F_new <= ftol * F
            z, r, J = z_new, r_new, J_new
            assert J is not None
            Jz = J * scale[None, :]
            F = 0.5 * float(r @ r)
            A = Jz.T @ Jz
            g = Jz.T @ r
            mu = max(mu * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), mu_min)
            nu = 2.0
            if small:
                status, converged = "cost", True
                break
        else:
            mu *= nu
            nu *= 2.0
            if mu > 1e20 * max(1.0, float(np.max(np.diag(A)))):
                status = "stalled"
                break
    return SolverResult(z * scale, F, it, evals, converged, status, time.perf_counter() - t0, "lm")


def trust_region(
    fun: Fun,
    x0: np.ndarray,
    scale: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    loss: str = "linear",
    f_scale: float = 1.0,
    max_iterations: int = 100,
    tol: float = 1e-15,
) -> SolverResult:
    """Bounded trust-region reflective solve (scipy ``least_squares(method="trf")``)."""
    t0 = time.perf_counter()
    cache: dict[str, np.ndarray] = {}
    counts = {"f": 0}

    def res(x: np.ndarray) -> np.ndarray:
        r, J = fun(x, True)
        counts["f"] += 1
        cache["x"], cache["J"] = x.copy(), J  # type: ignore[assignment]
        return r

    def jac(x: np.ndarray) -> np.ndarray:
        if "x" in cache and np.array_equal(cache["x"], x):
            return cache["J"]
        _, J = fun(x, True)
        return J  # type: ignore[return-value]

    x0 = np.clip(x0, lower, upper)
    sol = scipy.optimize.least_squares(
        res,
        x0,
        jac=jac,
        bounds=(lower, upper),
        method="trf",
        x_scale=scale,
        loss=loss,
        f_scale=f_scale,
        max_nfev=max_iterations,
        xtol=tol,
        ftol=tol,
        gtol=tol,
    )
    reasons = {
        -1: "improper input",
        0: "max_iterations",
        1: "gradient",
        2: "cost",
        3: "step",
        4: "cost and step",
    }
    return SolverResult(
        sol.x,
        float(sol.cost),
        int(sol.njev or 0),
        counts["f"],
        sol.status > 0,
        reasons.get(sol.status, str(sol.status)),
        time.perf_counter() - t0,
        "trf",
    )


def solve(
    fun: Fun,
    x0: np.ndarray,
    scale: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    method: str = "auto",
    loss: str = "linear",
    f_scale: float = 1e-3,
    max_iterations: int = 100,
) -> SolverResult:
    """Solve with ``method``.

    ``auto`` is Levenberg-Marquardt (with the active-set bounds, if any) for the plain loss, and
    the trust-region solve for a robust loss: on bound-limited problems LM reaches the
    noise-free optimum to ~1e-13 m where trf stalls near 1e-9 m (measured on the paper preset).

    Raises:
        UsageError: Unknown method or loss, or a robust loss with ``lm``.
    """
    if loss not in LOSSES:
        raise UsageError(f"unknown loss {loss!r}: expected one of {', '.join(LOSSES)}")
    if method == "auto":
        method = "trf" if loss != "linear" else "lm"
    if method == "lm":
        if loss != "linear":
            raise UsageError(f"loss {loss!r} needs method 'trf'; 'lm' minimises plain squares")
        return levenberg_marquardt(fun, x0, scale, lower, upper, max_iterations)
    if method == "trf":
        return trust_region(fun, x0, scale, lower, upper, loss, f_scale, max_iterations)
    raise UsageError(f"unknown method {method!r}: expected auto, {', '.join(METHODS)}")
