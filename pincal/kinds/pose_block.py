"""The residual block of a pose set: full poses or points of the measured frame.

Residual of pose ``i`` (eq. (3), ``e_j = r_j - r_c(q_j, a)``)::

    e_i = [ p_meas - p_pred                      ]   [m]
          [ L * log3(R_pred^T R_meas)            ]   [m]  (rotation weighted by L)

and ``e_i = p_meas - p_pred`` for position-only data. With the body twists ``xi = [v; w] = G
dtheta`` of the predicted frame (:meth:`pincal.model.calibration_model.CalibrationModel.predict_frames`)
and ``R_e = R_pred^T R_meas``::

    d(p_meas - p_pred) = -R_pred v
    d log3(R_e)        = -Jlog3(R_e) R_e^T w

**Whitening.** A pose set with covariances ``C_i`` of ``[p_meas - p_pred, log3(R_e)]``
(:attr:`pincal.kinds.pose_set.PoseSet.covariance`) gives the rows ``W_i e_i`` with
``W_i = chol(D C_i D)^-1`` and ``D = diag(1, 1, 1, L, L, L)``: generalised least squares, each
pose weighted by its own noise, correlations between position and rotation included; the rows
are then dimensionless (``N(0, I)`` under the noise model). Without covariances the rows are in
metres, or divided by the block's ``sigma``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from pincal.estimation import problem as _problem
from pincal.estimation.problem import Rows
from pincal.exceptions import DataError
from pincal.geometry.linalg import Normal
from pincal.geometry.rigid import jlog3, log3
from pincal.kinds.errors import ErrorStats, Evaluation
from pincal.kinds.pose_set import PoseSet, find_duplicates
from pincal.model.calibration_model import CalibrationModel, FramePrediction, Kinematics, Workspace

#: Poses per part of a streamed block (:meth:`PoseBlock.normal`): 196,608 rows of full poses, 48
#: chunks of the QR's ``CHUNK_ROWS`` (so the streamed factor is the whole Jacobian's, bit for bit);
#: a part's regressors are 57 MB for a 6-joint arm, its Jacobian 75 MB at 48 columns.
PART_POSES = 32_768


def check_poses(model: CalibrationModel, poses: PoseSet) -> None:
    """Raise :class:`DataError` if ``poses`` does not belong to the model's robot (the same joints, in order)."""
    robot = model.robot
    if tuple(poses.joint_names) != tuple(robot.joint_names):
        raise DataError(
            f"pose set joints {', '.join(poses.joint_names)} do not match robot "
            f"{robot.name}'s independent joints {', '.join(robot.joint_names)}",
            poses.source,
        )


