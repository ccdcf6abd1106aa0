"""Workspace prior: shrink the corrections the identification poses barely see (empirical Bayes).

Identification poses rarely cover the whole workspace. A direction of the parameters that
they excite weakly, but that moves the measured frame a lot elsewhere, is estimated with a
large variance and then *extrapolated* wherever the robot is used. The identifiability
analysis keeps such directions (they are not rank deficient); this prior tempers them, with
a strength chosen from the identification data alone.

Notation (identifiable columns only, scaled by :func:`pincal.estimation.identifiability.scale_columns`
so that metres and radians compare):

* ``dz``: the scaled correction ``(theta - theta_nominal) / scale``;
* ``A = J^T J``: information of the identification rows (plus any Gaussian priors' rows);
* ``B = mean_q J_w(q)^T J_w(q)``: the mean squared effect of ``dz`` on the measured frame
  over the workspace configurations ``q``: drawn uniformly in the joint limits, or given (where
  the robot will work); the same rows as the data (position, or position and ``L``-weighted
  rotation).

Prior: ``dz ~ N(0, kappa B^-1)``, i.e. corrections are expected to move the measured frame by
``sqrt(kappa p)`` RMS over the workspace (``p`` identifiable parameters), and directions that
move it more are less likely a priori. In the generalised eigenbasis ``V`` (``V^T A V = I``,
``V^T B V = diag(lambda)``) the least-squares estimate has coordinates ``c = V^T A dz`` and,
marginally, ``c_j ~ N(0, sigma^2 + kappa / lambda_j)``. ``sigma^2`` is the residual variance
of the unregularised fit; ``kappa`` maximises that marginal likelihood (type-II maximum
likelihood). The posterior shrinks ``c_j`` by ``1 / (1 + lambda_j sigma^2 / kappa)``; the
nonlinear problem is then solved with the prior as residual rows
``(sigma / sqrt(kappa)) B^(1/2) dz``.

``lambda_j * n_poses`` is the *excitation ratio* of direction ``j``: how many times more an
average workspace configuration moves the measured frame along it than an average
identification pose does. Ratios far above 1 flag directions the data extrapolates.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pincal.estimation.options import DEFAULT_SAMPLES, DEFAULT_SEED
from pincal.estimation.problem import Problem
from pincal.estimation.solvers import bounded_minimum
from pincal.exceptions import DataError
from pincal.geometry.linalg import gram
from pincal.io.display import html_repr, short_repr
from pincal.io.text import parse_number, read_csv_rows
from pincal.kinds import registry
from pincal.kinds.base import MeasurementBlock
from pincal.kinds.pose_block import PoseBlock, evaluate_poses
from pincal.kinds.pose_set import PoseSet
from pincal.model.calibration_model import CalibrationModel
from pincal.model.parameters import Kind


@dataclass(frozen=True)
class WorkspacePrior:
    """The empirical-Bayes workspace prior of one calibration.

    Attributes:
        names: Parameters it acts on (the identifiable ones; without base and tool with
            ``flat_nuisance``), in order.
        kappa: Prior scale ``kappa`` [m^2].
        sigma: Residual standard deviation of the unregularised fit [m].
        prior_rms: ``sqrt(kappa p)``: expected RMS effect of the corrections on the measured
            frame over the workspace [m].
        effective_parameters: Sum of the shrink factors (``p`` = no shrinkage).
        excitation: Excitation ratio of each direction, descending [-] (for pose sets whitened by
            per-pose covariances, of the rows in metres: :func:`coverage_blocks`).
        rows: Prior residual rows ``R`` (``R @ dz``) over all identifiable columns, shape
            ``(len(names), n_cols)`` [m].
        scale: Column scale of ``dz`` (``dz = (theta - nominal) / scale``), all columns.
        samples: Workspace configurations used.
        seed: Their seed (for samples drawn in the joint limits).
        linear_estimate: Linearised posterior mean of the identifiable parameters (the
            start of the regularised solve) [m, rad].
        log_evidence: Linearised log marginal likelihood of the prior (:func:`log_evidence`)
            at the chosen ``kappa``: compare it with other priors on the same columns.
        source: ``joint limits`` (uniform samples) or ``given configurations``.
        shrink: Shrink factor of each direction, in the order of ``excitation`` (1: kept as
            estimated, 0: back to nominal); with per-pose covariances, of the directions of the
            whitened problem, in their own descending order.
    """

    __repr__ = short_repr
    _repr_html_ = html_repr

    names: tuple[str, ...]
    kappa: float
    sigma: float
    prior_rms: float
    effective_parameters: float
    excitation: np.ndarray
    rows: np.ndarray
    scale: np.ndarray
    samples: int
    seed: int
    linear_estimate: np.ndarray
    log_evidence: float
    source: str = "joint limits"
    shrink: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def where(self) -> str:
        """Where the workspace configurations come from, for people."""
        return "uniform in the joint limits" if self.source == "joint limits" else "given"

    def summary(self) -> str:
        """One line for people."""
        return (
            f"workspace prior (empirical Bayes over {self.samples} configurations, {self.where}): "
            f"corrections expected to move the measured frame by {self.prior_rms * 1e3:.2f} mm RMS; "
            f"{self.effective_parameters:.1f} effective of {len(self.names)} parameters; the identification "
            + _weakest(self.excitation)
        )


def _weakest(excitation: np.ndarray) -> str:
    """What the data excite least, against an average workspace configuration, in words."""
    top = float(excitation[0]) if excitation.size else 0.0
    if top < 1.5:
        return f"poses excite every direction at least about as much as an average configuration (ratio {top:.2g})"
    return f"poses excite the weakest direction {top:.3g}x less than an average configuration"


def read_configurations(path: str | Path, joint_names: Sequence[str]) -> np.ndarray:
    """Configurations from a CSV with one column per joint (other columns are ignored).

    A pose-set CSV works as it is. Values in SI units (rad, m).

    Raises:
        DataError: Missing file, missing joint columns (listed with what the file has),
            non-numeric or non-finite values (row and column named), no rows.
    """
    src = str(path)
    rows = read_csv_rows(path, "workspace file", "a header with the joint names " + ",".join(joint_names))
    header = [c.strip() for c in rows[0][1]]
    missing = [j for j in joint_names if j not in header]
    if missing:
        raise DataError(f"missing joint columns {', '.join(missing)}; the file has {', '.join(header)}", src)
    if len(rows) < 2:
        raise DataError("no configurations after the header", src)
    idx = [header.index(j) for j in joint_names]
    q = np.empty((len(rows) - 1, len(joint_names)))
    for r, (line, row) in enumerate(rows[1:]):
        if len(row) < len(header):
            raise DataError(f"row {line}: {len(row)} fields, the header has {len(header)}", src)
        for k, (i, j) in enumerate(zip(idx, joint_names, strict=True)):
            q[r, k] = parse_number(row[i], line, j, src)
    return q


def check_configurations(configurations: np.ndarray, joint_names: Sequence[str]) -> np.ndarray:
    """``configurations`` as a float array of shape ``(n > 0, len(joint_names))``, finite.

    Raises:
        DataError: Another shape, or non-finite values.
    """
    q = np.asarray(configurations, dtype=float)
    if q.ndim != 2 or q.shape[1] != len(joint_names) or q.shape[0] == 0:
        raise DataError(
            f"workspace configurations must have shape (n > 0, {len(joint_names)}) for joints "
            f"{', '.join(joint_names)}; got {q.shape}"
        )
    if not np.isfinite(q).all():
        raise DataError(f"workspace configuration {int(np.flatnonzero(~np.isfinite(q).all(axis=1))[0])} is not finite")
    return q


def workspace_poses(
    model: CalibrationModel,
    position_only: bool,
    samples: int,
    seed: int,
    configurations: np.ndarray | None = None,
) -> PoseSet:
    """Workspace configurations measured as poses (or points, ``position_only``) of the measured frame.

    ``configurations`` (shape ``(n, nq)``) if given, else ``samples`` drawn uniformly in the
    joint limits with ``seed``.
    """
    joints = model.robot.joint_names
    if configurations is None:
        q = model.robot.random_configuration(np.random.default_rng(seed), size=samples)
    else:
        q = check_configurations(configurations, joints)
    n = q.shape[0]
    quat = None if position_only else np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    return PoseSet(joints, tuple(f"w{i}" for i in range(n)), q, np.zeros((n, 3)), quat)


def log_evidence(dz: np.ndarray, sigma2: float, A: np.ndarray, P: np.ndarray) -> float:
    """Linearised log marginal likelihood of a Gaussian prior ``N(0, P)`` on the scaled corrections.

    Near the least-squares estimate ``dz`` (information ``A``, residual variance ``sigma2``),
    ``dz ~ N(dz_true, sigma2 A^-1)``; with ``dz_true ~ N(0, P)``: ``dz ~ N(0, sigma2 A^-1 + P)``.
    Priors compared on the same ``dz`` (same data, same columns): the larger, the better the
    prior explains the training data (Bayesian model selection, no held-out data).
    """
    S = sigma2 * np.linalg.inv(A) + P
    sign, logdet = np.linalg.slogdet(S)
    if sign <= 0:
        return float("-inf")
    return float(-0.5 * (dz.size * np.log(2.0 * np.pi) + logdet + dz @ np.linalg.solve(S, dz)))


#: Directions whose workspace effect is below this fraction of the largest one's are not moved by
#: the workspace at all (a compliance on a joint gravity never loads, with a Gaussian prior that
#: made it identifiable): their prior is flat, and they neither shrink nor enter ``kappa``.
UNMOVED = 1e-12


def _moved(lam: np.ndarray) -> np.ndarray:
    """The directions the workspace moves (:data:`UNMOVED`)."""
    top = float(lam.max()) if lam.size else 0.0
    return lam > top * UNMOVED if top > 0 else np.zeros(lam.shape, dtype=bool)


def type2_kappa(c: np.ndarray, lam: np.ndarray, sigma2: float) -> float:
    """``kappa`` maximising the marginal likelihood of ``c_j ~ N(0, sigma2 + kappa / lam_j)``.

    Directions the workspace does not move (:func:`_moved`) have ``lam_j = 0``: an infinite
    prior variance whatever ``kappa``, so they leave it out.
    """
    moved = _moved(lam)
    if not moved.any():
        return 1.0  # (no direction to shrink: any kappa gives the same, flat, prior)
    if not moved.all():
        c, lam = c[moved], lam[moved]
    lam = np.maximum(lam, 1e-300)

    def nll(log_kappa: float) -> float:
        v = sigma2 + np.exp(log_kappa) / lam
        return float(0.5 * np.sum(np.log(v) + c**2 / v))

    lo = np.log(sigma2 * lam.min() * 1e-8)
    hi = np.log(sigma2 * lam.max() * 1e8)
    # scipy's bounded Brent step for step, without importing scipy.optimize (0.4 s)
    return float(np.exp(bounded_minimum(nll, float(lo), float(hi), xatol=1e-6)))


def workspace_prior(
    model: CalibrationModel,
    theta: np.ndarray,
    nominal: np.ndarray,
    cols: np.ndarray,
    scale: np.ndarray,
    blocks: Sequence[MeasurementBlock],
    info_rows: np.ndarray | None = None,
    samples: int = DEFAULT_SAMPLES,
    seed: int = DEFAULT_SEED,
    flat_nuisance: bool = False,
    configurations: np.ndarray | None = None,
) -> WorkspacePrior:
    """The workspace prior at the unregularised solution ``theta``.

    Args:
        model: Calibration model.
        theta: Unregularised least-squares solution (all parameters).
        nominal: Prior mean (the nominal values, all parameters).
        cols: Identifiable parameter indices.
        scale: Their column scale (:func:`pincal.estimation.identifiability.scale_columns`).
        blocks: The identification's measurement blocks (a pose set's, or any kinds').
        info_rows: Extra rows of the objective over ``cols`` (Gaussian priors), unscaled.
        samples: Workspace configurations.
        seed: Their seed.
        flat_nuisance: Leave base and tool parameters out of the prior (flat prior, profiled out).
        configurations: The workspace as given configurations ``(n, nq)`` (where the robot
            will be used) instead of ``samples`` drawn in the joint limits.
    """
    ps = model.parameters
    A, sigma2, s_ = _information(model, theta, cols, scale, blocks, info_rows, flat_nuisance)
    poses = [b.data for b in blocks if isinstance(b.data, PoseSet)]
    position_only = poses[0].position_only if poses else max(registry.kind(b.kind).tool for b in blocks) == 3
    work = workspace_poses(model, position_only, samples, seed, configurations)
    Jw = evaluate_poses(model, theta, work, kinematic=True, columns=cols[s_]).jacobian
    assert Jw is not None
    Jw = Jw * scale[s_][None, :]
    B = Jw.T @ Jw / len(work)
    lam, V = _generalised_eigen(B, A)
    dz = (theta[cols[s_]] - nominal[cols[s_]]) / scale[s_]
    c = V.T @ A @ dz
    kappa = type2_kappa(c, lam, sigma2)
    moved = _moved(lam)
    shrink = np.where(moved, 1.0 / (1.0 + np.where(moved, lam, 0.0) * sigma2 / kappa), 1.0)
    var = sigma2 + kappa / np.maximum(lam[moved], 1e-300)
    # log N(dz) = log N(c; 0, diag(var)) + log |det(V^T A)|, and det(V)^2 det(A) = 1; a flat
    # direction (not moved by the workspace) has no proper density and is left out
    evidence = float(-0.5 * np.sum(np.log(2.0 * np.pi * var) + c[moved] ** 2 / var) + 0.5 * np.linalg.slogdet(A)[1])
    linear = np.array(theta[cols], dtype=float)
    linear[s_] = nominal[cols[s_]] + scale[s_] * (V @ (shrink * c))
    b, Ub = np.linalg.eigh(B)
    rows = np.zeros((int(s_.sum()), cols.size))
    rows[:, s_] = np.sqrt(sigma2 / kappa) * (np.sqrt(np.clip(b, 0.0, None))[:, None] * Ub.T)
    order = np.argsort(-lam)
    names = tuple(ps.names[i] for i in cols[s_])
    return WorkspacePrior(
        names=names,
        kappa=kappa,
        sigma=float(np.sqrt(sigma2)),
        prior_rms=float(np.sqrt(kappa * len(names))),
        effective_parameters=float(shrink.sum()),
        excitation=_frozen(_excitation(model, theta, cols, blocks, lam[order], samples, seed, configurations)),
        rows=_frozen(rows),
        scale=_frozen(scale),
        samples=len(work),
        seed=seed,
        linear_estimate=_frozen(linear),
        log_evidence=evidence,
        source="joint limits" if configurations is None else "given configurations",
        shrink=_frozen(shrink[order]),
    )


def _excitation(
    model: CalibrationModel,
    theta: np.ndarray,
    cols: np.ndarray,
    blocks: Sequence[MeasurementBlock],
    lam: np.ndarray,
    samples: int,
    seed: int,
    configurations: np.ndarray | None,
) -> np.ndarray:
    """The excitation ratios, descending: from ``lam`` (rows in one metric) or, for whitened poses, anew.

    Whitened by per-pose covariances the data's information has no metric to compare with the
    workspace's (:func:`coverage_blocks`): the ratios are then those of :func:`excitation_ratios`.
    """
    if any(isinstance(b, PoseBlock) and b.whitening is not None for b in blocks):
        return excitation_ratios(model, theta, cols, blocks, samples, seed, configurations)[0]
    return np.maximum(lam, 0.0) * _per_configuration(blocks)


def _frozen(a: np.ndarray) -> np.ndarray:
    out = np.array(a, dtype=float)
    out.setflags(write=False)
    return out


def _per_configuration(blocks: Sequence[MeasurementBlock]) -> float:
    """What turns ``lambda`` into the excitation ratio: the configurations measured, in the rows' unit.

    The workspace's information is per configuration of pose rows [m^2]; the data's is summed
    over its configurations, in metres for a pose set alone and whitened by ``sigma`` otherwise
    (the first block's noise converts it back).
    """
    n = max(b.data.configurations for b in blocks)
    sigma = next((b.sigma for b in blocks if b.sigma is not None and b.unit == "m"), None)
    # whitened rows carry 1 / sigma^2 of the metres' information: lambda is sigma^2 times smaller
    return n * (1.0 if sigma is None else 1.0 / sigma**2)


def _information(
    model: CalibrationModel,
    theta: np.ndarray,
    cols: np.ndarray,
    scale: np.ndarray,
    blocks: Sequence[MeasurementBlock],
    info_rows: np.ndarray | None,
    flat_nuisance: bool,
) -> tuple[np.ndarray, float, np.ndarray]:
    """Information ``A`` of the prior's columns, the residual variance, and which columns those are.

    The measured objects' parameters (planes, cameras, markers) and the joint compliances always
    get a flat prior and are profiled out (Schur complement); with ``flat_nuisance``, the base and
    tool parameters too. A compliance's scale is the joint's stiffness, not the geometry's: one
    ``kappa`` for both would tie them (on FIGAROH's TIAGo data the training-only cross-validation
    gives 2.870 mm with compliances flat against 3.058 mm with them in the prior).
    Not the default: on FIGAROH's TIAGo data the training-only cross-validation prefers the
    prior on every identifiable parameter (docs/benchmarks.md).
    """
    ps = model.parameters
    problem = Problem(ps, blocks, model.length)
    if problem.streamed:  # J^T J part by part (the analysis's pass at the same point serves it)
        rows = problem.normal(theta, cols, kinematic=True)
        A = gram(rows.jacobian, rows.residual, scale)[0]  # type: ignore[arg-type]
    else:
        rows = problem.evaluate(theta, cols, jacobian=True, kinematic=True)
        assert isinstance(rows.jacobian, np.ndarray)
        Jt = rows.jacobian * scale[None, :]
        A = Jt.T @ Jt
    dof = rows.residual.size - cols.size
    sigma2 = float(rows.residual @ rows.residual) / max(dof, 1)
    if info_rows is not None and info_rows.size:
        Ps = info_rows * scale[None, :]
        A = A + Ps.T @ Ps
    kinds = [ps[ps.names[i]].kind for i in cols]
    # the measured objects (planes, cameras, markers) do not move the robot: their workspace effect
    # is zero, so their prior is flat (profiled out), as the compliances' (a stiffness, not a
    # geometric correction) and the base and tool's with flat_nuisance
    flat = (Kind.NUISANCE, Kind.COMPLIANCE) + ((Kind.BASE, Kind.TOOL) if flat_nuisance else ())
    s_ = np.array([k not in flat for k in kinds], dtype=bool)
    f_ = ~s_
    A_ss = A[np.ix_(s_, s_)]
    if f_.any():
        A_sf, A_ff = A[np.ix_(s_, f_)], A[np.ix_(f_, f_)]
        A_ss = A_ss - A_sf @ np.linalg.lstsq(A_ff, A_sf.T, rcond=None)[0]
    return A_ss, sigma2, s_


def _generalised_eigen(B: np.ndarray, A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``B v = lambda A v`` on the range of ``A`` (PD on identifiable columns): ``(lambda, V)``, ``V^T A V = I``."""
    a, U = np.linalg.eigh(A)
    ok = a > a.max() * 1e-14
    Wh = U[:, ok] / np.sqrt(a[ok])[None, :]
    lam, Q = np.linalg.eigh(Wh.T @ B @ Wh)
    return lam, Wh @ Q


def coverage_blocks(model: CalibrationModel, blocks: Sequence[MeasurementBlock]) -> list[MeasurementBlock]:
    """The blocks with each pose set's rows divided by one noise instead of whitened by its covariances.

    What the data *cover* is geometry: an excitation ratio compares the data's rows with the
    workspace's in one metric (metres, rotations times ``L``). Whitened by per-pose covariances
    the rows have no such metric; divided by the set's RMS position noise
    (:attr:`~pincal.kinds.pose_block.PoseBlock.sigma`) they have, and :func:`_per_configuration`
    converts them back exactly.
    """
    out: list[MeasurementBlock] = []
    for b in blocks:
        if isinstance(b, PoseBlock) and b.whitening is not None:
            b = PoseBlock(model, b.poses.with_covariance(None), b.name, sigma=b.sigma)
        out.append(b)
    return out


def excitation_ratios(
    model: CalibrationModel,
    theta: np.ndarray,
    cols: np.ndarray,
    blocks: Sequence[MeasurementBlock],
    samples: int = DEFAULT_SAMPLES,
    seed: int = DEFAULT_SEED,
    configurations: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """How many times less the data excite each direction than an average workspace configuration.

    The generalised eigenproblem of the workspace prior (module docstring) at ``theta``, without
    a prior: ``(ratios, directions, names)`` with ratios descending, the directions as columns
    over ``names`` (the robot's identifiable parameters; measured objects profiled out), scaled
    as :func:`pincal.estimation.identifiability.scale_columns` scales them.
    """
    from pincal.estimation.identifiability import scale_columns

    ps = model.parameters
    scale = scale_columns(ps, tuple(ps.names[i] for i in cols), model.length)
    blocks = coverage_blocks(model, blocks)
    A, _, s_ = _information(model, theta, cols, scale, blocks, None, False)
    if not s_.any():
        return np.zeros(0), np.zeros((0, 0)), ()
    position_only = max(registry.kind(b.kind).tool for b in blocks) == 3
    work = workspace_poses(model, position_only, samples, seed, configurations)
    Jw = evaluate_poses(model, theta, work, kinematic=True, columns=cols[s_]).jacobian
    assert Jw is not None
    Jw = Jw * scale[s_][None, :]
    lam, V = _generalised_eigen(Jw.T @ Jw / len(work), A)
    order = np.argsort(-lam)
    ratios = np.maximum(lam[order], 0.0) * _per_configuration(blocks)
    return ratios, V[:, order], tuple(ps.names[i] for i in cols[s_])
