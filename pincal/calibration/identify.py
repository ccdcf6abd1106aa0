"""Calibration: identifiability check, solve, uncertainty and error statistics (sections 3, 5, 6).

:func:`calibrate` runs the identification of section 5 on one pose set and scores the result
on an optional verification set (section 6), in named steps:

1. :func:`analyse_problem` -- residuals and the exact Jacobian at the nominal values, and the
   identifiability of the free parameters (:mod:`pincal.estimation.identifiability`); a rank-deficient
   set is never solved silently: a minimal set of parameters is fixed with a note naming each
   one and its dependent group, or, with ``strict``, the solve is refused;
   :func:`check_data` -- joints that never move named, and data that cannot determine the
   result said so (with a nominal-tolerance prior: :mod:`pincal.calibration.excitation`);
2. :func:`solve_problem` -- least squares (:mod:`pincal.estimation.solvers`) on the identifiable
   parameters over the stacked residual blocks (:mod:`pincal.kinds`: the measurement rows
   and the Gaussian priors' rows ``sigma_noise * (theta - mean) / std``);
3. :func:`release_stuck_groups` -- fixed group members released when fixing them pushed a
   partner onto a bound;
4. :func:`workspace_resolve` -- optionally, the empirical-Bayes workspace prior
   (:mod:`pincal.calibration.workspace_prior`) as one more block, and a second solve;
5. :func:`uncertainty_of` -- standard deviations and correlations (:mod:`pincal.estimation.uncertainty`)
   and bound hits;
6. :func:`statistics` -- RMS errors before and after (DESIGN's metrics), and with several
   measurement kinds :func:`block_statistics`, each block's RMS in its own unit (m or px).

Measurements are one pose set (as in the paper) or a list of measurement blocks, one per kind
(:mod:`pincal.kinds`: poses, points, planes, spheres, pixels), each with its rows whitened
by its noise; the identifiability analysis runs on the stacked Jacobian, nuisance parameters
(planes, markers, cameras) included, so it says what the devices together cannot see.

Notes (fixed or released parameters, bound hits, no convergence) are kept in
:attr:`CalibrationResult.warnings` and logged on the ``pincal`` logger: each kind of problem once
at WARNING (the fixed parameters counted in one line), the single notes at DEBUG.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from pincal.calibration.excitation import Excitation, check_excitation
from pincal.calibration.noise_check import NoiseCheck
from pincal.calibration.notes import bound_note, fixed_note, rigid_compliances, rigid_note
from pincal.calibration.outliers import ROBUST_LOSS, Outliers, find_outliers, outlier_rows
from pincal.calibration.results import CalibrationResult
from pincal.estimation.identifiability import Identifiability, analyse, analysis_scale, describe_group, scale_columns
from pincal.estimation.options import AnalysisOptions, PriorOptions, SolverOptions, WorkspaceOptions
from pincal.estimation.priors import GaussianPriorBlock, TolerancePriorBlock, WorkspacePriorBlock
from pincal.estimation.problem import BlockStats, Problem, ResidualBlock, Rows
from pincal.estimation.solvers import SolverResult, solve
from pincal.estimation.uncertainty import Uncertainty, estimate
from pincal.exceptions import DataError, IdentifiabilityError, UsageError
from pincal.geometry.linalg import NeedsRows, Normal, on_one_blas_thread
from pincal.io.progress import step
from pincal.kinds.base import MeasurementBlock
from pincal.kinds.errors import ErrorStats
from pincal.kinds.pose_block import Evaluation, PoseBlock, check_poses, evaluate_poses
from pincal.kinds.pose_set import PoseSet
from pincal.model.calibration_model import CalibrationModel

if TYPE_CHECKING:
    from pincal.calibration.workspace_prior import WorkspacePrior

log = logging.getLogger(__name__)


class _Notes(list):
    """Notes of one calibration: each is kept for the result and logged once.

    At WARNING, or at DEBUG for the single notes that one grouped line summarises
    (:mod:`pincal.calibration.notes`).
    """

    def add(self, message: str, level: int = logging.WARNING) -> None:
        self.append(message)
        log.log(level, "%s", message)


@dataclass(frozen=True)
class Fit:
    """A solve of the problem on some columns.

    Attributes:
        theta: All parameter values [m, rad] (the solved columns from the solver).
        columns: Indices of the solved parameters.
        solver: The solver's outcome.
        rows: The problem's rows and Jacobian over ``columns`` at exactly ``theta`` when the
            solver's last evaluation was there (the uncertainty then needs no new one), or None.
    """

    theta: np.ndarray
    columns: np.ndarray
    solver: SolverResult
    rows: Rows | None = field(default=None, repr=False, compare=False)


def errors(model: CalibrationModel, theta: np.ndarray, poses: PoseSet) -> ErrorStats:
    """Per-pose errors of ``poses`` under ``theta``."""
    return ErrorStats.of(evaluate_poses(model, theta, poses, jacobian=False))


def _check_inputs(
    measurements: Sequence[MeasurementBlock], verify: PoseSet | None, n_free: int, model: CalibrationModel
) -> None:
    for block in measurements:
        block.check()
    rows = sum(b.rows for b in measurements)
    if rows < n_free:
        first = measurements[0]
        noun = "poses" if isinstance(first.data, PoseSet) else "observations"
        what = f"{len(first)} {noun}" if len(measurements) == 1 else "the measurements"
        raise DataError(f"{what} give {rows} residuals, fewer than the {n_free} free parameters", first.data.source)
    if verify is not None:
        check_poses(model, verify)


def _scale(model: CalibrationModel, columns: np.ndarray) -> np.ndarray:
    ps = model.parameters
    return scale_columns(ps, tuple(ps.names[i] for i in columns), model.length)


def analyse_problem(
    problem: Problem, measurement: PoseBlock | None, theta0: np.ndarray, options: AnalysisOptions, notes: _Notes
) -> tuple[Evaluation | None, Identifiability]:
    """Identifiability of the free parameters at ``theta0`` on the stacked Jacobian (step 1).

    Args:
        problem: The stacked problem (every measurement block, nuisance parameters included).
        measurement: The pose block whose errors are reported (None: no pose set).
        theta0: Nominal values.
        options: Rank threshold, strict.
        notes: Where the notes go.

    Returns:
        The pose block's evaluation at ``theta0`` without its Jacobian (None without one) and
        the analysis.

    Raises:
        IdentifiabilityError: ``options.strict`` and the free set is rank deficient.
    """
    step("identifiability")
    ps = problem.parameters
    free = np.flatnonzero(ps.free_mask)
    names = tuple(ps.names[i] for i in free)
    ev0, J0 = _nominal_rows(problem, measurement, theta0, free, names)
    n_obs = sum(len(b) for b in problem.blocks if b.measurement)  # type: ignore[arg-type,misc]
    ident = analyse(J0, ps, problem.length, n_obs, options.rtol, names)
    if ident.deficient:
        if options.strict:
            groups = "; ".join(", ".join(g) for g in ident.groups)
            raise IdentifiabilityError(
                f"{len(ident.fixed)} of {len(free)} free parameters cannot be identified from "
                f"this data (dependent groups: {groups}); fix some or drop --strict"
            )
        for g in ident.groups:
            notes.add(
                f"fixed {g[0]} at its nominal value: not identifiable (dependent group: {', '.join(g)}): "
                f"{describe_group(g, ps)}",
                logging.DEBUG,
            )
        log.warning("%s", fixed_note(ident.groups, ps))
    # the errors are reported later; the Jacobian (the largest array there is) is not kept
    return (None if ev0 is None else dataclasses.replace(ev0, jacobian=None)), ident


def _nominal_rows(
    problem: Problem, measurement: PoseBlock | None, theta0: np.ndarray, free: np.ndarray, names: tuple[str, ...]
) -> tuple[Evaluation | None, np.ndarray | Normal]:
    """The pose block's evaluation and the stacked kinematic Jacobian at ``theta0`` (the analysis's).

    A streamed problem reduces the Jacobian part by part (its triangular factor with the
    analysis's scale), and the solve's own Jacobian at ``theta0`` in the same pass (kept for its start).
    """
    if problem.streamed:
        scale = analysis_scale(problem.parameters, names, problem.length)
        ev0 = None
        if measurement is not None and measurement.streamed:
            ev0 = measurement.normal(theta0, free, True, scale, both=True)[0]
        rows = problem.normal(theta0, free, kinematic=True, factor_scale=scale, both=True)
        assert rows.jacobian is not None
        if measurement is not None and ev0 is None:
            ev0 = measurement.evaluation(theta0, free, jacobian=False)
        return ev0, rows.jacobian
    ev = None
    if measurement is not None:
        ev = measurement.evaluation(theta0, free, jacobian=True, kinematic=True)
    known = None if ev is None or measurement is None else (measurement, Rows(ev.residual, ev.jacobian))
    J0 = problem.evaluate(theta0, free, jacobian=True, kinematic=True, known=known).jacobian
    assert J0 is not None
    return ev, J0


def check_data(
    problem: Problem,
    measurements: Sequence[MeasurementBlock],
    columns: np.ndarray,
    options: AnalysisOptions,
    noise: float,
    notes: _Notes,
    workspace_prior: bool = False,
    skip: bool = False,
) -> tuple[Problem, Excitation | None]:
    """What the data excite, said before the solve (step 1b, :mod:`pincal.calibration.excitation`).

    Joints that never move are named; when the data cannot determine the result, a note says
    so and (unless ``options.tolerance`` is None, or the workspace prior is asked for, which
    shrinks those directions itself) the nominal-tolerance prior joins the problem. ``skip``
    (only with the workspace prior, where the check changes no block): no check, None.
    """
    if skip and workspace_prior:
        return problem, None
    model = measurements[0].model  # type: ignore[attr-defined]
    ps = problem.parameters
    excitation = check_excitation(model, measurements, ps.nominal, columns, options.tolerance, workspace_prior)
    for text in excitation.notes():
        notes.add(text)
    if excitation.tolerance is not None:  # directions the data cannot see stay near the nominal values
        length, angle = excitation.tolerance
        problem = problem.with_block(TolerancePriorBlock(ps, columns, length, angle, noise))
    return problem, excitation


def solve_problem(problem: Problem, columns: np.ndarray, start: np.ndarray, options: SolverOptions) -> Fit:
    """Least squares over ``columns`` from ``start``, the other parameters held (step 2)."""
    step("solving")
    ps = problem.parameters
    scale = 1.0 / scale_columns(ps, tuple(ps.names[i] for i in columns), problem.length)
    lm = options.method == "lm" or (options.method == "auto" and options.loss in ("auto", "linear"))
    fun = problem.function(columns, start, streamed=problem.streamed and lm)
    last: list[tuple[np.ndarray, Rows]] = []  # the last evaluation with a Jacobian

    def remembered(x: np.ndarray, jac: bool) -> tuple[np.ndarray, np.ndarray | Normal | None]:
        if jac:
            last.clear()  # one Jacobian alive at a time (the reuse needs only the newest)
        r, J = fun(x, jac)
        if J is not None:
            last[:] = [(np.array(x, dtype=float), Rows(r, J))]
        return r, J

    sol = solve(
        remembered,
        start[columns],
        scale,
        ps.lower[columns],
        ps.upper[columns],
        options.method,
        "linear" if options.loss == "auto" else options.loss,
        options.f_scale,
        options.max_iterations,
    )
    theta = np.array(start, dtype=float)
    theta[columns] = sol.x
    at_solution = last[0][1] if last and np.array_equal(last[0][0], sol.x) else None
    return Fit(theta, columns, sol, at_solution)


def first_fit(
    problem: Problem,
    columns: np.ndarray,
    start: np.ndarray,
    options: SolverOptions,
    measurements: Sequence[MeasurementBlock] = (),
) -> tuple[Fit, SolverOptions]:
    """The solve of step 2, and the options the later steps use.

    An explicit robust loss starts from the least-squares fit: from the nominal values every
    residual may be many times the robust scale (whitened rows: hundreds of noise sigmas), so the
    loss sees them all as outliers and crawls (trf hit its iteration cap at 13-18 mm where least
    squares reaches 0.62 mm); from the least-squares fit it down-weights only what stays large, as
    ``--loss auto`` does. Its ``f_scale`` [m] is converted to the rows' unit when they are whitened
    (divided by the first metric block's noise).
    """
    if options.loss in ("auto", "linear"):
        return solve_problem(problem, columns, start, options), options
    sigma = next((b.sigma for b in measurements if b.sigma is not None and b.unit == "m"), None)
    if measurements and all(b.sigma is not None for b in measurements) and sigma:
        options = replace(options, f_scale=options.f_scale / sigma)
    plain = solve_problem(problem, columns, start, replace(options, loss="linear"))
    again = solve_problem(problem, columns, plain.theta, options)
    total = replace(
        again.solver,
        seconds=plain.solver.seconds + again.solver.seconds,
        iterations=plain.solver.iterations + again.solver.iterations,
        evaluations=plain.solver.evaluations + again.solver.evaluations,
    )
    return Fit(again.theta, columns, total, again.rows), options


def robust_refit(
    problem: Problem, measurements: Sequence[MeasurementBlock], fit: Fit, options: SolverOptions, notes: _Notes
) -> tuple[Fit, SolverOptions, Outliers]:
    """Outliers named, and with the ``auto`` loss the set solved again robustly (step 3b).

    :mod:`pincal.calibration.outliers`: a clean set keeps its fit and ``options``; with outliers
    and ``loss="auto"`` the fit is solved again with the Cauchy loss at the residuals' robust
    scale (trf), from the least-squares fit, and the later steps use those options.
    """
    found, scale, n = find_outliers(measurements, fit.theta)
    robust = options.loss if options.loss not in ("auto", "linear") else None
    if found and options.loss == "auto" and options.method != "lm" and scale > 0:
        options = replace(options, loss=ROBUST_LOSS, method="trf", f_scale=scale)
        again = solve_problem(problem, fit.columns, fit.theta, options)
        fit = Fit(
            again.theta,
            fit.columns,
            replace(
                again.solver,
                seconds=fit.solver.seconds + again.solver.seconds,
                iterations=fit.solver.iterations + again.solver.iterations,
                evaluations=fit.solver.evaluations + again.solver.evaluations,
            ),
            again.rows,
        )
        found, _, n = find_outliers(measurements, fit.theta)
        robust = ROBUST_LOSS
    result = Outliers(found, n, robust, scale if robust == ROBUST_LOSS else None)
    text = result.note()
    if text is not None:
        notes.add(text)
    return fit, options, result


def _bound_hits(problem: Problem, fit: Fit) -> np.ndarray:
    ps, cols = problem.parameters, fit.columns
    lo, hi, x = ps.lower[cols], ps.upper[cols], fit.theta[cols]
    width = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    return (np.isfinite(lo) & (x - lo <= 1e-6 * width)) | (np.isfinite(hi) & (hi - x <= 1e-6 * width))


def release_stuck_groups(
    problem: Problem, ident: Identifiability, fit: Fit, theta0: np.ndarray, options: SolverOptions, notes: _Notes
) -> tuple[Fit, tuple[str, ...]]:
    """Release fixed group members whose partners ended at a bound, and solve again (step 3).

    Fixing a member of a dependent group must not shrink what the bounded model can fit: if a
    partner ended at a bound, the fixed members of those groups are released and the problem
    solved again; the damped steps (LM's mu I, trf's exact trust region) resolve the rank
    deficiency with minimum-norm moves along the unseen directions, inside the bounds. The
    new fit is kept only if it converged and lowered the cost.

    Returns:
        The fit to keep and the names released (empty when none).
    """
    ps = problem.parameters
    hit_names = {ps.names[i] for i in fit.columns[_bound_hits(problem, fit)]}
    stuck = [g for g in ident.groups if hit_names & set(g[1:])]
    if not stuck:
        return fit, ()
    cols = np.array(sorted(set(fit.columns) | {ps.index(g[0]) for g in stuck}), dtype=int)
    again = solve_problem(problem, cols, fit.theta, options)
    if not (again.solver.converged and again.solver.cost < fit.solver.cost * (1.0 - 1e-9)):
        return fit, ()
    theta = np.array(theta0, dtype=float)
    theta[cols] = again.theta[cols]
    released = tuple(g[0] for g in stuck)
    partners_hit = sorted(hit_names & set().union(*(g[1:] for g in stuck)))
    notes.add(
        f"released {', '.join(released)}: with it fixed, {', '.join(partners_hit)} hit a bound; the dependent "
        "group is resolved within the bounds by minimum-norm steps (its members have no individual std)"
    )
    return Fit(theta, cols, again.solver, again.rows if np.array_equal(theta, again.theta) else None), released


def workspace_resolve(
    problem: Problem,
    measurements: Sequence[MeasurementBlock],
    fit: Fit,
    theta0: np.ndarray,
    options: WorkspaceOptions,
    solver: SolverOptions,
) -> tuple[Problem, Fit, WorkspacePrior]:
    """Add the workspace prior at the unregularised fit and solve again (step 4)."""
    step("workspace prior")
    from pincal.calibration.workspace_prior import check_configurations, workspace_prior  # only where a prior is asked

    ps, keep = problem.parameters, fit.columns
    model = measurements[0].model  # type: ignore[attr-defined]
    priors = [b for b in problem.blocks if isinstance(b, GaussianPriorBlock) and len(b)]
    rows = [b.evaluate(fit.theta, keep).jacobian for b in priors]
    info = np.vstack([J for J in rows if isinstance(J, np.ndarray)]) if priors else None
    configurations = None
    if options.configurations is not None:
        configurations = check_configurations(options.configurations, model.robot.joint_names)
    scale = _scale(model, keep)
    prior = workspace_prior(
        model,
        fit.theta,
        theta0,
        keep,
        scale,
        measurements,
        info,
        options.samples,
        options.seed,
        flat_nuisance=options.flat_nuisance,
        configurations=configurations,
    )
    regularised = problem.with_block(WorkspacePriorBlock(prior.rows, keep, theta0, prior.scale))
    start = fit.theta.copy()
    start[keep] = np.clip(prior.linear_estimate, ps.lower[keep], ps.upper[keep])
    again = solve_problem(regularised, keep, start, solver)
    total = replace(
        again.solver,
        seconds=fit.solver.seconds + again.solver.seconds,
        iterations=fit.solver.iterations + again.solver.iterations,
        evaluations=fit.solver.evaluations + again.solver.evaluations,
    )
    theta = np.array(theta0, dtype=float)
    theta[keep] = again.theta[keep]
    log.debug("%s", prior.summary())
    return regularised, Fit(theta, keep, total), prior


def uncertainty_of(
    problem: Problem,
    fit: Fit,
    ident: Identifiability,
    released: tuple[str, ...],
    notes: _Notes,
    exclude: np.ndarray | None = None,
) -> tuple[tuple[str, ...], Uncertainty]:
    """Bound hits and the covariance of the identifiable parameters not at a bound (step 5).

    Members of a released dependent group have no individual std. ``exclude``: a mask over the
    first rows (the measurements'; the outliers') left out of the covariance.
    """
    step("uncertainty")
    ps, keep = problem.parameters, fit.columns
    hit = _bound_hits(problem, fit)
    at_bound = tuple(ps.names[i] for i in keep[hit])
    rigid = rigid_compliances(ps, fit.theta, at_bound)
    for name in at_bound:
        if name in rigid:
            notes.add(f"{name} is 0: the joint is rigid as far as these data tell", logging.DEBUG)
        else:
            notes.add(f"{name} ended at a bound: the estimate is bound-limited", logging.DEBUG)
    if len(rigid) < len(at_bound):
        log.warning("%s", bound_note([n for n in at_bound if n not in rigid]))
    if rigid:
        log.debug("%s", rigid_note(rigid))  # (the parameter table and the notes say it)
    dependent = set().union(*(set(g) for g in ident.groups if g[0] in released)) if released else set()
    inner = ~hit & np.array([ps.names[i] not in dependent for i in keep], dtype=bool)
    names = tuple(ps.names[i] for i in keep[inner])
    excluding = exclude is not None and bool(exclude.any())
    if problem.streamed and not excluding:
        rows = fit.rows if fit.rows is not None and isinstance(fit.rows.jacobian, Normal) else None
        rows = rows if rows is not None else problem.normal(fit.theta, keep)
        try:
            return at_bound, estimate(rows.jacobian, rows.residual, names, columns=np.flatnonzero(inner))  # type: ignore[arg-type]
        except NeedsRows:  # ill-conditioned: the factor by QR, the rows reduced again
            sub = keep[inner]
            again = problem.normal(fit.theta, sub, factor_scale=np.ones(sub.size))
            return at_bound, estimate(again.jacobian, again.residual, names)  # type: ignore[arg-type]
    rows = fit.rows if fit.rows is not None and isinstance(fit.rows.jacobian, np.ndarray) else None
    if rows is None:
        rows = problem.evaluate(fit.theta, keep, jacobian=True)
    J, r = rows.jacobian, rows.residual
    assert isinstance(J, np.ndarray)
    if exclude is not None and excluding:
        keep_rows = np.ones(r.size, dtype=bool)
        keep_rows[: exclude.size] = ~exclude
        J, r = J[keep_rows], r[keep_rows]
    unc = estimate(J, r, names, columns=np.flatnonzero(inner))
    return at_bound, unc


def fit_statistics(
    problem: Problem,
    measurements: Sequence[MeasurementBlock],
    fit: Fit,
    ident: Identifiability,
    released: tuple[str, ...],
    outliers: Outliers,
    notes: _Notes,
) -> tuple[tuple[str, ...], Uncertainty, NoiseCheck]:
    """Bound hits, the uncertainty and the noise check at the solution, the outliers' rows left out."""
    excluded = outlier_rows(measurements, outliers.found)
    at_bound, unc = uncertainty_of(problem, fit, ident, released, notes, excluded)
    return at_bound, unc, check_noise(problem, measurements, fit, excluded, notes)


def block_noise(block: MeasurementBlock) -> str:
    """A block's noise model in words (the result's ``noise.model``)."""
    described = getattr(block, "noise", None)
    if isinstance(described, str):
        return f"{block.name}: {described}"
    if block.sigma is None:
        return f"{block.name}: {block.unit} (unweighted)"
    return f"{block.name}: sigma {block.sigma:.3g} {block.unit}"


def check_noise(
    problem: Problem, measurements: Sequence[MeasurementBlock], fit: Fit, exclude: np.ndarray | None, notes: _Notes
) -> NoiseCheck:
    """The normalised chi-square of the measurement rows at the solution (:mod:`pincal.calibration.noise_check`)."""
    n_rows = sum(b.rows for b in measurements)
    rows = fit.rows if fit.rows is not None else problem.evaluate(fit.theta, fit.columns, jacobian=False)
    r = np.asarray(rows.residual[:n_rows], dtype=float)
    if exclude is not None and exclude.any():
        r = r[~exclude[:n_rows]]
    whitened = all(b.sigma is not None for b in measurements)
    check = NoiseCheck(
        tuple(block_noise(b) for b in measurements), whitened, float(r @ r), int(r.size - fit.columns.size)
    )
    note = check.note()
    if note:
        notes.add(note)
    return check


def statistics(
    measurement: PoseBlock | None,
    ev0: Evaluation | None,
    theta0: np.ndarray,
    theta: np.ndarray,
    verify: PoseSet | None,
    blocks: Sequence[MeasurementBlock] = (),
) -> tuple[tuple[ErrorStats, ErrorStats], tuple[ErrorStats, ErrorStats] | None]:
    """Errors before and after on the identification and the verification poses (step 6).

    Several pose sets of the first one's kind are scored together, one after the other. Without a
    pose block, the identification errors are those of the other kinds' observations in metres
    (each block's :meth:`~pincal.kinds.base.MeasurementBlock.error_stats`).
    """
    kind = None if measurement is None else measurement.poses.position_only
    alike = [b for b in blocks if isinstance(b, PoseBlock) and b.poses.position_only == kind]
    if measurement is not None and ev0 is not None and len(alike) > 1:
        # several pose sets of one kind: their poses together (each set's own errors: the blocks table)
        model = measurement.model
        before, after = (ErrorStats.joined([b.error_stats(t) for b in alike]) for t in (theta0, theta))
        ident = (before, after)
    elif measurement is not None and ev0 is not None:
        model = measurement.model
        ident = (ErrorStats.of(ev0), measurement.error_stats(theta))
    else:
        model = blocks[0].model  # type: ignore[attr-defined]
        before, after_ = (
            ErrorStats(np.concatenate([b.error_stats(t).translation for b in blocks]), None, what="observations")
            for t in (theta0, theta)
        )
        ident = (before, after_)
    if verify is None:
        return ident, None
    return ident, (errors(model, theta0, verify), errors(model, theta, verify))


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2))) if x.size else float("nan")


