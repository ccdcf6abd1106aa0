"""The design space (candidates' Jacobians on the identifiable parameters) and the criteria.

``M(S) = M_0 + sum_{i in S} J_i^T J_i`` on scaled columns; criteria (maximised) ``D``: log det M,
``A``: -tr M^-1, ``E``: lambda_min(M), ``I``: -tr(B M^-1) with ``B = mean_w J_w^T J_w``, ``G``:
-max_w tr(J_w M^-1 J_w^T). Adding candidate ``i`` (Woodbury, ``C_i = I_r + J_i M^-1 J_i^T``,
``Y_i = J_i M^-1``)::

    log det(M + J_i^T J_i) = log det M + log det C_i
    (M + J_i^T J_i)^-1     = M^-1 - Y_i^T C_i^-1 Y_i

so ``tr M^-1`` drops by ``tr(C_i^-1 Y_i Y_i^T)`` and ``tr(B M^-1)`` by ``tr(C_i^-1 Y_i B Y_i^T)``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from pincal.design.kinds import kind_jacobian, measurement_kind
from pincal.estimation.identifiability import analyse, scale_columns
from pincal.exceptions import UsageError
from pincal.kinds.base import MeasurementKind
from pincal.model.calibration_model import CalibrationModel
from pincal.model.configurations import ConfigurationSet

log = logging.getLogger(__name__)

#: Criteria, in the order the summary lists them.
CRITERIA = ("D", "A", "E", "I", "G")
#: Workspace configurations of the G criterion (the first ones of the workspace).
G_SAMPLES = 200
#: Candidates evaluated exactly per E or G step (the best by a cheap criterion).
SCREEN = 48
#: Default noise of one residual row [m]: a Polaris marker's 0.35 mm RMS (3-D) per axis.
DEFAULT_NOISE = 0.2e-3


@dataclass(frozen=True, eq=False)
class DesignSpace:
    """Candidates and everything the criteria need, on the identifiable parameters.

    Attributes:
        names: Identifiable parameters (nuisance parameters included), the columns.
        units: ``m`` or ``rad`` per column.
        scale: Column scale: ``dtheta = scale * dz`` (1 for m, ``1/L`` for rad).
        candidates: The candidate configurations.
        jacobians: Scaled rows per candidate, shape ``(n, r, p)`` [m].
        base: Information of the configurations already measured, shape ``(p, p)``.
        kept: How many configurations ``base`` holds.
        kept_rows: Their number of rows.
        workspace: Scaled rows of the kind at the workspace configurations, ``(n_w, r, p)``.
        position: Scaled rows of the measured frame's position there, ``(n_w, 3, p)``.
        noise: Noise of one row [m] (with ``whitened``, only a unit: the rows carry their own noise).
        kind: The measurement kind's name.
        free: Number of free parameters of the preset (``pincal.calibrate`` needs as many rows).
        unseen: Free parameters not identifiable from the candidates (left out of the design).
        whitened: Whether each configuration's rows were whitened by its predicted covariance.
    """

    names: tuple[str, ...]
    units: tuple[str, ...]
    scale: np.ndarray
    candidates: ConfigurationSet
    jacobians: np.ndarray
    base: np.ndarray
    kept: int
    kept_rows: int
    workspace: np.ndarray
    position: np.ndarray
    noise: float
    kind: str
    free: int = 0
    unseen: tuple[str, ...] = ()
    whitened: bool = False
    _cache: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        for name in ("scale", "jacobians", "base", "workspace", "position"):
            a = np.array(getattr(self, name), dtype=float)
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @property
    def p(self) -> int:
        """Number of identifiable parameters."""
        return len(self.names)

    @property
    def rows(self) -> int:
        """Rows per configuration."""
        return int(self.jacobians.shape[1])

    def information(self, indices: np.ndarray | list[int]) -> np.ndarray:
        """``M = M_0 + sum_i J_i^T J_i`` of the candidates at ``indices``."""
        J = self.jacobians[np.asarray(indices, dtype=int)].reshape(-1, self.p)
        return self.base + J.T @ J

    @property
    def metric(self) -> np.ndarray:
        """``B = mean_w J_w^T J_w`` over the workspace."""
        W = self.workspace.reshape(-1, self.p)
        return W.T @ W / self.workspace.shape[0]


def _whitened(J: np.ndarray, C: np.ndarray, length: float, noise: float) -> np.ndarray:
    """Rows ``(n, r, p)`` whitened by ``chol(D C D)^-1`` per configuration, times ``noise``."""
    r = J.shape[1]
    d = np.ones(r)
    d[3:] = length
    W = np.linalg.inv(np.linalg.cholesky(C[:, :r, :r] * d[None, :, None] * d[None, None, :]))
    return noise * (W @ J)


def design_space(
    model: CalibrationModel,
    kind: MeasurementKind,
    candidates: ConfigurationSet,
    workspace: np.ndarray,
    keep: ConfigurationSet | None = None,
    noise: float = DEFAULT_NOISE,
    covariance: Callable[[np.ndarray], np.ndarray] | None = None,
) -> DesignSpace:
    """The candidates' Jacobians on the parameters that all candidates (and kept ones) identify.

    With ``covariance`` (``q -> (n, r, r)``, each configuration's noise in the rows' frames:
    :func:`pincal.design.plan.pose_covariance`), each configuration's rows are whitened by it and
    multiplied by ``noise``: still metres at the nominal noise, but a noisier configuration
    brings less information, as it does to the calibration (generalised least squares).

    Raises:
        UsageError: Configurations of other joints than the model's.
    """
    joints = tuple(model.robot.joint_names)
    for cs in (candidates, keep):
        if cs is not None and tuple(cs.joint_names) != joints:
            raise UsageError(f"configurations of joints {', '.join(cs.joint_names)}; the robot has {', '.join(joints)}")
    ps = model.parameters
    free = np.flatnonzero(ps.free_mask)
    q_all = candidates.q if keep is None else np.vstack([candidates.q, keep.q])
    J_all = kind_jacobian(model, kind, q_all, free)
    if covariance is not None:
        J_all = _whitened(J_all, covariance(q_all), model.length, noise)
    ident = analyse(J_all.reshape(-1, free.size), ps, model.length, q_all.shape[0])
    names = ident.identifiable
    pick = np.array([list(ps.free_names).index(n) for n in names], dtype=int)
    scale = scale_columns(ps, names, model.length)
    J = J_all[:, :, pick] * scale
    n = len(candidates)
    base = np.zeros((len(names), len(names)))
    if keep is not None:
        Jk = J[n:].reshape(-1, len(names))
        base = Jk.T @ Jk
    cols = free[pick]
    Jw = kind_jacobian(model, kind, workspace, cols) * scale
    Jp = kind_jacobian(model, measurement_kind("point"), workspace, cols) * scale
    return DesignSpace(
        names=tuple(names),
        units=tuple(ps[x].unit for x in names),
        scale=scale,
        candidates=candidates,
        jacobians=J[:n],
        base=base,
        kept=0 if keep is None else len(keep),
        kept_rows=0 if keep is None else (J.shape[0] - n) * J.shape[1],
        workspace=Jw,
        position=Jp,
        noise=float(noise),
        kind=kind.name,
        free=int(free.size),
        unseen=tuple(ident.fixed),
        whitened=covariance is not None,
    )


def search_ridge(space: DesignSpace) -> float:
    """Ridge ``eps`` of the search: ``1e-9`` of the mean diagonal of one configuration's information."""
    diag = np.einsum("nrp,nrp->", space.jacobians, space.jacobians) / (len(space.candidates) * space.p)
    return 1e-9 * max(float(diag), 1e-300)