class PoseBlock:
    """Rows of a pose set (poses or points of the measured frame) under a calibration model.

    Args:
        model: The calibration model.
        poses: The measured poses (of the model's robot).
        name: What the rows are (``poses``, ``verification``, ...).

    Raises:
        DataError: ``poses`` belongs to another robot.
    """

    measurement = True
    unit = "m"
    _WHOLE: list[PoseBlock] = []  # (the parts of a part: it is never cut again)

    def __init__(self, model: CalibrationModel, poses: PoseSet, name: str = "poses", sigma: float | None = None):
        check_poses(model, poses)
        if sigma is not None and not sigma > 0:
            raise DataError(f"a pose set's noise sigma must be > 0 [m], got {sigma}", poses.source)
        self.model = model
        self.poses = poses
        self.name = name
        #: The whitening of each pose's rows, ``(m, k, k)`` (the poses' covariance), or None.
        self.whitening = _whitening(poses, model.length)
        if self.whitening is not None:
            assert poses.covariance is not None
            sigma = float(np.sqrt(np.mean(np.trace(poses.covariance[:, :3, :3], axis1=1, axis2=2)) / 3))
        #: The noise the rows are divided by [m] (None: rows in metres, a pose set alone); with
        #: covariances, the RMS position noise per axis they imply (the rows are whitened by them).
        self.sigma = None if sigma is None else float(sigma)
        #: Where ``sigma`` comes from, for reports ('' when the caller states it).
        self.sigma_source = ""
        self._kinematics: Kinematics | None = None
        self._parts: list[PoseBlock] | None = None
        self._workspaces: dict[tuple[bytes, bool], Workspace] = {}
        self._memo: dict[tuple[bytes, bool], tuple[np.ndarray, np.ndarray | None, Evaluation, Rows]] = {}

    @property
    def data(self) -> PoseSet:
        """The poses."""
        return self.poses

    @property
    def kind(self) -> str:
        """``pose`` or ``point``."""
        return self.poses.kind

    def check(self) -> None:
        """Raise :class:`DataError` for duplicated poses (the same joints and measurement twice)."""
        dups = find_duplicates(self.poses)
        if dups:
            shown = ", ".join(f"{a}={b}" for a, b in dups[:5])
            raise DataError(f"duplicated poses (same joints and measurement): {shown}", self.poses.source)

    def errors(self, theta: np.ndarray) -> np.ndarray:
        """Each pose's residual ``[p_meas - p_pred, log3(R_pred^T R_meas)]``, shape ``(m, 3 or 6)`` [m, rad]."""
        ev = self.evaluation(theta, jacobian=False)
        return ev.position_error if ev.rotation_error is None else np.hstack([ev.position_error, ev.rotation_error])

    def error_stats(self, theta: np.ndarray) -> ErrorStats:
        """DESIGN's metrics of the poses at ``theta``."""
        return ErrorStats.of(self.evaluation(theta, jacobian=False))

    def __repr__(self) -> str:
        kind = "points" if self.poses.position_only else "poses"
        return f"PoseBlock({len(self.poses)} {kind}, source={self.poses.source!r})"

    def __len__(self) -> int:
        return len(self.poses)

    @property
    def rows_per_pose(self) -> int:
        """3 for points, 6 for full poses."""
        return 3 if self.poses.position_only else 6

    @property
    def rows(self) -> int:
        """Number of residual rows."""
        return len(self.poses) * self.rows_per_pose

    def evaluate(self, theta: np.ndarray, columns: np.ndarray, jacobian: bool = True, kinematic: bool = False) -> Rows:
        """Rows (see the module docstring; divided by ``sigma`` when it is set) and their Jacobian over ``columns``."""
        return self._rows(self.evaluation(theta, columns, jacobian, kinematic))

    @property
    def noise(self) -> str:
        """The block's noise model, for reports: covariances (and where they come from), ``sigma`` or metres."""
        if self.whitening is not None:
            return f"per-pose covariance ({self.poses.noise or 'given'})"
        if self.sigma is None:
            return "metres (rotation times L)"
        return f"isotropic {self.sigma:.3g} m" + (f" ({self.sigma_source})" if self.sigma_source else "")

    def _rows(self, ev: Evaluation) -> Rows:
        if self.whitening is not None:
            W = self.whitening
            m, k = W.shape[0], W.shape[1]
            r = (W @ ev.residual.reshape(m, k, 1)).reshape(-1)
            J = None if ev.jacobian is None else (W @ ev.jacobian.reshape(m, k, -1)).reshape(m * k, -1)
            return Rows(r, J)
        if self.sigma is None:
            return Rows(ev.residual, ev.jacobian)
        return Rows(ev.residual / self.sigma, None if ev.jacobian is None else ev.jacobian / self.sigma)

    def rows_function(
        self, columns: np.ndarray, jacobian: bool = True, kinematic: bool = False
    ) -> Callable[[np.ndarray], Rows]:
        """:meth:`evaluate` with the columns and flags fixed: ``theta -> Rows``, in one workspace.

        What :meth:`pincal.kinds.Problem.function` calls again and again: the workspace (the
        twin configurations, the column plan, the buffers) is made once for a solve's
        evaluations. A subclass with its own rows (:meth:`evaluate` or :meth:`evaluation`
        overridden) has its own :meth:`evaluate` called.
        """
        if type(self).evaluate is not PoseBlock.evaluate or type(self).evaluation is not PoseBlock.evaluation:
            return lambda theta: self.evaluate(theta, columns, jacobian, kinematic)
        run = self._evaluator(columns, jacobian, kinematic)
        return lambda theta: self._rows(run(theta))

    def evaluation(
        self, theta: np.ndarray, columns: np.ndarray | None = None, jacobian: bool = True, kinematic: bool = False
    ) -> Evaluation:
        """Residuals, per-pose errors and (optionally) the exact Jacobian at ``theta``.

        With ``kinematic=True`` the rotation rows of the Jacobian are those of the prediction
        alone (``-L w``, as if ``R_e = I``): independent of the measurements, which is what the
        identifiability analysis should see. ``columns`` restricts the Jacobian to those
        parameter indices (default: all).
        """
        if not jacobian and self.streamed:  # part by part: their kept passes serve it
            return _joined([part.evaluation(theta, columns, False) for part in self.parts()])
        return self._evaluator(columns, jacobian, kinematic)(np.asarray(theta, dtype=float))

    @property
    def streamed(self) -> bool:
        """Whether the rows are too many for one Jacobian (:data:`pincal.estimation.problem.STREAM_ROWS`).

        A subclass with rows of its own (:meth:`evaluate` or :meth:`evaluation` overridden) is never
        streamed: its rows are asked of it whole.
        """
        own = type(self).evaluate is not PoseBlock.evaluate or type(self).evaluation is not PoseBlock.evaluation
        return not own and self._parts is not self._WHOLE and self.rows > _problem.STREAM_ROWS

    def parts(self) -> list[PoseBlock]:
        """The block cut into consecutive parts of :data:`PART_POSES` poses (made once), each with its own passes."""
        if self._parts is None:
            self._parts = [self._part(a, min(a + PART_POSES, len(self))) for a in range(0, len(self), PART_POSES)]
        return self._parts

    def _part(self, a: int, b: int) -> PoseBlock:
        poses = self.poses
        cut = PoseSet(
            poses.joint_names,
            poses.labels[a:b],
            poses.q[a:b],
            poses.position[a:b],
            None if poses.quaternion is None else poses.quaternion[a:b],
            poses.source,
            poses.lines[a:b],
            None,
            poses.noise,
        )
        if poses.quaternion is not None:
            cut.__dict__["rotation"] = poses.rotation[a:b]  # (the whole set's, converted once)
        part = PoseBlock(self.model, cut, self.name, self.sigma)
        part._parts = PoseBlock._WHOLE  # (a part is evaluated whole)
        part._kinematics = Kinematics(self.model.robot, cut.q, keep=1)  # (the last pass: mostly the solution's)
        part._kinematics.frames_from_regressor = True
        if self.whitening is not None:
            part.whitening = self.whitening[a:b]
        return part

    def normal(
        self,
        theta: np.ndarray,
        columns: np.ndarray,
        kinematic: bool = False,
        factor_scale: np.ndarray | None = None,
        both: bool = False,
    ) -> tuple[Evaluation, Rows]:
        """The evaluation (without Jacobian) and the rows at ``theta``, their Jacobian reduced part by part.

        The rows' ``jacobian`` is a :class:`pincal.geometry.linalg.Normal` (``J^T J``, ``J^T r`` and,
        with ``factor_scale``, the triangular factor of ``J diag(factor_scale)``): no Jacobian of all
        the poses is held. ``both``: the Jacobian of the other ``kinematic`` flag is reduced in the
        same pass too (one Pinocchio pass for the analysis and the solve's start), and both are
        kept: a later call at the same point and flag, over these columns or some of them, is
        answered from them (until a call at another point).
        """
        theta = np.asarray(theta, dtype=float)
        cols = np.asarray(columns, dtype=int)
        kept = self._kept(theta, cols, kinematic, factor_scale)
        if kept is not None:
            return kept
        self._memo.clear()  # (what was kept was for another point)
        flags = (kinematic, not kinematic) if both else (kinematic,)
        normals = {f: Normal(cols.size, factor_scale if f == kinematic else None) for f in flags}
        residuals: list[np.ndarray] = []
        evaluations: list[Evaluation] = []
        for part in self.parts():
            pred = part._workspace(cols, True)(theta)
            for f in flags:
                ev = _pose_rows(part.model, part.poses, pred, cols.size, True, f)
                rows = part._rows(ev)
                assert isinstance(rows.jacobian, np.ndarray)
                normals[f].add(rows.jacobian, rows.residual)
                if f == kinematic:
                    residuals.append(rows.residual)
                    evaluations.append(Evaluation(ev.residual, None, ev.position_error, ev.rotation_error))
            part.kinematics().drop_regressor()  # (the next part's pass writes its own)
        ev = _joined(evaluations)
        r = np.concatenate(residuals)
        r.setflags(write=False)
        for f in flags if both else ():
            self._memo[(theta.tobytes(), f)] = (cols, factor_scale if f == kinematic else None, ev, Rows(r, normals[f]))
        return ev, Rows(r, normals[kinematic])

    def _kept(
        self, theta: np.ndarray, cols: np.ndarray, kinematic: bool, factor_scale: np.ndarray | None
    ) -> tuple[Evaluation, Rows] | None:
        """What :meth:`normal` kept at ``theta`` for these columns (or more), or None."""
        entry = self._memo.get((theta.tobytes(), kinematic))
        if entry is None:
            return None
        kept_cols, kept_scale, ev, rows = entry
        normal = rows.jacobian
        assert isinstance(normal, Normal)
        if np.array_equal(kept_cols, cols):
            if factor_scale is None or (kept_scale is not None and np.array_equal(kept_scale, factor_scale)):
                return ev, rows
            return None
        where = {int(c): k for k, c in enumerate(kept_cols)}
        if factor_scale is not None or not all(int(c) in where for c in cols):
            return None
        return ev, Rows(rows.residual, normal.columns(np.array([where[int(c)] for c in cols], dtype=int)))

    def _workspace(self, cols: np.ndarray, twists: bool) -> Workspace:
        """The workspace of these columns (made once: a streamed solve evaluates each part again and again)."""
        key = (cols.tobytes(), twists)
        ws = self._workspaces.get(key)
        if ws is None:
            if len(self._workspaces) > 4:
                self._workspaces.clear()
            ws = self._workspaces[key] = self.model.workspace(self.poses.q, cols, twists, self.kinematics())
        return ws

    def forward(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(R_base_ee, p_base_ee)`` of every pose at ``theta`` (part by part when streamed)."""
        if not self.streamed:
            return self.model.workspace(self.poses.q, kinematics=self.kinematics()).forward(theta)
        out = [part.forward(theta) for part in self.parts()]
        return np.concatenate([R for R, _ in out]), np.concatenate([p for _, p in out])

    def kinematics(self) -> Kinematics:
        """Pinocchio's passes over the poses, shared by this block's workspaces (:class:`Kinematics`)."""
        if self._kinematics is None or self._kinematics.robot is not self.model.robot:
            self._kinematics = self.model.kinematics(self.poses.q)
        return self._kinematics

    def _evaluator(
        self, columns: np.ndarray | None, jacobian: bool, kinematic: bool
    ) -> Callable[[np.ndarray], Evaluation]:
        model, poses = self.model, self.poses
        cols = np.arange(len(model.parameters)) if columns is None else np.asarray(columns, dtype=int)
        workspace = model.workspace(poses.q, cols, twists=jacobian, kinematics=self.kinematics())

        def run(theta: np.ndarray) -> Evaluation:
            theta = np.asarray(theta, dtype=float)
            return _pose_rows(model, poses, workspace(theta), cols.size, jacobian, kinematic)

        return run


def _joined(parts: list[Evaluation]) -> Evaluation:
    """Evaluations of consecutive poses as one (no Jacobian)."""
    if len(parts) == 1:
        return Evaluation(parts[0].residual, None, parts[0].position_error, parts[0].rotation_error)
    r = np.concatenate([e.residual for e in parts])
    e_p = np.concatenate([e.position_error for e in parts])
    e_r = None if parts[0].rotation_error is None else np.concatenate([e.rotation_error for e in parts])
    for a in (r, e_p, e_r):
        if a is not None:
            a.setflags(write=False)
    return Evaluation(r, None, e_p, e_r)


def _whitening(poses: PoseSet, length: float) -> np.ndarray | None:
    """``W_i = chol(D C_i D)^-1`` of each pose (module docstring), or None without covariances."""
    C = poses.covariance
    if C is None:
        return None
    k = C.shape[1]
    d = np.ones(k)
    d[3:] = length
    Lc = np.linalg.cholesky(C * d[None, :, None] * d[None, None, :])
    W = np.linalg.inv(Lc)
    W.setflags(write=False)
    return W


def _pose_rows(
    model: CalibrationModel, poses: PoseSet, pred: FramePrediction, n: int, jacobian: bool, kinematic: bool
) -> Evaluation:
    """:class:`Evaluation` of ``poses`` from the predicted frames (and their twists)."""
    e_p = poses.position - pred.position
    m = len(poses)
    e_r = None
    if not poses.position_only:
        R_e = np.transpose(pred.rotation, (0, 2, 1)) @ poses.rotation
        e_r = log3(R_e)
        residual = np.hstack([e_p, model.length * e_r]).ravel()
    else:
        residual = e_p.ravel()
    for a in (residual, e_p, e_r):
        if a is not None:
            a.setflags(write=False)
    if not jacobian:
        return Evaluation(residual, None, e_p, e_r)
    k = 3 if poses.position_only else 6
    Mv = -pred.rotation  # d e_p = -R v
    if poses.position_only:
        J = pred.left(Mv, None)
    elif kinematic:
        J = pred.left(Mv, np.broadcast_to(-model.length * np.eye(3), (m, 3, 3)))
    else:  # d (L e_r) = -L Jlog(R_e) R_e^T w
        J = pred.left(Mv, -model.length * (jlog3(R_e, e_r) @ np.transpose(R_e, (0, 2, 1))))
    return Evaluation(residual, J.reshape(k * m, n), e_p, e_r)


def evaluate_poses(
    model: CalibrationModel,
    theta: np.ndarray,
    poses: PoseSet,
    jacobian: bool = True,
    kinematic: bool = False,
    columns: np.ndarray | None = None,
) -> Evaluation:
    """Residuals and (optionally) the exact Jacobian of ``poses`` at ``theta`` (see :class:`PoseBlock`)."""
    return PoseBlock(model, poses).evaluation(theta, columns, jacobian, kinematic)