def block_statistics(
    blocks: Sequence[MeasurementBlock], theta0: np.ndarray, theta: np.ndarray
) -> tuple[BlockStats, ...]:
    """RMS of each measurement block's own residual norm (m or px; a pose set's position error) before and after."""
    out = []
    for b in blocks:
        norms = [np.linalg.norm(b.errors(t)[:, :3], axis=1) for t in (theta0, theta)]
        n_configurations = b.data.configurations
        out.append(
            BlockStats(b.name, b.kind, b.unit, len(b), b.sigma, _rms(norms[0]), _rms(norms[1]), n_configurations)
        )
    return tuple(out)


def _measurements(model: CalibrationModel, poses: object) -> tuple[MeasurementBlock, ...]:
    if isinstance(poses, PoseSet):
        return (PoseBlock(model, poses),)
    if isinstance(poses, (list, tuple)):
        if not poses:
            raise UsageError("no measurements: give a pose set or at least one measurement block")
        return tuple(PoseBlock(model, b) if isinstance(b, PoseSet) else b for b in poses)
    return (poses,)  # type: ignore[return-value]


@on_one_blas_thread
def calibrate(
    model: CalibrationModel,
    poses: PoseSet | PoseBlock | Sequence[ResidualBlock | PoseSet],
    verify: PoseSet | None = None,
    *,
    solver: SolverOptions | None = None,
    analysis: AnalysisOptions | None = None,
    priors: PriorOptions | None = None,
    workspace: WorkspaceOptions | None = None,
    excitation_notes: bool = True,
) -> CalibrationResult:
    """Identify the free parameters of ``model`` from ``poses`` (or several measurement blocks).

    Args:
        model: Robot + parameter set (nominal values are the starting point); with measurement
            kinds, the set holds their nuisance parameters (:mod:`pincal.calibration.setup`).
        poses: Identification poses, or their measurement block (e.g. a :class:`PoseBlock`
            subclass with another Jacobian, as the finite-difference benchmark uses), or a
            list of measurement blocks (pose sets, :mod:`pincal.kinds` kinds), stacked:
            each block's rows are weighted by its own noise (1/sigma).
        verify: Optional verification poses (scored, never fitted).
        solver: Method, loss and iteration cap (:class:`pincal.estimation.options.SolverOptions`).
        analysis: Rank threshold and ``strict`` (:class:`pincal.estimation.options.AnalysisOptions`).
        priors: Weight of the parameter set's Gaussian priors (:class:`pincal.estimation.options.PriorOptions`);
            when every measurement row is whitened (several kinds), priors weigh as one noise
            standard deviation (noise 1).
        workspace: When given, after the least-squares fit, shrink the directions the poses
            barely excite by the empirical-Bayes workspace prior (:mod:`pincal.calibration.workspace_prior`)
            and solve again; the reported standard deviations are then posterior ones.
        excitation_notes: False: with a workspace prior, no excitation check (it only adds notes there).

    Raises:
        DataError: Pose sets of another robot, duplicated poses, too few residuals.
        IdentifiabilityError: ``analysis.strict`` and the free set is rank deficient.
        UsageError: No measurements; a workspace prior without a single pose set.
    """
    solver, analysis, ps = solver or SolverOptions(), analysis or AnalysisOptions(), model.parameters
    measurements = _measurements(model, poses)
    _check_inputs(measurements, verify, int(ps.free_mask.sum()), model)
    primary = next((b for b in measurements if isinstance(b, PoseBlock)), None)  # (the yardstick: poses)
    whitened = all(b.sigma is not None for b in measurements)
    noise = (priors or PriorOptions()).noise if not whitened else 1.0
    gaussian = GaussianPriorBlock(ps, noise)
    problem = Problem(ps, [*measurements, gaussian] if len(gaussian) else measurements, model.length)
    notes, theta0 = _Notes(), ps.nominal
    ev0, ident = analyse_problem(problem, primary, theta0, analysis, notes)
    keep = np.array([ps.index(n) for n in ident.identifiable], dtype=int)
    prior_asked, skip = workspace is not None, not excitation_notes
    problem, excitation = check_data(problem, measurements, keep, analysis, noise, notes, prior_asked, skip)
    fit, solver = first_fit(problem, keep, theta0, solver, measurements)
    fit, released = release_stuck_groups(problem, ident, fit, theta0, solver, notes)
    fit, solver, outliers = robust_refit(problem, measurements, fit, solver, notes)
    prior = None
    if workspace is not None and fit.columns.size:
        problem, fit, prior = workspace_resolve(problem, measurements, fit, theta0, workspace, solver)
    if not fit.solver.converged:
        notes.add(f"solver did not converge ({fit.solver.status} after {fit.solver.iterations} iterations)")
    at_bound, unc, noise_check = fit_statistics(problem, measurements, fit, ident, released, outliers, notes)
    identification, verification = statistics(primary, ev0, theta0, fit.theta, verify, measurements)
    return CalibrationResult(
        model=model,
        nominal=theta0,
        values=fit.theta,
        std={n: float(s) for n, s in zip(unc.names, unc.std, strict=True)},
        at_bound=at_bound,
        identifiability=ident,
        uncertainty=unc,
        solver=fit.solver,
        identification=identification,
        verification=verification,
        warnings=tuple(notes),
        released=released,
        workspace_prior=prior,
        excitation=excitation,
        outliers=outliers,
        noise=noise_check,
        blocks=()
        if primary is not None and len(measurements) == 1
        else block_statistics(measurements, theta0, fit.theta),
    )
