"""Experiment design: which configurations to measure, chosen on the identification Jacobian.

Each candidate configuration ``q_i`` gives ``r`` rows of the identification Jacobian ``J_i``
(``r x p``) on the ``p`` identifiable parameters, nuisance parameters of the measurement kind
(base, tool, ...) included, with the columns scaled as in the identifiability analysis (metres,
and radians times ``L``). With independent noise ``sigma`` per row, the configurations ``S``
(and the ones already measured, information ``M_0``) give::

    M(S) = M_0 + sum_{i in S} J_i^T J_i,        Cov(dz) ~= sigma^2 M(S)^-1

Criteria, all maximised (``B = mean_w J_w^T J_w`` over workspace configurations ``w``, the
metric of the workspace prior, :mod:`pincal.workspace`):

* ``D``: ``log det M`` (the volume of the confidence ellipsoid; the default);
* ``A``: ``-tr M^-1`` (the mean parameter variance / sigma^2);
* ``E``: ``lambda_min(M)`` (the worst-determined direction);
* ``I``: ``-tr(B M^-1)``: the mean prediction variance of the measured frame over the
  workspace / sigma^2 (I- or V-optimality): accuracy where the robot will work;
* ``G``: ``-max_w tr(J_w M^-1 J_w^T)``: the worst prediction variance over (up to
  :data:`G_SAMPLES` of) the workspace configurations.

Adding candidate ``i`` (Woodbury, ``C_i = I_r + J_i M^-1 J_i^T``, ``Y_i = J_i M^-1``)::

    log det(M + J_i^T J_i) = log det M + log det C_i
    (M + J_i^T J_i)^-1     = M^-1 - Y_i^T C_i^-1 Y_i

so ``tr M^-1`` drops by ``tr(C_i^-1 Y_i Y_i^T)`` and ``tr(B M^-1)`` by ``tr(C_i^-1 Y_i B Y_i^T)``.

Search (:func:`select`):

1. greedy forward selection, D-optimal until ``M`` has full rank, then on the criterion;
2. exchange (modified Fedorov, Cook and Nachtsheim 1980): for each chosen configuration in
   turn, the candidate that most improves the criterion when it replaces it; a swap is kept
   only if it improves the criterion, so the criterion never decreases; passes repeat until
   one changes nothing. ``E`` and ``G`` are evaluated exactly only on the :data:`SCREEN`
   candidates with the best D (resp. I) gain.
3. for ``D`` without kept configurations, the convex relaxation (approximate design weights
   ``w``, ``sum w = 1``) by the multiplicative algorithm (Titterington 1976; Silvey,
   Titterington and Torsney 1978): ``w_i <- w_i d_i / p``, ``d_i = tr(J_i M(w)^-1 J_i^T)``.
   By the Kiefer-Wolfowitz equivalence theorem ``max_i d_i >= p``, with equality at the optimum,
   and ``log det M* <= log det M(w) + p log(max_i d_i / p)`` (Atwood 1969). ``K`` configurations
   have ``log det M(S) <= p log K + log det M*``: a lower bound on the D-efficiency of the
   chosen set. Its ``K`` largest weights are a second start for the exchange (the better end
   is kept).

During the search ``M`` carries a ridge ``eps I`` (``eps = 1e-9`` of the mean diagonal of one
configuration's information) so that incomplete sets compare; reported values use ``M``.
The Jacobian is taken at the nominal parameters (standard for calibration design: the
nominal base frame and tool registration change it little).

The chosen configurations are then ordered to shorten the path (:func:`order_path`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pincal.calibration_model import CalibrationModel
from pincal.configurations import CollisionChecker, ConfigurationSet, draw_configurations, within_limits
from pincal.exceptions import DataError, UsageError
from pincal.identifiability import analyse, scale_columns
from pincal.measurement.config import MeasurementConfig
from pincal.poses import PoseSet
from pincal.residuals import PoseBlock, ResidualBlock
from pincal.robot import Robot

log = logging.getLogger(__name__)

#: Criteria, in the order the summary lists them.
CRITERIA = ("D", "A", "E", "I", "G")
#: Workspace configurations of the G criterion (the first ones of the workspace).
G_SAMPLES = 200
#: Candidates evaluated exactly per E or G step (the best by a cheap criterion).
SCREEN = 48
#: Default noise of one residual row [m]: a Polaris marker's 0.35 mm RMS (3-D) per axis.
DEFAULT_NOISE = 0.2e-3


# -- measurement kinds -----------------------------------------------------------------------


def _pose_set(model: CalibrationModel, q: np.ndarray, position_only: bool) -> PoseSet:
    n = q.shape[0]
    quat = None if position_only else np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    return PoseSet(model.robot.joint_names, tuple(f"d{i}" for i in range(n)), q, np.zeros((n, 3)), quat)


@dataclass(frozen=True)
class MeasurementKind:
    """What a measurement kind gives the design: its rows at any configurations.

    Attributes:
        name: ``pose``, ``point``, ...
        position_only: The preset's tool is a point (3 parameters), not a frame (6).
        block: ``(model, q) -> ResidualBlock`` whose kinematic Jacobian (``kinematic=True``,
            independent of measured values) has the same number of rows for every
            configuration, grouped by configuration in the order of ``q``.
    """

    name: str
    position_only: bool
    block: Callable[[CalibrationModel, np.ndarray], ResidualBlock]


#: The kinds the design knows. A new kind is one more entry; nothing else changes.
KINDS: dict[str, MeasurementKind] = {
    "pose": MeasurementKind("pose", False, lambda m, q: PoseBlock(m, _pose_set(m, q, False), "design")),
    "point": MeasurementKind("point", True, lambda m, q: PoseBlock(m, _pose_set(m, q, True), "design")),
}


def measurement_kind(name: str) -> MeasurementKind:
    """The kind ``name``.

    Raises:
        UsageError: Unknown kind (the message lists the known ones).
    """
    if name not in KINDS:
        raise UsageError(f"unknown measurement kind {name!r}: expected one of {', '.join(KINDS)}")
    return KINDS[name]


def kind_jacobian(model: CalibrationModel, kind: MeasurementKind, q: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """Kinematic Jacobian of ``kind`` at ``q`` over ``columns``, per configuration: ``(n, r, len(columns))``."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    rows = kind.block(model, q).evaluate(model.parameters.nominal, columns, jacobian=True, kinematic=True)
    J = rows.jacobian
    assert J is not None
    if J.shape[0] % q.shape[0]:
        raise DataError(
            f"kind {kind.name}: {J.shape[0]} rows for {q.shape[0]} configurations is not a whole number each"
        )
    return J.reshape(q.shape[0], -1, columns.size)


