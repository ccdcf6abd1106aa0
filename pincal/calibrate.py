"""Calibration: identifiability check, solve, uncertainty and error statistics (sections 3, 5, 6).

:func:`calibrate` runs the identification of section 5 on one pose set and scores the result
on an optional verification set (section 6):

1. residuals and the exact Jacobian at the nominal values;
2. identifiability of the free parameters (:mod:`pincal.identifiability`); a rank-deficient
   set is never solved silently: a minimal set of parameters is fixed with a warning naming
   each one and its dependent group, or, with ``strict``, the solve is refused;
3. least squares (:mod:`pincal.solvers`) on the identifiable parameters, with the Gaussian
   priors as extra residual rows ``sigma_noise * (theta - mean) / std``;
4. optionally (``regularize="workspace"``), the empirical-Bayes workspace prior
   (:mod:`pincal.workspace`) and a second solve with its rows;
5. standard deviations and correlations (:mod:`pincal.uncertainty`), bound hits, RMS errors
   before and after (DESIGN's metrics).
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass, field, replace

import numpy as np
import pinocchio as pin

from pincal.calibration_model import CalibrationModel, Evaluation
from pincal.exceptions import DataError, IdentifiabilityError, ParameterError
from pincal.identifiability import DEFAULT_RTOL, Identifiability, analyse, scale_columns
from pincal.parameters import ParameterSet
from pincal.poses import PoseSet, find_duplicates
from pincal.solvers import SolverResult, solve
from pincal.uncertainty import Uncertainty, estimate
from pincal.workspace import DEFAULT_SAMPLES, DEFAULT_SEED, WorkspacePrior, check_configurations, workspace_prior

log = logging.getLogger("pincal")

#: Noise level turning priors into residual rows [m] (Polaris marker RMS).
DEFAULT_PRIOR_NOISE = 0.35e-3

#: Regularisations :func:`calibrate` offers.
REGULARIZATIONS = ("none", "workspace")


@dataclass(frozen=True)
class ErrorStats:
    """Per-pose errors and their RMS (DESIGN's metrics).

    Attributes:
        translation: ``|p_meas - p_pred|`` per pose [m].
        rotation: ``|log3(R_pred^T R_meas)|`` per pose [rad], or None (position-only).
    """

    translation: np.ndarray
    rotation: np.ndarray | None

    @property
    def rms_translation(self) -> float:
        """RMS translation error [m]."""
        return float(np.sqrt(np.mean(self.translation**2)))

    @property
    def rms_rotation(self) -> float | None:
        """RMS rotation error [rad], None for position-only data."""
        if self.rotation is None:
            return None
        return float(np.sqrt(np.mean(self.rotation**2)))

    @property
    def poses(self) -> int:
        """Number of poses."""
        return int(self.translation.size)

    @classmethod
    def of(cls, ev: Evaluation) -> ErrorStats:
        """Statistics of an evaluation."""
        rot = None if ev.rotation_error is None else np.linalg.norm(ev.rotation_error, axis=1)
        return cls(np.linalg.norm(ev.position_error, axis=1), rot)


@dataclass(frozen=True)
class CalibrationResult:
    """Everything a calibration produced.

    Attributes:
        model: The calibration model (robot + parameter set).
        nominal: Starting values (the parameter set's nominal values) [m, rad].
        values: Identified values [m, rad].
        std: Standard deviation per parameter name (identifiable, not at a bound) [m, rad].
        at_bound: Names of free parameters that ended at a bound.
        identifiability: The analysis before solving.
        uncertainty: Covariance of the identifiable parameters not at a bound.
        solver: Solver outcome.
        identification: Errors ``(before, after)`` on the identification poses.
        verification: Errors ``(before, after)`` on the verification poses, or None.
        warnings: Messages emitted on the way.
        released: Fixed members of dependent groups released again because a partner hit a
            bound (solved by minimum-norm steps; no individual std).
        workspace_prior: The workspace prior applied (``regularize="workspace"``), or None.
    """

    model: CalibrationModel
    nominal: np.ndarray
    values: np.ndarray
    std: dict[str, float]
    at_bound: tuple[str, ...]
    identifiability: Identifiability
    uncertainty: Uncertainty
    solver: SolverResult
    identification: tuple[ErrorStats, ErrorStats]
    verification: tuple[ErrorStats, ErrorStats] | None
    warnings: tuple[str, ...] = field(default=())
    released: tuple[str, ...] = field(default=())
    workspace_prior: WorkspacePrior | None = None

    @property
    def parameters(self) -> ParameterSet:
        """The parameter set (nominal values = starting point)."""
        return self.model.parameters

    def value(self, name: str) -> float:
        """Identified value of ``name`` [m or rad]."""
        return float(self.values[self.parameters.index(name)])

    def calibrated_model(self) -> pin.Model:
        """Twin model with the identified placements."""
        return self.model.apply(self.values)

    def base_pose(self) -> pin.SE3:
        """Identified ``T_base_ref``."""
        return self.model.base_pose(self.values)


def errors(model: CalibrationModel, theta: np.ndarray, poses: PoseSet) -> ErrorStats:
    """Per-pose errors of ``poses`` under ``theta``."""
    return ErrorStats.of(model.evaluate(theta, poses, jacobian=False))


def _check_inputs(model: CalibrationModel, poses: PoseSet, n_free: int) -> None:
    model.check_poses(poses)
    dups = find_duplicates(poses)
    if dups:
        shown = ", ".join(f"{a}={b}" for a, b in dups[:5])
        raise DataError(f"duplicated poses (same joints and measurement): {shown}", poses.source)
    rows = len(poses) * (3 if poses.position_only else 6)
    if rows < n_free:
        raise DataError(
            f"{len(poses)} poses give {rows} residuals, fewer than the {n_free} free parameters",
            poses.source,
        )


def calibrate(
    model: CalibrationModel,
    poses: PoseSet,
    verify: PoseSet | None = None,
    method: str = "auto",
    loss: str = "linear",
    f_scale: float = 1e-3,
    strict: bool = False,
    rtol: float = DEFAULT_RTOL,
    max_iterations: int = 200,
    prior_noise: float = DEFAULT_PRIOR_NOISE,
    regularize: str = "none",
    workspace_samples: int = DEFAULT_SAMPLES,
    workspace_seed: int = DEFAULT_SEED,
    workspace: np.ndarray | None = None,
) -> CalibrationResult:
    """Identify the free parameters of ``model`` from ``poses``.

    Args:
        model: Robot + parameter set (nominal values are the starting point).
        poses: Identification poses.
        verify: Optional verification poses (scored, never fitted).
        method: ``auto``, ``lm`` or ``trf``.
        loss: ``linear`` or a robust loss (``huber``, ``soft_l1``, ``cauchy``; needs ``trf``).
        f_scale: Residual scale of the robust loss [m].
        strict: Refuse a rank-deficient free set instead of fixing a minimal subset.
        rtol: Relative rank threshold of the identifiability analysis.
        max_iterations: Iteration (LM) or evaluation (trf) cap.
        prior_noise: Measurement noise giving priors their weight [m].
        regularize: ``none``, or ``workspace``: after the least-squares fit, shrink the
            directions the poses barely excite by the empirical-Bayes workspace prior
            (:mod:`pincal.workspace`) and solve again. The reported standard deviations are
            then posterior ones.
        workspace_samples: Configurations drawn in the joint limits for ``workspace``.
        workspace_seed: Their seed.
        workspace: The workspace as configurations ``(n, nq)`` (where the robot will be used)
            instead of samples drawn in the joint limits.

    Raises:
        DataError: Pose sets of another robot, duplicated poses, too few residuals.
        IdentifiabilityError: ``strict`` and the free set is rank deficient.
        ParameterError: An unknown ``regularize``.
    """
    if regularize not in REGULARIZATIONS:
        raise ParameterError(f"unknown regularization {regularize!r}; valid: {', '.join(REGULARIZATIONS)}")
    if workspace is not None:
        if regularize != "workspace":
            raise ParameterError("workspace configurations are used by regularize='workspace' only")
        workspace = check_configurations(workspace, model.robot.joint_names)
    ps = model.parameters
    free = np.flatnonzero(ps.free_mask)
    _check_inputs(model, poses, free.size)
    if verify is not None:
        model.check_poses(verify)
    notes: list[str] = []
    theta0 = ps.nominal

    priors = [(ps.index(p.name), p.prior) for p in ps if p.free and p.prior is not None]

    wprior: WorkspacePrior | None = None
    wcols = np.zeros(0, dtype=int)

    def prior_rows(theta: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = np.array([prior_noise * (theta[i] - pr.mean) / pr.std for i, pr in priors])
        J = np.zeros((len(priors), cols.size))
        for k, (i, pr) in enumerate(priors):
            where = np.flatnonzero(cols == i)
            if where.size:
                J[k, where[0]] = prior_noise / pr.std
        if wprior is not None:
            # workspace rows R @ dz over wcols, dz = (theta - nominal) / scale
            R = wprior.rows / wprior.scale[None, :]
            r = np.concatenate([r, R @ (theta[wcols] - theta0[wcols])])
            Jw = np.zeros((R.shape[0], cols.size))
            pos = {c: k for k, c in enumerate(cols)}
            for k, c in enumerate(wcols):
                if c in pos:
                    Jw[:, pos[c]] = R[:, k]
            J = np.vstack([J, Jw])
        return r, J

    ev0 = model.evaluate(theta0, poses, kinematic=True, columns=free)
    assert ev0.jacobian is not None
    J0 = ev0.jacobian
    if priors:
        J0 = np.vstack([J0, prior_rows(theta0, free)[1]])
    ident = analyse(J0, ps, model.length, len(poses), rtol, tuple(ps.names[i] for i in free))
    if ident.deficient:
        if strict:
            groups = "; ".join(", ".join(g) for g in ident.groups)
            raise IdentifiabilityError(
                f"{len(ident.fixed)} of {len(free)} free parameters cannot be identified from "
                f"this data (dependent groups: {groups}); fix some or drop --strict"
            )
        for g in ident.groups:
            msg = f"fixed {g[0]} at its nominal value: not identifiable (dependent group: {', '.join(g)})"
            notes.append(msg)
            warnings.warn(msg, stacklevel=2)
    keep = np.array([ps.index(n) for n in ident.identifiable], dtype=int)

    def make_fun(cols: np.ndarray):
        def fun(x: np.ndarray, jac: bool) -> tuple[np.ndarray, np.ndarray | None]:
            theta = theta0.copy()
            theta[cols] = x
            ev = model.evaluate(theta, poses, jacobian=jac, columns=cols)
            r, J = ev.residual, ev.jacobian
            if priors or wprior is not None:
                pr, pJ = prior_rows(theta, cols)
                r = np.concatenate([r, pr])
                J = None if J is None else np.vstack([J, pJ])
            return r, J

        return fun

    def run(cols: np.ndarray, start: np.ndarray) -> SolverResult:
        scale = 1.0 / scale_columns(ps, tuple(ps.names[i] for i in cols), model.length)
        return solve(
            make_fun(cols), start[cols], scale, ps.lower[cols], ps.upper[cols], method, loss, f_scale, max_iterations
        )

    def bound_hits(cols: np.ndarray, x: np.ndarray) -> np.ndarray:
        lo, hi = ps.lower[cols], ps.upper[cols]
        width = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
        return (np.isfinite(lo) & (x - lo <= 1e-6 * width)) | (np.isfinite(hi) & (hi - x <= 1e-6 * width))

    sol = run(keep, theta0)
    theta = theta0.copy()
    theta[keep] = sol.x
    released: tuple[str, ...] = ()
    # Fixing a member of a dependent group must not shrink what the bounded model can fit: if
    # a partner ended at a bound, release the fixed members of those groups and solve again;
    # the damped steps (LM's mu I, trf's exact trust region) resolve the rank deficiency with
    # minimum-norm moves along the unseen directions, inside the bounds.
    hit_names = {ps.names[i] for i in keep[bound_hits(keep, sol.x)]}
    stuck = [g for g in ident.groups if hit_names & set(g[1:])]
    if stuck:
        cols = np.array(sorted(set(keep) | {ps.index(g[0]) for g in stuck}), dtype=int)
        sol2 = run(cols, theta)
        if sol2.converged and sol2.cost < sol.cost * (1.0 - 1e-9):
            sol = sol2
            keep = cols
            theta = theta0.copy()
            theta[keep] = sol.x
            released = tuple(g[0] for g in stuck)
            partners_hit = sorted(hit_names & set().union(*(g[1:] for g in stuck)))
            msg = (
                f"released {', '.join(released)}: with it fixed, {', '.join(partners_hit)} "
                "hit a bound; the dependent group is resolved within the bounds by minimum-norm steps "
                "(its members have no individual std)"
            )
            notes.append(msg)
            warnings.warn(msg, stacklevel=2)
    if regularize == "workspace" and keep.size:
        info = prior_rows(theta, keep)[1] if priors else None
        wscale = scale_columns(ps, tuple(ps.names[i] for i in keep), model.length)
        wprior = workspace_prior(
            model, theta, theta0, keep, wscale, poses, info, workspace_samples, workspace_seed, configurations=workspace
        )
        wcols = keep
        start = theta.copy()
        start[keep] = np.clip(wprior.linear_estimate, ps.lower[keep], ps.upper[keep])
        sol_w = run(keep, start)
        sol = replace(sol_w, seconds=sol.seconds + sol_w.seconds, iterations=sol.iterations + sol_w.iterations)
        theta = theta0.copy()
        theta[keep] = sol.x
        log.info(wprior.summary())
    if not sol.converged:
        msg = f"solver did not converge ({sol.status} after {sol.iterations} iterations)"
        notes.append(msg)
        warnings.warn(msg, stacklevel=2)

    hit = bound_hits(keep, sol.x)
    at_bound = tuple(ps.names[i] for i in keep[hit])
    for name in at_bound:
        notes.append(f"{name} ended at a bound: the estimate is bound-limited")

    ev_final = model.evaluate(theta, poses, jacobian=True, columns=keep)
    r, J = ev_final.residual, ev_final.jacobian
    assert J is not None
    if priors or wprior is not None:
        pr, pJ = prior_rows(theta, keep)
        r, J = np.concatenate([r, pr]), np.vstack([J, pJ])
    dependent = set().union(*(set(g) for g in ident.groups if g[0] in released)) if released else set()
    inner = ~hit & np.array([ps.names[i] not in dependent for i in keep], dtype=bool)
    unc = estimate(J[:, inner], r, tuple(ps.names[i] for i in keep[inner]))
    std = {n: float(s) for n, s in zip(unc.names, unc.std, strict=True)}

    ident_stats = (ErrorStats.of(ev0), ErrorStats.of(ev_final))
    verif = None
    if verify is not None:
        verif = (errors(model, theta0, verify), errors(model, theta, verify))
    theta0.setflags(write=False)
    theta.setflags(write=False)
    return CalibrationResult(
        model, theta0, theta, std, at_bound, ident, unc, sol, ident_stats, verif, tuple(notes), released, wprior
    )
