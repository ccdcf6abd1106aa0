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

Stopping (LM), each a documented tolerance, so that no evaluation is spent in rounding noise
and the iteration count does not depend on the order of floating-point sums (BLAS threads):

* ``gradient``: the projected gradient (the gradient without the components a bound blocks) is
  below ``gtol * max(1, F)``;
* ``step``: the step is below ``xtol * (|z| + xtol)``;
* ``cost``: an accepted step lowered ``F`` by less than ``ftol * F``, or the next
  Gauss-Newton-like step (no rejection streak) *predicts* a decrease below
  ``ftol_rounding * F`` (1e-13: what rounding lets one measure of a cost summed over
  thousands of rows) -- it is not evaluated. The predicted decrease ``L(0) - L(v)`` is computed
  as ``-g.v - v.A.v / 2``, not as a difference of two costs, which cancels to noise near the
  optimum (measured: 8 of 12 evaluations rejected in noise on 60,000 poses before this test).

A solve is ``converged`` only when a tolerance test ended it; hitting the iteration cap or a
stall (no acceptable step with a huge damping) is reported as not converged.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pincal.exceptions import UsageError
from pincal.geometry.linalg import Normal, gram
from pincal.io.display import html_repr, short_repr
from pincal.io.progress import detail

log = logging.getLogger(__name__)

#: ``x -> (r, J)``; ``J`` may be the rows' streamed reductions (:class:`~pincal.geometry.linalg.Normal`)
#: for Levenberg-Marquardt, which needs only ``J^T J`` and ``J^T r``; the trust region needs ``J``.
Fun = Callable[[np.ndarray, bool], tuple[np.ndarray, np.ndarray | Normal | None]]

LOSSES = ("linear", "huber", "soft_l1", "cauchy")
METHODS = ("lm", "trf")
_TAU = 1e-9  # initial damping relative to max diag(J^T J)
#: Relative cost decrease below which a step is rounding noise: ~500 times the double epsilon.
FTOL_ROUNDING = 1e-13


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

    __repr__ = short_repr
    _repr_html_ = html_repr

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
    if not active.any():  # the common case: no bound active, one plain solve (the loop's first pass)
        v = np.linalg.solve(A + mu * np.eye(n), -g)
        t = z + v
        if not ((t < lo) | (t > hi)).any():
            return v
    v = np.zeros(n)
    held = active.copy()
    for _ in range(n + 1):
        free = ~held
        if not free.any():
            break
        Af = A[np.ix_(free, free)]
        rhs = -g[free] - A[np.ix_(free, held)] @ v[held]
        # numpy's LU, not scipy's Cholesky: the n x n system is tiny, and importing scipy.linalg
        # would cost a short command more than all its solves
        v[free] = np.linalg.solve(Af + mu * np.eye(Af.shape[0]), rhs)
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
    ftol_rounding: float = FTOL_ROUNDING,
    min_damping: float = 0.0,
) -> SolverResult:
    """Levenberg-Marquardt as in eq. (7), damping schedule and stopping tests in the module docstring.

    Args:
        fun: ``x -> (r, J)``.
        x0: Start [m, rad].
        scale: Variable scale ``s`` (``z = x / s``).
        lower: Lower bounds, or None.
        upper: Upper bounds, or None.
        max_iterations: Iteration cap.
        gtol: Projected-gradient tolerance ("gradient").
        xtol: Step tolerance ("step").
        ftol: Relative decrease of an accepted step ("cost").
        ftol_rounding: Relative predicted decrease that rounding cannot resolve ("cost").
        min_damping: Keep ``mu >= min_damping * max diag(J_0^T J_0)``, for ``J^T J`` singular by
            construction (redundant inverse kinematics): the damped system stays above rounding.
    """
    t0 = time.perf_counter()
    n = x0.size
    box = _box(x0, scale, lower, upper)
    lo, hi, bounded = box.lo, box.hi, box.bounded
    here = _Linear.at(fun, box.z0, scale, box.x_start)
    mu = _TAU * max(float(np.max(np.diag(here.A))) if n else 1.0, 1e-300)
    mu_min = min_damping * mu / _TAU
    nu = 2.0
    evals, status, converged = 1, "max_iterations", False
    it = 0
    for it in range(1, max_iterations + 1):
        # the projected gradient: g, without the components a bound blocks (at a bound, descending
        # out of the box); not z - clip(z - g), which a far-away optimum (a huge g, rows whitened
        # by a tiny noise) shrinks to the distance to the bounds and so "converges" at the start
        g = here.g
        pg = np.where(((here.z <= lo) & (g > 0)) | ((here.z >= hi) & (g < 0)), 0.0, g)
        if np.max(np.abs(pg), initial=0.0) <= gtol * max(1.0, here.F) and np.isfinite(here.F):  # (inf: not done)
            status, converged = "gradient", True
            break
        z_new, predicted = _trial_step(here, mu, lo, hi, bounded)
        if np.linalg.norm(z_new - here.z) <= xtol * (np.linalg.norm(here.z) + xtol):
            status, converged = "step", True
            break
        if nu == 2.0 and abs(predicted) <= ftol_rounding * here.F:  # below rounding: done, not evaluated
            status, converged = "cost", True
            break
        trial, rho = here, -1.0  # a step the model itself says goes uphill (bounds cut it): not evaluated
        if predicted > 0:  # the Jacobian comes with the trial residual (one kinematics pass)
            trial, evals = _Linear.at(fun, z_new, scale), evals + 1
            rho = (here.F - trial.F) / predicted
        log.debug(_TRACE, it, here.F, trial.F, predicted, rho, mu)
        detail("iteration %d, cost %.4g", it, here.F)
        if rho > 0:
            small = here.F - trial.F <= ftol * here.F
            here = trial
            mu, nu = max(mu * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), mu_min), 2.0
            if small:
                status, converged = "cost", True
                break
        else:
            mu, nu = mu * nu, 2.0 * nu
            if mu > 1e20 * max(1.0, float(np.max(np.diag(here.A)))):
                status = "stalled"
                break
    return SolverResult(here.x, here.F, it, evals, converged, status, time.perf_counter() - t0, "lm")


