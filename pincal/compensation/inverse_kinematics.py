"""Inverse kinematics of the measured frame under one parameter vector of a calibration model.

The pose is the calibration model's prediction ``T_ref_ee(q) = T_base_ref^-1 T_base_ee(q)``,
evaluated on the twin model with the placements of ``theta`` (:meth:`CalibrationModel.apply`) at
the expanded configuration ``q_twin = E q + c`` (mimic joints filled in, :attr:`Robot.expansion`).

Residual of a target ``(R_t, p_t)``, the identification's pose residual (``docs/notation.md``)
with the target in place of the measurement::

    r(q) = [ p_t - p(q)                 ]   [m]
           [ L * log3(R(q)^T R_t)       ]   [m]   (rotation weighted by L)

and ``r(q) = p_t - p(q)`` for a position-only target. With the body Jacobian of the measured
frame ``J(q) = J_twin(q_twin) E = [J_v; J_w]`` (Pinocchio's LOCAL frame Jacobian on the twin,
chained through the expansion), a joint step ``dq`` moves the frame by the body twist
``J dq``, ``T <- T exp6(J dq)``, so (``R_e = R^T R_t``; ``Jlog3`` the right Jacobian of log3)::

    d(p_t - p) / dq      = -R J_v
    d log3(R_e) / dq     = -Jlog3(R_e) R_e^T J_w

The configuration minimising ``|r(q)|^2`` inside the joint limits is found by the project's
bounded Levenberg-Marquardt (:func:`pincal.estimation.solvers.levenberg_marquardt`: damped least squares,
``(D^T D + mu I) dq = -D^T r`` with ``D = dr/dq``, an active set on the limits), started from a
given configuration. A redundant robot (the panda: 7 joints for a 6-D pose; the linkage for a
position) has a singular ``D^T D``: the damping is kept above :data:`MIN_DAMPING` of its first
scale, so the damped system stays well above rounding and the steps, whose component along the
self-motion is only rounding divided by ``mu``, do not drift from the start. A robot with fewer
degrees of freedom than the target's rows (the linkage: 4 joints for a 6-D pose) gets the
least-squares closest pose in this metric.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from pincal.estimation.solvers import levenberg_marquardt
from pincal.model.calibration_model import CalibrationModel

#: Joint limits at least this large [rad or m] are no limits (URDFs write 1e308 for "none").
UNLIMITED = 1e6
#: A solution is (near) singular when the residual Jacobian's smallest singular value (of the
#: ``min(rows, nq)``) is below this fraction of its largest. Measured on ur5 targets: 1e-9 to
#: 3e-5 where the solver stops on a target it cannot reach near a singularity (it approaches a
#: stretched elbow only asymptotically), 7e-3 and more at 28 reachable targets.
SINGULAR = 1e-3
#: Solver iterations per target: near a singular configuration a reachable panda target took 240.
MAX_ITERATIONS = 500
#: Floor of the solver's damping, relative to its first value's scale ``max diag(D^T D)``.
MIN_DAMPING = 1e-12


@dataclass(frozen=True)
class IKSolution:
    """One inverse-kinematics solve.

    Attributes:
        q: The configuration found [rad or m], read-only.
        position_error: ``|p_t - p(q)|`` [m].
        rotation_error: ``|log3(R(q)^T R_t)|`` [rad], or None for a position-only target.
        iterations: Damped least-squares steps tried (0: the start already solved it).
        converged: Whether a tolerance test of the solver ended the solve (not the iteration cap).
        at_limit: Joints that end on one of their limits, e.g. ``("j2 = -0.8 at its lower limit -0.8",)``.
        singular: Whether the residual Jacobian (nearly) loses rank at ``q`` (:data:`SINGULAR`): a
            target not reached there is beyond the edge of the workspace, or on the other side
            of a singularity that no small correction crosses.
    """

    q: np.ndarray
    position_error: float
    rotation_error: float | None
    iterations: int
    converged: bool
    at_limit: tuple[str, ...]
    singular: bool = False

    def __post_init__(self) -> None:
        q = np.array(self.q, dtype=float)
        q.setflags(write=False)
        object.__setattr__(self, "q", q)

    def within(self, position_tolerance: float, rotation_tolerance: float) -> bool:
        """True when the remaining errors are within the tolerances [m, rad]."""
        rot = self.rotation_error is None or self.rotation_error <= rotation_tolerance
        return self.position_error <= position_tolerance and rot


class InverseKinematics:
    """Inverse kinematics of the measured frame of ``model`` with the parameters ``theta``.

    Args:
        model: The calibration model (robot, parameter set, characteristic length ``L``).
        theta: Parameter values [m, rad]: the nominal values for the controller's model, the
            identified ones for the calibrated robot.
        max_iterations: Solver iterations per target.

    A workspace object: it holds its own twin model and Pinocchio data (not thread-safe).
    """

    def __init__(self, model: CalibrationModel, theta: np.ndarray, max_iterations: int = MAX_ITERATIONS):
        robot = model.robot
        self.robot = robot
        self.length = model.length
        self.max_iterations = int(max_iterations)
        self._model = model.apply(np.asarray(theta, dtype=float))
        self._data = self._model.createData()
        self._fid = robot.frame_id(robot.frame)
        self._E, self._c = robot.expansion
        self._T_ref_base = model.base_pose(np.asarray(theta, dtype=float)).inverse()
        self._R_ref_base = np.array(self._T_ref_base.rotation)
        self._p_ref_base = np.array(self._T_ref_base.translation)
        lo = np.array(robot.model.lowerPositionLimit, dtype=float)
        hi = np.array(robot.model.upperPositionLimit, dtype=float)
        self.lower = np.where(np.abs(lo) < UNLIMITED, lo, -np.inf)
        self.upper = np.where(np.abs(hi) < UNLIMITED, hi, np.inf)

    def __repr__(self) -> str:
        return f"InverseKinematics({self.robot.name}, frame={self.robot.frame!r}, length={self.length})"

    def frame(self, q: np.ndarray, jacobian: bool = False) -> tuple[pin.SE3, np.ndarray | None]:
        """``T_ref_ee(q)`` and, with ``jacobian``, its body Jacobian ``J = J_twin E``, shape ``(6, nq)``."""
        q_twin = self._E @ np.asarray(q, dtype=float) + self._c
        model, data = self._model, self._data
        if jacobian:
            pin.computeJointJacobians(model, data, q_twin)
        else:
            pin.forwardKinematics(model, data, q_twin)
        H = pin.updateFramePlacement(model, data, self._fid).homogeneous
        R, p = self.from_base(H[None])
        J = pin.getFrameJacobian(model, data, self._fid, pin.LOCAL) @ self._E if jacobian else None
        return pin.SE3(R[0], p[0]), J

    def from_base(self, T_base_ee: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(R_ref_ee, p_ref_ee)`` of frames in the base, ``T_base_ee`` shape ``(n, 4, 4)``.

        ``T_ref_ee = T_ref_base T_base_ee`` written out term by term, without BLAS or Eigen: one
        target (:meth:`frame`) and a batch (:mod:`pincal.compensation.batch`) get the same bits,
        so a calibration equal to the nominal model leaves a nominal pose's command unchanged.
        """
        A, t = self._R_ref_base, self._p_ref_base
        m = len(T_base_ee)
        rows = np.ascontiguousarray(np.transpose(T_base_ee[:, :3, :], (1, 0, 2)))  # row k of every frame: (3, m, 4)
        T, term = np.empty((3, m, 4)), np.empty((m, 4))
        for i in range(3):  # row i of [R p] = sum_k A[i, k] (row k of T_base_ee), k in order
            np.multiply(rows[0], A[i, 0], out=T[i])
            for k in (1, 2):
                np.multiply(rows[k], A[i, k], out=term)
                T[i] += term
        T = np.transpose(T, (1, 0, 2))
        return np.ascontiguousarray(T[:, :, :3]), T[:, :, 3] + t

    def poses(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(R_ref_ee, p_ref_ee)`` at configurations ``q`` of shape ``(n, nq)``: ``(n, 3, 3)``, ``(n, 3)``."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        model, data, fid = self._model, self._data, self._fid
        H = np.empty((len(q), 4, 4))
        fk, place = pin.forwardKinematics, pin.updateFramePlacement
        # E q + c of each row (E's rows hold one coefficient each: the bits of frame()'s product)
        Q = q @ self._E.T + self._c
        T_base_ee = data.oMf[fid]  # a reference into ``data``: the frame's placement after each pass
        for i, qi in enumerate(Q):
            fk(model, data, qi)
            place(model, data, fid)
            H[i] = T_base_ee.homogeneous
        return self.from_base(H)

    def residual(
        self, q: np.ndarray, position: np.ndarray, rotation: np.ndarray | None = None, jacobian: bool = True
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """``r(q)`` of the module docstring [m] and, with ``jacobian``, ``dr/dq`` (rows 3 or 6, ``nq`` columns).

        Args:
            q: Independent configuration [rad or m].
            position: Target position ``p_t`` in ``ref`` [m].
            rotation: Target rotation ``R_t`` (``R_ref_ee``), or None for a position-only target.
            jacobian: Also return the Jacobian.
        """
        T, J = self.frame(q, jacobian)
        R = T.rotation
        r_p = position - T.translation
        if rotation is None:
            return r_p, None if J is None else -R @ J[:3]
        R_e = R.T @ rotation
        r = np.concatenate([r_p, self.length * pin.log3(R_e)])
        if J is None:
            return r, None
        D = np.vstack([-R @ J[:3], -self.length * (pin.Jlog3(R_e) @ R_e.T @ J[3:])])
        return r, D

    def solve(self, start: np.ndarray, position: np.ndarray, rotation: np.ndarray | None = None) -> IKSolution:
        """The configuration closest to the target inside the joint limits, from ``start``.

        Args:
            start: Starting configuration [rad or m] (clipped into the limits).
            position: Target position in ``ref`` [m].
            rotation: Target rotation ``R_ref_ee``, or None for a position-only target.
        """
        position = np.asarray(position, dtype=float)
        start = np.asarray(start, dtype=float)

        def fun(q: np.ndarray, jac: bool) -> tuple[np.ndarray, np.ndarray | None]:
            return self.residual(q, position, rotation, jac)

        res = levenberg_marquardt(
            fun,
            start,
            np.ones(start.size),
            self.lower,
            self.upper,
            max_iterations=self.max_iterations,
            min_damping=MIN_DAMPING,
        )
        r, J = self.residual(res.x, position, rotation)
        assert J is not None
        sv = np.linalg.svd(J, compute_uv=False)
        rot = None if rotation is None else float(np.linalg.norm(r[3:])) / self.length
        return IKSolution(
            res.x,
            float(np.linalg.norm(r[:3])),
            rot,
            res.evaluations - 1,
            res.converged,
            self.limits(res.x),
            bool(sv[-1] <= SINGULAR * sv[0]),
        )

    def limits(self, q: np.ndarray, outside: bool = False) -> tuple[str, ...]:
        """The joints of ``q`` on one of their limits (``outside``: beyond it), described.

        ``q`` counts as on a limit within ``1e-12 (1 + |limit|)`` (the solver stops exactly on it).
        """
        out = []
        for name, v, lo, hi in zip(self.robot.joint_names, q, self.lower, self.upper, strict=True):
            slack_lo, slack_hi = 1e-12 * (1.0 + abs(lo)), 1e-12 * (1.0 + abs(hi))
            if (v < lo - slack_lo) if outside else (v <= lo + slack_lo):
                out.append(f"{name} = {v:.6g} {'below' if outside else 'at'} its lower limit {lo:.6g}")
            elif (v > hi + slack_hi) if outside else (v >= hi - slack_hi):
                out.append(f"{name} = {v:.6g} {'above' if outside else 'at'} its upper limit {hi:.6g}")
        return tuple(out)
