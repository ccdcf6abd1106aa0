"""The least-squares solvers: one suite run against Levenberg-Marquardt and the trust region."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import lsq_linear

from pincal.estimation.solvers import bounded_minimum, solve
from pincal.exceptions import UsageError

METHODS = ["lm", "trf"]


def _linear(A, b):
    def fun(x, jac):
        return A @ x - b, (A if jac else None)

    return fun


def _solve_linear(A, b, method, scale=None):
    n = A.shape[1]
    inf = np.full(n, np.inf)
    return solve(_linear(A, b), np.zeros(n), np.ones(n) if scale is None else scale, -inf, inf, method)


def _rosenbrock(x, jac):
    r = np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]])
    J = np.array([[-20.0 * x[0], 10.0], [-1.0, 0.0]]) if jac else None
    return r, J


@pytest.mark.parametrize("method", METHODS)
def test_linear_problem_reaches_the_least_squares_solution(method):
    """A linear, well-posed problem: the solver returns numpy's least-squares solution."""
    rng = np.random.default_rng(0)
    A, b = rng.normal(size=(30, 5)), rng.normal(size=30)
    sol = _solve_linear(A, b, method)
    expected = np.linalg.lstsq(A, b, rcond=None)[0]
    assert sol.converged
    assert np.abs(sol.x - expected).max() < 1e-8
    assert sol.cost == pytest.approx(0.5 * np.sum((A @ expected - b) ** 2), rel=1e-10)


@pytest.mark.parametrize("method", METHODS)
def test_nonlinear_problem_converges_to_its_minimum(method):
    """Rosenbrock's residuals from (-1.2, 1): the minimum (1, 1) at zero cost."""
    inf = np.full(2, np.inf)
    sol = solve(_rosenbrock, np.array([-1.2, 1.0]), np.ones(2), -inf, inf, method)
    assert sol.converged and np.abs(sol.x - 1.0).max() < 1e-7 and sol.cost < 1e-14


@pytest.mark.parametrize("method", METHODS)
def test_bounds_are_honoured_at_the_constrained_optimum(method):
    """With active bounds the solver returns scipy's bounded linear least-squares solution."""
    rng = np.random.default_rng(1)
    A, b = rng.normal(size=(40, 6)), rng.normal(size=40) * 3
    lo, hi = np.full(6, -0.2), np.full(6, 0.2)
    expected = lsq_linear(A, b, bounds=(lo, hi), tol=1e-14).x
    assert np.any(np.isclose(np.abs(expected), 0.2))  # some bounds are active
    sol = solve(_linear(A, b), np.zeros(6), np.ones(6), lo, hi, method)
    assert np.all(sol.x >= lo - 1e-15) and np.all(sol.x <= hi + 1e-15)
    tol = 1e-9 if method == "lm" else 1e-6  # trf is an interior method: it stops short of a bound
    assert np.abs(sol.x - expected).max() < tol


@pytest.mark.parametrize("method", METHODS)
def test_iteration_cap_is_reported_as_not_converged(method):
    """Stopping at the cap is never called convergence."""
    inf = np.full(2, np.inf)
    sol = solve(_rosenbrock, np.array([-1.2, 1.0]), np.ones(2), -inf, inf, method, max_iterations=2)
    assert not sol.converged and sol.method == method


@pytest.mark.parametrize("method", METHODS)
def test_scaling_does_not_change_the_optimum(method):
    """Scaled variables (metres vs radians) change the path, not the solution."""
    rng = np.random.default_rng(2)
    A, b = rng.normal(size=(20, 4)), rng.normal(size=20)
    a = _solve_linear(A, b, method)
    c = _solve_linear(A, b, method, scale=np.array([1.0, 10.0, 0.1, 3.0]))
    assert np.abs(a.x - c.x).max() < 1e-8


def test_robust_loss_needs_trf_and_unknown_names_are_refused():
    """A robust loss with LM, or an unknown method or loss, is a usage error naming the valid ones."""
    inf = np.full(2, np.inf)
    with pytest.raises(UsageError, match="loss 'huber' needs method 'trf'"):
        solve(_rosenbrock, np.zeros(2), np.ones(2), -inf, inf, "lm", "huber")
    with pytest.raises(UsageError, match="unknown method 'newton': expected auto, lm, trf"):
        solve(_rosenbrock, np.zeros(2), np.ones(2), -inf, inf, "newton")
    with pytest.raises(UsageError, match="unknown loss 'l0'"):
        solve(_rosenbrock, np.zeros(2), np.ones(2), -inf, inf, "trf", "l0")


def test_lm_stops_when_rounding_is_all_that_is_left(linkage):
    """On a noisy paper problem LM stops as soon as a step can only gain rounding noise.

    The optimum is the one LM reaches without the test (same cost to 1e-12 relative), in fewer
    evaluations, none of which is a rejected step.
    """
    from pincal.estimation.problem import Problem
    from pincal.estimation.solvers import levenberg_marquardt
    from pincal.kinds.pose_block import PoseBlock
    from pincal.kinds.pose_set import simulate_pose_set
    from pincal.model.calibration_model import CalibrationModel
    from pincal.model.paper_data import PAPER_UPDATED
    from pincal.model.presets import paper_preset
    from pincal.simulation.synthetic import sample_configurations

    model = CalibrationModel(linkage, paper_preset(linkage).with_bounds(1.0, 3.0, {"dh", "hayati", "base"}))
    ps = model.parameters
    rng = np.random.default_rng(0)
    poses = simulate_pose_set(
        model, ps.values(PAPER_UPDATED), sample_configurations(model, 3000, rng), rng, 3.5e-4, 3.5e-3
    )
    cols = np.array([ps.index(n) for n in ps.names if ps[n].free and n not in ("Y", "d3p")])
    fun = Problem(ps, [PoseBlock(model, poses)], model.length).function(cols, ps.nominal)
    scale = np.array([1.0 if ps.parameters[i].unit == "m" else 1.0 / model.length for i in cols])
    args = (fun, ps.nominal[cols], scale, ps.lower[cols], ps.upper[cols], 50)
    stop = levenberg_marquardt(*args)
    grind = levenberg_marquardt(*args, ftol_rounding=0.0, ftol=0.0)
    assert stop.converged and stop.status == "cost"
    assert stop.evaluations <= stop.iterations < grind.iterations
    assert abs(stop.cost - grind.cost) <= 1e-12 * grind.cost
    assert np.abs(stop.x - grind.x).max() < 1e-9