_TRACE = "LM %d: cost %.17e -> %.17e, predicted %.3e, rho %.3g, mu %.3g"


@dataclass(frozen=True)
class _Box:
    """Where a solve starts and its bounds, in scaled variables ``z = x / scale``.

    Attributes:
        x_start: The start, clipped to the bounds: evaluated as it is (not as ``z0 * scale``).
        z0: ``x_start / scale``.
        lo, hi: Scaled bounds (``+-inf`` where there is none).
        bounded: Whether any bound is finite.
    """

    x_start: np.ndarray
    z0: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    bounded: bool


def _box(x0: np.ndarray, scale: np.ndarray, lower: np.ndarray | None, upper: np.ndarray | None) -> _Box:
    """The solve's start and scaled bounds.

    The start is evaluated where it is (clipped to the bounds), not at its round trip ``(x0 / s) s``.
    """
    n = x0.size
    lo = np.full(n, -np.inf) if lower is None else lower / scale
    hi = np.full(n, np.inf) if upper is None else upper / scale
    x_start = np.clip(x0, -np.inf if lower is None else lower, np.inf if upper is None else upper)
    return _Box(x_start, x_start / scale, lo, hi, bool(np.isfinite(lo).any() or np.isfinite(hi).any()))


def _trial_step(
    here: _Linear, mu: float, lo: np.ndarray, hi: np.ndarray, bounded: bool = True
) -> tuple[np.ndarray, float]:
    """The damped step from ``here`` inside the box, and the decrease its linear model predicts.

    Active set: variables on a bound whose descent direction leaves the box do not move; the
    step is solved for the others (a plain projection of the full step stalls). The predicted
    decrease ``L(0) - L(v) = -g.v - v.A.v / 2`` comes from g and A, not as a difference of two
    costs (which cancels to rounding noise near the optimum).
    """
    z, g, A = here.z, here.g, here.A
    if not bounded:  # no finite bound: no active set, nothing to clip
        v = np.linalg.solve(A + mu * np.eye(z.size), -g)
        return z + v, float(-(g @ v) - 0.5 * (v @ A @ v))
    active = ((z <= lo) & (g > 0)) | ((z >= hi) & (g < 0))
    z_new = np.clip(z + _bounded_step(A, g, mu, z, lo, hi, active), lo, hi)
    v = z_new - z
    return z_new, float(-(g @ v) - 0.5 * (v @ A @ v))