# -- candidates ------------------------------------------------------------------------------


def tracker_visibility(model: CalibrationModel, config: MeasurementConfig) -> Callable[[np.ndarray], np.ndarray]:
    """``q -> mask``: every marker of every tool inside the tracker's volume (nominal kinematics).

    Tools whose frame is ``ref`` stand still in the reference frame; the others ride on the
    measured frame: ``p_ref = T_ref_ee(q) * marker``.

    Raises:
        DataError: The configuration has no ``[tracker]`` section.
    """
    volume = config.tracker
    if volume is None:
        raise DataError("the measurement configuration has no [tracker] section (pose and volume)", config.source)
    fixed = [t.markers for t in config.tools.values() if t.frame == "ref"]
    moving = [t.markers for t in config.tools.values() if t.frame != "ref"]
    still = bool(np.all(volume.contains(np.vstack(fixed)))) if fixed else True

    def visible(q: np.ndarray) -> np.ndarray:
        q = np.atleast_2d(q)
        if not still:
            return np.zeros(q.shape[0], dtype=bool)
        if not moving:
            return np.ones(q.shape[0], dtype=bool)
        R, p = model.predict(model.parameters.nominal, q)
        markers = np.vstack(moving)
        points = np.einsum("mij,kj->mki", R, markers) + p[:, None, :]
        return np.asarray(volume.contains(points).all(axis=1), dtype=bool)

    return visible