def inverse(M: np.ndarray) -> tuple[np.ndarray, float] | None:
    """``(M^-1, log det M)``, or None when ``M`` is not positive definite."""
    try:
        L = np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        return None
    Linv = np.linalg.inv(L)
    return Linv.T @ Linv, float(2.0 * np.sum(np.log(np.diag(L))))


def _variances(W: np.ndarray, Minv: np.ndarray) -> np.ndarray:
    """``tr(J_w M^-1 J_w^T)`` per workspace configuration (``W`` of shape ``(n_w, r, p)``)."""
    flat = W.reshape(-1, W.shape[2])
    return ((flat @ Minv) * flat).sum(axis=1).reshape(W.shape[0], -1).sum(axis=1)


def objective(name: str, M: np.ndarray, space: DesignSpace) -> float:
    """The criterion ``name`` of information ``M`` (maximised; ``-inf`` when ``M`` is singular)."""
    w = np.linalg.eigvalsh(M)
    if name == "E":
        return float(max(w[0], 0.0))
    inv = inverse(M) if w[0] > 1e-12 * max(w[-1], 1e-300) else None
    if inv is None:
        return float("-inf")
    Minv, logdet = inv
    if name == "D":
        return logdet
    if name == "A":
        return -float(np.trace(Minv))
    if name == "I":
        return -float(np.trace(space.metric @ Minv))
    return -float(_variances(space.workspace[:G_SAMPLES], Minv).max())