@dataclass(frozen=True)
class _Linear:
    """The residual's linearisation at ``z`` (scaled variables): cost, normal matrix, gradient."""

    z: np.ndarray
    x: np.ndarray  # the point evaluated (the start, or z * scale)
    F: float
    A: np.ndarray
    g: np.ndarray

    @classmethod
    def at(cls, fun: Fun, z: np.ndarray, scale: np.ndarray, x: np.ndarray | None = None) -> _Linear:
        x = z * scale if x is None else x
        r, J = fun(x, True)
        assert J is not None
        A, g = gram(J, r, scale)  # of J diag(scale), without that scaled copy of J
        return cls(z, x, 0.5 * float(r @ r), A, g)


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
    import scipy.optimize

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


def bounded_minimum(
    f: Callable[[float], float], lo: float, hi: float, xatol: float = 1e-5, maxiter: int = 500
) -> float:
    """The minimiser of a scalar ``f`` on ``[lo, hi]``: Brent's bounded method (``fminbound``).

    Step for step the algorithm of ``scipy.optimize.minimize_scalar(method="bounded")`` (scipy,
    BSD-3-Clause; golden-section steps and parabolic fits, the same tolerances, the same
    arithmetic), so that its result is scipy's to the bit, without importing ``scipy.optimize``
    (0.4 s, a tenth of a small calibration). ``tests/test_solvers.py`` checks the equality.
    """
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
        raise ValueError(f"bounded_minimum: need finite lo <= hi, got [{lo}, {hi}]")
    sqrt_eps = math.sqrt(2.2e-16)
    golden_mean = 0.5 * (3.0 - math.sqrt(5.0))
    a, b = lo, hi
    fulc = a + golden_mean * (b - a)
    nfc, xf = fulc, fulc
    rat = e = 0.0
    x = xf
    fx = f(x)
    num = 1
    ffulc = fnfc = fx
    xm = 0.5 * (a + b)
    tol1 = sqrt_eps * abs(xf) + xatol / 3.0
    tol2 = 2.0 * tol1
    while abs(xf - xm) > (tol2 - 0.5 * (b - a)):
        golden = True
        if abs(e) > tol1:  # a parabolic fit
            golden = False
            r = (xf - nfc) * (fx - ffulc)
            q = (xf - fulc) * (fx - fnfc)
            p = (xf - fulc) * q - (xf - nfc) * r
            q = 2.0 * (q - r)
            if q > 0.0:
                p = -p
            q = abs(q)
            r = e
            e = rat
            if abs(p) < abs(0.5 * q * r) and p > q * (a - xf) and p < q * (b - xf):  # the parabola is acceptable
                rat = (p + 0.0) / q
                x = xf + rat
                if (x - a) < tol2 or (b - x) < tol2:
                    rat = tol1 * (_sign(xm - xf) + (xm - xf == 0))
            else:
                golden = True
        if golden:  # a golden-section step
            e = a - xf if xf >= xm else b - xf
            rat = golden_mean * e
        x = xf + (_sign(rat) + (rat == 0)) * max(abs(rat), tol1)
        fu = f(x)
        num += 1
        if fu <= fx:
            if x >= xf:
                a = xf
            else:
                b = xf
            fulc, ffulc = nfc, fnfc
            nfc, fnfc = xf, fx
            xf, fx = x, fu
        else:
            if x < xf:
                a = x
            else:
                b = x
            if fu <= fnfc or nfc == xf:
                fulc, ffulc = nfc, fnfc
                nfc, fnfc = x, fu
            elif fu <= ffulc or fulc == xf or fulc == nfc:
                fulc, ffulc = x, fu
        xm = 0.5 * (a + b)
        tol1 = sqrt_eps * abs(xf) + xatol / 3.0
        tol2 = 2.0 * tol1
        if num >= maxiter:
            break
    return xf


def _sign(x: float) -> float:
    return float(np.sign(x))