@dataclass(frozen=True)
class Validity:
    """The checks a candidate configuration must pass.

    Attributes:
        robot: The robot (joint limits).
        checker: Self-collision and floor checks, or None.
        visible: ``q -> mask`` of configurations the tracker sees (both tools in its volume), or None.
    """

    robot: Robot
    checker: CollisionChecker | None = None
    visible: Callable[[np.ndarray], np.ndarray] | None = None

    def reasons(self, q: np.ndarray) -> list[str | None]:
        """Why each configuration of ``q`` is invalid (None: valid)."""
        q = np.atleast_2d(q)
        out: list[str | None] = [None] * q.shape[0]
        inside = within_limits(self.robot, q, 1e-12)
        seen = self.visible(q) if self.visible is not None else np.ones(q.shape[0], dtype=bool)
        for i in range(q.shape[0]):
            if not inside[i]:
                out[i] = "outside the joint limits"
            elif self.checker is not None and (hit := self.checker.collision(q[i])) is not None:
                out[i] = f"collision of {hit}"
            elif not seen[i]:
                out[i] = "a tool outside the tracker's measurement volume"
        return out


def draw_candidates(validity: Validity, n: int, rng: np.random.Generator, margin: float = 0.0) -> ConfigurationSet:
    """``n`` valid configurations, uniform in the joint limits (:func:`draw_configurations`), seen by the tracker.

    Raises:
        UsageError: Too few of the draws are valid (says how many).
    """
    robot, drawn = validity.robot, 0
    out: list[np.ndarray] = []
    while sum(x.shape[0] for x in out) < n and drawn < 50 * n + 1000:
        batch = draw_configurations(robot, max(16, n), rng, margin, validity.checker)
        drawn += batch.shape[0]
        if validity.visible is not None:
            batch = batch[validity.visible(batch)]
        out.append(batch)
    q = np.vstack(out)[:n] if out else np.zeros((0, robot.nq))
    if q.shape[0] < n:
        raise UsageError(f"only {q.shape[0]} of {n} candidates are seen by the tracker in {drawn} valid draws")
    return ConfigurationSet.of(robot.joint_names, q, prefix="c")


# -- the design space ------------------------------------------------------------------------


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
        noise: Noise of one row [m].
        kind: The measurement kind's name.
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