def gains(name: str, M: np.ndarray, J: np.ndarray, space: DesignSpace) -> np.ndarray:
    """The criterion of ``M + J_i^T J_i`` for every ``J_i`` of ``J`` (``M`` positive definite)."""
    inv = inverse(M)
    assert inv is not None
    Minv, logdet = inv
    if name == "E":
        return np.linalg.eigvalsh(M[None] + np.einsum("nrp,nrq->npq", J, J))[:, 0]
    Y = J @ Minv
    C = Y @ J.transpose(0, 2, 1) + np.eye(J.shape[1])
    if name == "D":
        return logdet + np.linalg.slogdet(C)[1]
    Ci = np.linalg.inv(C)
    if name == "A":
        return -(np.trace(Minv) - ((Ci @ Y) * Y).sum(axis=(1, 2)))
    if name == "I":
        B = space.metric
        return -(np.trace(B @ Minv) - ((Ci @ (Y @ B)) * Y).sum(axis=(1, 2)))
    W = space.workspace[:G_SAMPLES]
    v0 = _variances(W, Minv)
    out = np.empty(J.shape[0])
    for s in range(0, J.shape[0], 128):  # (n, r, n_w r) per chunk
        Z = Y[s : s + 128] @ W.reshape(-1, W.shape[2]).T  # (n, r, n_w r_w)
        dec = ((Ci[s : s + 128] @ Z) * Z).sum(axis=1).reshape(Z.shape[0], W.shape[0], -1).sum(axis=2)
        out[s : s + 128] = -(v0[None, :] - dec).max(axis=1)
    return out


@dataclass(frozen=True)
class Quality:
    """Predicted quality of a configuration set (linearised at nominal, noise ``sigma`` per row).

    Attributes:
        objective: Every criterion's value (:data:`CRITERIA`, maximised; :func:`objective`).
        std: Predicted standard deviation per parameter [m, rad] (inf: not identified).
        workspace_rms: Predicted RMS position error of the measured frame over the workspace,
            ``sigma sqrt(mean_w tr(P_w M^-1 P_w^T))`` with ``P_w`` its position rows [m].
        workspace_max: The same at the worst workspace configuration [m].
        rank: Rank of ``M``.
    """

    objective: dict[str, float]
    std: np.ndarray
    workspace_rms: float
    workspace_max: float
    rank: int


def quality(space: DesignSpace, indices: np.ndarray | list[int]) -> Quality:
    """Predicted quality of the candidates at ``indices`` (with the kept configurations)."""
    M = space.information(indices)
    values = {c: objective(c, M, space) for c in CRITERIA}
    rank = int(np.linalg.matrix_rank(M))
    inv = inverse(M) if rank == space.p else None
    if inv is None:
        inf = float("inf")
        return Quality(values, np.full(space.p, inf), inf, inf, rank)
    Minv = inv[0]
    std = space.noise * np.sqrt(np.diag(Minv)) * space.scale
    var = space.noise**2 * _variances(space.position, Minv)
    return Quality(values, std, float(np.sqrt(var.mean())), float(np.sqrt(var.max())), rank)