def _case(robot, preset, n, seed=0):
    """A pose block of ``n`` simulated poses, its free columns, its solver function and scale."""
    from pincal.estimation.identifiability import scale_columns
    from pincal.estimation.problem import Problem
    from pincal.kinds.pose_block import PoseBlock
    from pincal.kinds.pose_set import simulate_pose_set
    from pincal.model.calibration_model import CalibrationModel
    from pincal.model.presets import make_preset
    from pincal.simulation.synthetic import perturb_parameters, sample_configurations

    model = CalibrationModel(robot, make_preset(preset, robot))
    ps = model.parameters
    rng = np.random.default_rng(seed)
    truth = perturb_parameters(ps, rng, 1e-3, 2e-3)
    poses = simulate_pose_set(model, truth, sample_configurations(model, n, rng), rng, 1e-4, 1e-3)
    block = PoseBlock(model, poses)
    cols = np.flatnonzero(ps.free_mask)
    fun = Problem(ps, [block], model.length).function(cols, ps.nominal)
    scale = 1.0 / scale_columns(ps, tuple(ps.names[i] for i in cols), model.length)
    return block, cols, fun, scale, ps


def test_a_subclass_with_its_own_rows_is_solved_on_them(linkage):
    """A pose block whose ``evaluate`` weighs its rows otherwise is solved on those rows, not the plain ones."""
    from pincal.calibration.identify import calibrate
    from pincal.estimation.problem import Rows
    from pincal.kinds.pose_block import PoseBlock

    block, _, _, _, _ = _case(linkage, "paper", 60)
    calls = []

    class Weighted(PoseBlock):
        def evaluate(self, theta, columns, jacobian=True, kinematic=False):
            calls.append(jacobian)
            rows = super().evaluate(theta, columns, jacobian, kinematic)
            w = np.ones(rows.residual.size)
            w[:30] = 100.0  # the first five poses weigh 100 times more
            return Rows(rows.residual * w, None if rows.jacobian is None else rows.jacobian * w[:, None])

    weighted = calibrate(block.model, Weighted(block.model, block.poses))
    plain = calibrate(block.model, block)
    assert calls and weighted.solver.evaluations <= sum(calls)
    assert np.abs(weighted.values - plain.values).max() > 1e-5  # another optimum: its own rows were solved


@pytest.mark.filterwarnings("ignore:overflow:RuntimeWarning", "ignore:invalid value:RuntimeWarning")
def test_a_start_that_is_not_finite_is_never_converged(linkage):
    """A start whose cost is NaN or overflows ends without 'converged' (never at inf or NaN)."""
    from pincal.estimation.solvers import levenberg_marquardt

    _, cols, fun, scale, ps = _case(linkage, "paper", 60)
    for bad in (np.nan, 1e155):
        x0 = ps.nominal[cols].copy()
        x0[0] = bad
        assert not levenberg_marquardt(fun, x0, scale, None, None, 20).converged


def test_a_loop_that_ends_at_its_start_reports_the_point_it_evaluated(linkage):
    """Stopped at the start, the solution is the start itself, not its round trip through the scale."""
    from pincal.estimation.solvers import levenberg_marquardt

    _, cols, fun, scale, ps = _case(linkage, "paper", 60)
    x0 = ps.nominal[cols]
    scale = scale * 3.0  # (x0 / s) s is not x0 in some entries
    assert not np.array_equal((x0 / scale) * scale, x0)
    sol = levenberg_marquardt(fun, x0, scale, None, None, 100, gtol=1e30)
    assert sol.status == "gradient" and sol.iterations == 1
    np.testing.assert_array_equal(sol.x, x0)


@settings(max_examples=200, deadline=None)
@given(
    centre=st.floats(-50, 50),
    width=st.floats(1e-3, 100),
    shape=st.sampled_from(["quadratic", "quartic", "abs", "nll", "flat", "edge"]),
    xatol=st.sampled_from([1e-6, 1e-5, 1e-3]),
)
def test_bounded_minimum_is_scipys_bounded_brent_to_the_bit(centre, width, shape, xatol):
    """bounded_minimum takes every step of scipy's minimize_scalar(method="bounded"): the same x."""
    from scipy.optimize import minimize_scalar

    lo, hi = centre - width, centre + 0.7 * width
    c = np.linspace(-1, 1, 7)
    lam = np.exp(np.linspace(-3, 3, 7))
    functions = {
        "quadratic": lambda x: (x - centre - 0.1 * width) ** 2,
        "quartic": lambda x: (x - centre) ** 4 - (x - centre) ** 2,
        "abs": lambda x: abs(x - centre - 0.3 * width),
        "nll": lambda x: float(
            0.5 * np.sum(np.log(1e-6 + np.exp(x / 10) / lam) + c**2 / (1e-6 + np.exp(x / 10) / lam))
        ),
        "flat": lambda x: 1.0,
        "edge": lambda x: x,
    }
    f = functions[shape]
    ref = minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": xatol}).x
    assert bounded_minimum(f, lo, hi, xatol=xatol) == ref