def design_space(
    model: CalibrationModel,
    kind: MeasurementKind,
    candidates: ConfigurationSet,
    workspace: np.ndarray,
    keep: ConfigurationSet | None = None,
    noise: float = DEFAULT_NOISE,
) -> DesignSpace:
    """The candidates' Jacobians on the parameters that all candidates (and kept ones) identify.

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
    ident = analyse(J_all.reshape(-1, free.size), ps, model.length, q_all.shape[0])
    if ident.deficient:
        log.info(
            "design on the %d identifiable of %d free parameters (%s not identifiable from these candidates)",
            len(ident.identifiable),
            free.size,
            ", ".join(ident.fixed),
        )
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
    Jp = kind_jacobian(model, KINDS["point"], workspace, cols) * scale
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
    )


# -- criteria --------------------------------------------------------------------------------


def _ridge(space: DesignSpace) -> float:
    diag = np.einsum("nrp,nrp->", space.jacobians, space.jacobians) / (len(space.candidates) * space.p)
    return 1e-9 * max(float(diag), 1e-300)


def _inverse(M: np.ndarray) -> tuple[np.ndarray, float] | None:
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
    inv = _inverse(M) if w[0] > 1e-12 * max(w[-1], 1e-300) else None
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


def _gains(name: str, M: np.ndarray, J: np.ndarray, space: DesignSpace) -> np.ndarray:
    """The criterion of ``M + J_i^T J_i`` for every ``J_i`` of ``J`` (``M`` positive definite)."""
    inv = _inverse(M)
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


def _best(name: str, M: np.ndarray, pool: np.ndarray, space: DesignSpace) -> tuple[int, float]:
    """Best candidate of ``pool`` to add to ``M`` and the criterion it gives."""
    J = space.jacobians[pool]
    if name in ("E", "G") and pool.size > SCREEN:
        cheap = _gains("D" if name == "E" else "I", M, J, space)
        top = np.argsort(-cheap, kind="stable")[:SCREEN]
        vals = _gains(name, M, J[top], space)
        b = int(np.argmax(vals))
        return int(pool[top[b]]), float(vals[b])
    vals = _gains(name, M, J, space)
    b = int(np.argmax(vals))
    return int(pool[b]), float(vals[b])


# -- search ----------------------------------------------------------------------------------


def _greedy(name: str, space: DesignSpace, k: int, ridge: np.ndarray, allowed: np.ndarray) -> list[int]:
    chosen: list[int] = []
    M = space.base + ridge
    for _ in range(k):
        pool = np.flatnonzero(allowed)
        full = np.linalg.matrix_rank(M - ridge) >= space.p if chosen or space.kept else False
        i, _ = _best(name if full else "D", M, pool, space)
        chosen.append(i)
        allowed[i] = False
        M = M + space.jacobians[i].T @ space.jacobians[i]
    return chosen


def _exchange(
    name: str, space: DesignSpace, chosen: list[int], ridge: np.ndarray, allowed: np.ndarray, max_passes: int
) -> tuple[list[int], list[float]]:
    """Modified Fedorov exchange; returns the set and the criterion after each accepted swap."""
    chosen = list(chosen)
    M = space.information(chosen) + ridge
    value = objective(name, M, space)
    history = [value]
    for _ in range(max_passes):
        swapped = False
        for slot in range(len(chosen)):
            j = chosen[slot]
            without = M - space.jacobians[j].T @ space.jacobians[j]
            pool = np.flatnonzero(allowed)
            if not pool.size:
                return chosen, history
            i, _ = _best(name, without, pool, space)
            M_new = space.information([*chosen[:slot], i, *chosen[slot + 1 :]]) + ridge
            new = objective(name, M_new, space)
            if new > value + 1e-10 * (1.0 + abs(value)):
                allowed[j], allowed[i] = True, False
                chosen[slot], M, value = i, M_new, new
                history.append(value)
                swapped = True
        if not swapped:
            break
    return chosen, history


def relaxation(space: DesignSpace, iterations: int = 300, tol: float = 1e-3) -> tuple[np.ndarray, float]:
    """Approximate D-optimal weights on the candidates and the bound on ``log det`` of one unit of weight.

    Multiplicative algorithm ``w_i <- w_i d_i / p`` (module docstring); stops when
    ``max d_i / p < 1 + tol``. Returns ``(w, log det M(w) + p log(max d / p))``: no design with
    total weight 1 has a larger ``log det``.
    """
    J, p = space.jacobians, space.p
    w = np.full(J.shape[0], 1.0 / J.shape[0])
    bound = float("inf")
    flat = J.reshape(-1, p)
    for _ in range(iterations):
        Jw = (J * np.sqrt(w)[:, None, None]).reshape(-1, p)
        inv = _inverse(Jw.T @ Jw)
        if inv is None:
            raise UsageError("the candidates do not identify the parameters")
        Minv, logdet = inv
        d = ((flat @ Minv) * flat).sum(axis=1).reshape(J.shape[0], -1).sum(axis=1)
        bound = min(bound, logdet + p * float(np.log(d.max() / p)))
        if d.max() / p < 1.0 + tol:
            break
        w = w * d / p
        w /= w.sum()
    return w, bound


@dataclass(frozen=True)
class Selection:
    """A chosen set and how the search got there.

    Attributes:
        indices: Chosen candidates (search order).
        criterion: The criterion.
        history: Criterion after the greedy start and after each accepted exchange (with the
            search's ridge), of the start that won.
        start: ``greedy`` or ``relaxation``.
        bound: Upper bound on ``log det M`` for ``K`` configurations (D without kept ones), or None.
    """

    indices: np.ndarray
    criterion: str
    history: np.ndarray
    start: str
    bound: float | None = None


def check_size(space: DesignSpace, k: int) -> None:
    """Refuse a ``k`` the candidates cannot give or that cannot identify the parameters.

    Raises:
        UsageError: More configurations than candidates, or too few rows.
    """
    n = len(space.candidates)
    if k < 1 or k > n:
        raise UsageError(f"--select {k}: choose between 1 and the {n} candidates (draw or give more candidates)")
    rows = space.kept_rows + k * space.rows
    if rows < space.p:
        need = -(-(space.p - space.kept_rows) // space.rows)
        raise UsageError(
            f"--select {k}: {k} configurations give {rows} rows, fewer than the {space.p} identifiable "
            f"parameters; select at least {need}"
        )


def select(space: DesignSpace, k: int, criterion: str = "D", max_passes: int = 20, relax: bool = True) -> Selection:
    """``k`` candidates maximising ``criterion`` (greedy, then exchange; module docstring).

    Raises:
        UsageError: Unknown criterion, or a ``k`` that :func:`check_size` refuses.
    """
    if criterion not in CRITERIA:
        raise UsageError(f"unknown criterion {criterion!r}: expected one of {', '.join(CRITERIA)}")
    check_size(space, k)
    ridge = _ridge(space) * np.eye(space.p)
    n = len(space.candidates)
    starts = [("greedy", _greedy(criterion, space, k, ridge, np.ones(n, dtype=bool)))]
    bound = None
    if criterion == "D" and not space.kept and relax:
        if "relaxation" not in space._cache:  # the same for every k
            space._cache["relaxation"] = relaxation(space)
        w, unit = space._cache["relaxation"]
        bound = space.p * float(np.log(k)) + unit
        starts.append(("relaxation", list(np.argsort(-w, kind="stable")[:k])))
    best: Selection | None = None
    for start, chosen in starts:
        allowed = np.ones(n, dtype=bool)
        allowed[chosen] = False
        final, history = _exchange(criterion, space, chosen, ridge, allowed, max_passes)
        if best is None or history[-1] > best.history[-1]:
            best = Selection(np.array(final, dtype=int), criterion, np.array(history), start, bound)
    assert best is not None
    return best


# -- path ------------------------------------------------------------------------------------


def path_length(q: np.ndarray) -> float:
    """Sum of ``max_j |q_{k+1, j} - q_{k, j}|`` along the rows of ``q`` [rad or m]."""
    return float(np.abs(np.diff(q, axis=0)).max(axis=1).sum()) if len(q) > 1 else 0.0


def order_path(q: np.ndarray, start: np.ndarray | None = None, passes: int = 50) -> np.ndarray:
    """Measuring order of the configurations ``q``: nearest neighbour, then 2-opt.

    The distance of two configurations is ``max_j |dq_j|``, the time of a synchronous
    point-to-point move at equal joint speeds. The path is open; it starts at the configuration
    nearest to ``start`` (e.g. the robot's home or the last configuration measured), or at the
    first one. 2-opt reverses a segment whenever that shortens the path, until no reversal does.

    Returns:
        The order, a permutation of ``range(len(q))``.
    """
    n = q.shape[0]
    if n < 3:
        return np.arange(n)
    D = np.abs(q[:, None, :] - q[None, :, :]).max(axis=2)
    first = 0 if start is None else int(np.argmin(np.abs(q - start).max(axis=1)))
    order, left = [first], set(range(n)) - {first}
    while left:
        last = order[-1]
        nxt = min(left, key=lambda j: (D[last, j], j))
        order.append(nxt)
        left.remove(nxt)
    o = np.array(order)
    for _ in range(passes):
        better = False
        for a in range(1, n - 1):
            # reverse o[a..b]: edges (a-1, a) and (b, b+1) become (a-1, b) and (a, b+1)
            ends = np.arange(a + 1, n)
            after = np.append(o[ends[:-1] + 1], -1)
            old = D[o[a - 1], o[a]] + np.where(after >= 0, D[o[ends], after], 0.0)
            new = D[o[a - 1], o[ends]] + np.where(after >= 0, D[o[a], after], 0.0)
            gain = old - new
            k = int(np.argmax(gain))
            if gain[k] > 1e-12:
                o[a : ends[k] + 1] = o[a : ends[k] + 1][::-1]
                better = True
        if not better:
            break
    return o


# -- quality and the whole job ---------------------------------------------------------------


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
    inv = _inverse(M) if rank == space.p else None
    if inv is None:
        inf = float("inf")
        return Quality(values, np.full(space.p, inf), inf, inf, rank)
    Minv = inv[0]
    std = space.noise * np.sqrt(np.diag(Minv)) * space.scale
    var = space.noise**2 * _variances(space.position, Minv)
    return Quality(values, std, float(np.sqrt(var.mean())), float(np.sqrt(var.max())), rank)


@dataclass(frozen=True, eq=False)
class Design:
    """The chosen configurations, in measuring order, and what they are predicted to give.

    Attributes:
        configurations: The chosen configurations, in the order to measure them.
        selection: How they were chosen (indices in search order, criterion history).
        space: The design space (candidates, parameters).
        designed: Predicted quality of the chosen set.
        random: Predicted quality of uniform random sets of the same size from the candidates.
        path: Length of the measuring path [rad or m] (:func:`path_length`).
        path_unordered: Its length in the search order.
        robot: Robot name; ``preset``: the preset's name.
        preset: The preset's name.
    """

    configurations: ConfigurationSet
    selection: Selection
    space: DesignSpace
    designed: Quality
    random: tuple[Quality, ...]
    path: float
    path_unordered: float
    robot: str = ""
    preset: str = ""

    @property
    def efficiency(self) -> float | None:
        """Lower bound on the D-efficiency ``(det M / det M*)^(1/p)`` (relaxation bound), or None."""
        b = self.selection.bound
        return None if b is None else float(np.exp((self.designed.objective["D"] - b) / self.space.p))

    def _median(self, values: list[float]) -> float:
        return float(np.median(values)) if values else float("nan")

    def summary(self) -> str:
        """Lines for people: criterion, predicted std and workspace RMS, designed against random."""
        s, sel, ran = self.space, self.selection, self.random
        kept = f" + {s.kept} kept" if s.kept else ""
        bound = f"; D-efficiency >= {self.efficiency:.1%} (relaxation bound)" if self.efficiency is not None else ""
        lines = [
            f"design: {len(self.configurations)} of {len(s.candidates)} candidates{kept}, criterion "
            f"{sel.criterion} ({self.robot}, {self.preset} preset, {s.kind} rows, {s.p} identifiable "
            f"parameters, noise {s.noise * 1e3:.2f} mm per row)",
            f"search: {sel.start} start + {len(sel.history) - 1} exchanges{bound}",
            f"path: {self.path:.2f} (sum of the largest joint move per step), {self.path_unordered:.2f} unordered",
            "",
            f"{'':34}{'designed':>12}{f'random (median of {len(ran)})':>26}",
        ]
        rows = [
            (f"criterion {c} ({_LABEL[c]})", self.designed.objective[c], [x.objective[c] for x in ran])
            for c in CRITERIA
        ]
        rows.append(
            ("predicted workspace RMS [mm]", self.designed.workspace_rms * 1e3, [x.workspace_rms * 1e3 for x in ran])
        )
        rows.append(
            ("predicted workspace max [mm]", self.designed.workspace_max * 1e3, [x.workspace_max * 1e3 for x in ran])
        )
        lines += [f"{name:34}{a:12.4g}{self._median(b):26.4g}" for name, a, b in rows]
        deficient = sum(x.rank < s.p for x in ran)
        if deficient:
            lines.append(f"{deficient} of {len(ran)} random sets do not identify every parameter")
        lines += ["", f"{'predicted std':34}{'designed':>12}{'random':>26}"]
        for i, (name, unit) in enumerate(zip(s.names, s.units, strict=True)):
            label = f"{name} [{'mm' if unit == 'm' else 'mrad'}]"
            b = self._median([x.std[i] * 1e3 for x in ran])
            lines.append(f"{label:34}{self.designed.std[i] * 1e3:12.4g}{b:26.4g}")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """The summary as data (SI units; None for infinite values)."""

        def num(v: float) -> float | None:
            return float(v) if np.isfinite(v) else None

        def q(x: Quality) -> dict:
            return {
                "criteria": {c: num(v) for c, v in x.objective.items()},
                "std": {n: num(v) for n, v in zip(self.space.names, x.std, strict=True)},
                "workspace_rms_m": num(x.workspace_rms),
                "workspace_max_m": num(x.workspace_max),
                "rank": x.rank,
            }

        return {
            "robot": self.robot,
            "preset": self.preset,
            "kind": self.space.kind,
            "criterion": self.selection.criterion,
            "selected": list(self.configurations.labels),
            "candidates": len(self.space.candidates),
            "kept": self.space.kept,
            "noise_m": self.space.noise,
            "parameters": list(self.space.names),
            "start": self.selection.start,
            "exchanges": len(self.selection.history) - 1,
            "d_efficiency_lower_bound": None if self.efficiency is None else num(self.efficiency),
            "path": self.path,
            "path_unordered": self.path_unordered,
            "designed": q(self.designed),
            "random": [q(x) for x in self.random],
        }


_LABEL = {"D": "log det M", "A": "-tr M^-1", "E": "lambda_min", "I": "-mean pred. var.", "G": "-max pred. var."}


def random_sets(space: DesignSpace, k: int, rng: np.random.Generator, draws: int) -> list[np.ndarray]:
    """``draws`` uniform random subsets of ``k`` candidates."""
    n = len(space.candidates)
    return [rng.choice(n, size=k, replace=False) for _ in range(draws)]


def plan(
    space: DesignSpace,
    k: int,
    criterion: str = "D",
    rng: np.random.Generator | None = None,
    draws: int = 20,
    start: np.ndarray | None = None,
    names: tuple[str, str] = ("", ""),
) -> Design:
    """Choose ``k`` configurations, order them and compare them with random sets of the same size.

    Args:
        space: The design space (:func:`design_space`).
        k: How many configurations to choose.
        criterion: One of :data:`CRITERIA`.
        rng: Random generator of the random sets (default seed 0).
        draws: Number of random sets.
        start: Where the measuring path starts (e.g. the last kept configuration), or None.
        names: Robot and preset names, for the summary.

    Raises:
        UsageError: Unknown criterion, too many or too few configurations.
    """
    sel = select(space, k, criterion)
    q = space.candidates.q[sel.indices]
    order = order_path(q, start)
    rng = rng if rng is not None else np.random.default_rng(0)
    others = tuple(quality(space, idx) for idx in random_sets(space, k, rng, draws))
    chosen = space.candidates.subset(sel.indices[order])
    return Design(
        configurations=chosen,
        selection=sel,
        space=space,
        designed=quality(space, sel.indices),
        random=others,
        path=path_length(q[order]),
        path_unordered=path_length(q),
        robot=names[0],
        preset=names[1],
    )


def exclude_kept(candidates: ConfigurationSet, keep: ConfigurationSet | None, atol: float = 1e-9) -> ConfigurationSet:
    """The candidates without the ones equal to a kept configuration (within ``atol`` [rad or m])."""
    if keep is None or not len(candidates):
        return candidates
    d = np.abs(candidates.q[:, None, :] - keep.q[None, :, :]).max(axis=2).min(axis=1)
    out = np.flatnonzero(d > atol)
    if out.size < len(candidates):
        log.info("%d candidates are already kept: not candidates", len(candidates) - out.size)
    return candidates.subset(out)


def valid_candidates(candidates: ConfigurationSet, validity: Validity) -> ConfigurationSet:
    """The valid candidates; the others are dropped with one note (how many, the first reasons)."""
    reasons = validity.reasons(candidates.q)
    bad = [(label, r) for label, r in zip(candidates.labels, reasons, strict=True) if r is not None]
    if bad:
        shown = "; ".join(f"{label}: {r}" for label, r in bad[:3])
        log.warning(
            "%d of %d candidates dropped (%s%s)", len(bad), len(candidates), shown, "; ..." if len(bad) > 3 else ""
        )
    return candidates.subset([i for i, r in enumerate(reasons) if r is None])


@dataclass(frozen=True, eq=False)
class DesignProblem:
    """Everything :func:`plan` needs, built from the command line's inputs.

    Attributes:
        space: The design space.
        model: The calibration model at nominal.
        validity: The checks the candidates passed.
        start: Where the measuring path starts (the last kept configuration, or home).
        robot: Robot name.
        preset: Preset name.
    """

    space: DesignSpace
    model: CalibrationModel
    validity: Validity
    start: np.ndarray
    robot: str
    preset: str


def design_model(robot: Robot, preset: str | None, kind: MeasurementKind) -> CalibrationModel:
    """The calibration model to design on: the preset for the kind, at nominal (the paper's base for the linkage)."""
    from pincal.paper_data import PAPER_BASE
    from pincal.pipeline import default_preset
    from pincal.presets import make_preset

    name = preset if preset is not None else default_preset(robot)
    base = dict(PAPER_BASE) if robot.name == "linkage" else None
    return CalibrationModel(robot, make_preset(name, robot, kind.position_only, base))


def design_problem(
    *,
    robot: str | Path | Robot = "linkage",
    frame: str | None = None,
    preset: str | None = None,
    kind: MeasurementKind | None = None,
    joints: tuple[str, ...] | None = None,
    candidates: int | None = 1000,
    candidates_file: str | Path | None = None,
    keep_file: str | Path | None = None,
    workspace_file: str | Path | None = None,
    config_file: str | Path | None = None,
    floor: float | None = 0.0,
    samples: int = 1000,
    noise: float = DEFAULT_NOISE,
    rng: np.random.Generator | None = None,
) -> DesignProblem:
    """Robot, held joints, model, candidates (drawn or read, then checked), kept set and workspace.

    Args:
        robot: ``linkage``, ``ur5``, ``panda``, a URDF path or a loaded robot.
        frame: Measured frame (default: the robot's end frame).
        preset: Preset name or TOML (default: ``paper`` for the linkage, ``offsets`` otherwise).
        kind: Measurement kind (default ``pose``).
        joints: Joint columns of the configurations; the robot's other joints are held at
            their neutral value (default: every joint).
        candidates: Number of candidates to draw (ignored with ``candidates_file``).
        candidates_file: Configurations CSV of the candidates (invalid ones are dropped with a note).
        keep_file: Configurations (or pose set) already measured.
        workspace_file: Configurations where the robot will work (default: ``samples`` valid
            draws in the joint limits).
        config_file: Measurement configuration TOML with a ``[tracker]`` section (default: the
            linkage's, for the linkage).
        floor: Floor height [m] for the collision checks, or None.
        samples: Workspace samples drawn without ``workspace_file``.
        noise: Noise of one residual row [m].
        rng: Random generator of the draws (default seed 0).

    Raises:
        UsageError, DataError: Bad inputs (each says what would be valid).
    """
    from pincal.configurations import read_configurations
    from pincal.measurement.config import default_config_path, load_config
    from pincal.pipeline import robot_for_joints
    from pincal.robot import load_robot

    kind = kind or KINDS["pose"]
    rng = rng if rng is not None else np.random.default_rng(0)
    loaded = robot if isinstance(robot, Robot) else load_robot(robot, frame)
    if joints is not None:
        loaded = robot_for_joints(loaded, tuple(joints))
    model = design_model(loaded, preset, kind)
    names = loaded.joint_names
    checker: CollisionChecker | None = CollisionChecker(loaded, floor)
    if checker is not None and not checker.available:
        checker = None
    if config_file is None and loaded.name == "linkage":
        config_file = default_config_path()
    visible = None
    if config_file is not None:
        config = load_config(config_file)
        visible = tracker_visibility(model, config) if config.tracker is not None else None
    validity = Validity(loaded, checker, visible)
    keep = read_configurations(keep_file, names) if keep_file is not None else None
    if candidates_file is not None:
        pool = valid_candidates(read_configurations(candidates_file, names), validity)
    else:
        pool = draw_candidates(validity, int(candidates or 0), rng)
    pool = exclude_kept(pool, keep)
    if not len(pool):
        raise UsageError("no valid candidate configurations left (see the notes above)")
    if workspace_file is not None:
        work = read_configurations(workspace_file, names).q
    else:
        work = draw_candidates(Validity(loaded, checker), samples, rng).q
    space = design_space(model, kind, pool, work, keep, noise)
    start = keep.q[-1] if keep is not None else loaded.neutral()
    return DesignProblem(space, model, validity, start, loaded.name, model.parameters.name)
