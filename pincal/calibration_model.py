"""The calibration model: a robot and a parameter set -> predictions, residuals, Jacobian.

Predicted measurement (DESIGN): ``T_ref_ee = T_base_ref^-1 * T_base_ee(q; theta)``.

Residual of pose ``i`` (eq. (3), ``e_j = r_j - r_c(q_j, a)``)::

    e_i = [ p_meas - p_pred                      ]   [m]
          [ L * log3(R_pred^T R_meas)            ]   [m]  (rotation weighted by L)

and ``e_i = p_meas - p_pred`` for position-only data.

Jacobian (exact). Write every parameter's effect as a body twist ``xi`` of ``T_pred``
(``T_pred <- T_pred exp6(xi)``), ``xi = G_i dtheta``:

* joint placement ``j``: ``T_parent_j <- T_parent_j exp6(Gamma_j dtheta)`` with ``Gamma_j`` the
  chain Jacobian (:mod:`pincal.chain`); Pinocchio's frame kinematic regressor ``K_i`` (LOCAL,
  on the non-mimic twin at the expanded configuration) maps it: ``xi = K_i[:, j] Gamma_j``;
* tool frame: ``xi = Gamma_f``;
* base frame: ``T_base_ref <- T_base_ref exp6(eta)`` gives ``T_pred <- exp6(-eta) T_pred``,
  so ``xi = -Ad(T_pred^-1) Gamma_b``.

Then, with ``R_e = R_pred^T R_meas`` and ``xi = [v; w]``::

    d(p_meas - p_pred) = -R_pred v
    d log3(R_e)        = -Jlog3(R_e) R_e^T w

Couplings (the mimic theta3 = -(theta2 + dtheta2)) enter through the slot matrix ``S``:
slot values ``s = S theta``, so every column is chained through ``S``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from pincal.chain import chain_jacobian, chain_placement
from pincal.exceptions import DataError, ParameterError
from pincal.lie import adjoint, jlog3, log3
from pincal.parameters import ParameterSet
from pincal.poses import PoseSet
from pincal.robot import Robot

#: Default characteristic length weighting rotation errors [m per rad] (docs/notation.md).
DEFAULT_LENGTH = 0.1


@dataclass(frozen=True)
class _Target:
    key: str  # "joint:<name>", "frame:<name>" or "base"
    index: int  # twin joint id, frame id, or -1
    motions: tuple[str, ...]
    S: np.ndarray  # (n_slots, n_params): slot values = S @ theta
    N: pin.SE3  # fixed prefix: placement = N * chain(S theta)


@dataclass(frozen=True)
class Evaluation:
    """Residuals (and optionally the Jacobian) at one parameter vector.

    Attributes:
        residual: Stacked residuals, shape ``(m * k,)`` with ``k`` = 6 (poses) or 3 (points) [m].
        jacobian: ``d residual / d theta`` for all parameters, shape ``(m * k, n)``, or None.
        position_error: Per-pose ``p_meas - p_pred``, shape ``(m, 3)`` [m].
        rotation_error: Per-pose ``log3(R_pred^T R_meas)``, shape ``(m, 3)`` [rad], or None.
    """

    residual: np.ndarray
    jacobian: np.ndarray | None
    position_error: np.ndarray
    rotation_error: np.ndarray | None


class CalibrationModel:
    """Predictions, residuals and the identification Jacobian of a parameterised robot.

    Args:
        robot: The robot (its twin is used for kinematics and regressors).
        parameters: The parameter set.
        length: Characteristic length ``L`` weighting rotation residuals [m/rad].

    The robot is never mutated: placements are written into a private copy of the twin.
    """

    def __init__(self, robot: Robot, parameters: ParameterSet, length: float = DEFAULT_LENGTH):
        if not length > 0:
            raise ParameterError(f"characteristic length must be > 0, got {length}")
        self.robot = robot
        self.parameters = parameters
        self.length = float(length)
        self._model = robot.twin.copy()
        self._data = self._model.createData()
        self._fid = robot.frame_id(robot.frame)
        self._targets = self._compile()

    # -- structure ---------------------------------------------------------------------------

    def _compile(self) -> list[_Target]:
        ps, robot = self.parameters, self.robot
        n = len(ps)
        slots: dict[str, dict[int, str]] = {}
        for p in ps:
            slots.setdefault(p.target, {})[p.slot] = p.motion
        for c in ps.couplings:
            slots.setdefault(c.target, {}).setdefault(c.slot, c.motion)
        reference = np.array([p.urdf_value for p in ps])
        targets = []
        for key in ps.targets():
            order = sorted(slots[key])
            motions = tuple(slots[key][k] for k in order)
            row = {k: r for r, k in enumerate(order)}
            S = np.zeros((len(order), n))
            for i, p in enumerate(ps):
                if p.target == key:
                    S[row[p.slot], i] = 1.0
            for c in ps.couplings:
                if c.target == key:
                    S[row[c.slot], ps.index(c.source)] += c.multiplier
            if key == "base":
                index, placed = -1, pin.SE3.Identity()
            elif key.startswith("joint:"):
                index = self.robot.twin_joint_id(key[6:])
                placed = pin.SE3(robot.twin.jointPlacements[index])
            else:
                name = key[6:]
                index = robot.frame_id(name)
                if index != self._fid:
                    raise ParameterError(
                        f"parameters on frame {name!r}: only the measured frame "
                        f"{robot.frame!r} can carry tool parameters"
                    )
                placed = pin.SE3(robot.twin.frames[index].placement)
            # The base chain *is* T_base_ref (X Y Z Rx Ry Rz); joint and frame chains are
            # corrections of the URDF placement: N makes the reference values reproduce it.
            N = placed if key == "base" else placed * chain_placement(motions, S @ reference).inverse()
            S.setflags(write=False)
            targets.append(_Target(key, index, motions, S, N))
        return targets

    def placements(self, theta: np.ndarray) -> dict[str, pin.SE3]:
        """Placement of every target at ``theta``: ``T_parent_joint``, ``T_joint_frame``, ``T_base_ref``."""
        return {t.key: t.N * chain_placement(t.motions, t.S @ theta) for t in self._targets}

    def base_pose(self, theta: np.ndarray) -> pin.SE3:
        """``T_base_ref`` at ``theta`` (identity when the set has no base parameters)."""
        for t in self._targets:
            if t.key == "base":
                return t.N * chain_placement(t.motions, t.S @ theta)
        return pin.SE3.Identity()

    def apply(self, theta: np.ndarray) -> pin.Model:
        """A new twin model with the placements of ``theta`` (the robot's model is untouched)."""
        model = self.robot.twin.copy()
        self._write(model, theta)
        return model

    def _write(self, model: pin.Model, theta: np.ndarray) -> None:
        for t in self._targets:
            if t.key == "base":
                continue
            M = t.N * chain_placement(t.motions, t.S @ theta)
            if t.key.startswith("joint:"):
                model.jointPlacements[t.index] = M
            else:
                model.frames[t.index].placement = M

    # -- evaluation --------------------------------------------------------------------------

    def check_poses(self, poses: PoseSet) -> None:
        """Raise :class:`DataError` if ``poses`` does not belong to this robot."""
        if tuple(poses.joint_names) != tuple(self.robot.joint_names):
            raise DataError(
                f"pose set joints {', '.join(poses.joint_names)} do not match robot "
                f"{self.robot.name}'s independent joints {', '.join(self.robot.joint_names)}",
                poses.source,
            )

    def forward(self, theta: np.ndarray, poses: PoseSet, regressor: bool = False):
        """FK of the measured frame at every pose: ``(R_base_ee, p_base_ee, K or None)``.

        ``K`` is Pinocchio's frame kinematic regressor (LOCAL) per pose. The arrays are
        buffers of this model, valid until its next evaluation: copy them to keep them.
        """
        theta = np.asarray(theta, dtype=float)
        self._write(self._model, theta)
        model, data, fid = self._model, self._data, self._fid
        E, c = self.robot.expansion_matrix, self.robot._expansion[1]
        Q = poses.q @ E.T + c
        m = len(poses)
        H, K = self._buffers(m, regressor)
        fk, frame, reg, local = (
            pin.forwardKinematics,
            pin.updateFramePlacement,
            pin.computeFrameKinematicRegressor,
            pin.LOCAL,
        )
        for i in range(m):  # the hot loop: local names, one homogeneous copy per pose
            fk(model, data, Q[i])
            H[i] = frame(model, data, fid).homogeneous
            if K is not None:
                K[i] = reg(model, data, fid, local)
        return H[:, :3, :3], H[:, :3, 3], K

    def _buffers(self, m: int, regressor: bool):
        # Reused between evaluations of the same size: allocating (and first touching) the
        # regressor stack of 60,000 poses (86 MB) each iteration costs more than filling it.
        key = (m, regressor)
        if getattr(self, "_buffer_key", None) != key:
            nK = 6 * (self._model.njoints - 1)
            self._buffer = (np.empty((m, 4, 4)), np.empty((m, 6, nK)) if regressor else None)
            self._buffer_key = key
        return self._buffer

    def predict(self, theta: np.ndarray, poses: PoseSet) -> tuple[np.ndarray, np.ndarray]:
        """Predicted ``(R_ref_ee, p_ref_ee)`` at every pose, shapes ``(m,3,3)`` and ``(m,3)``."""
        R_bf, p_bf, _ = self.forward(theta, poses)
        B = self.base_pose(np.asarray(theta, dtype=float)).inverse()
        return B.rotation @ R_bf, p_bf @ B.rotation.T + B.translation

    def evaluate(
        self,
        theta: np.ndarray,
        poses: PoseSet,
        jacobian: bool = True,
        kinematic: bool = False,
        columns: np.ndarray | None = None,
    ) -> Evaluation:
        """Residuals and (optionally) the exact Jacobian at ``theta`` for all parameters.

        With ``kinematic=True`` the rotation rows of the Jacobian are those of the prediction
        alone (``-L w``, as if ``R_e = I``): independent of the measurements, which is what the
        identifiability analysis should see. ``columns`` restricts the Jacobian to those
        parameter indices (default: all).
        """
        self.check_poses(poses)
        theta = np.asarray(theta, dtype=float)
        cols = np.arange(len(self.parameters)) if columns is None else np.asarray(columns, dtype=int)
        # the regressor is only needed when a joint placement moves with the asked columns
        need_K = jacobian and any(t.key.startswith("joint:") and t.S[:, cols].any() for t in self._targets)
        R_bf, p_bf, K = self.forward(theta, poses, regressor=need_K)
        B = self.base_pose(theta).inverse()
        R_pred = B.rotation @ R_bf
        p_pred = p_bf @ B.rotation.T + B.translation
        e_p = poses.position - p_pred
        m = len(poses)
        e_r = None
        if not poses.position_only:
            R_e = np.transpose(R_pred, (0, 2, 1)) @ poses.rotation
            e_r = log3(R_e)
            residual = np.hstack([e_p, self.length * e_r]).ravel()
        else:
            residual = e_p.ravel()
        if not jacobian:
            return Evaluation(residual, None, e_p, e_r)
        G = self._twists(theta, K, R_pred, p_pred, cols)  # (m, 6, n_cols)
        k = 3 if poses.position_only else 6
        J = np.empty((m, k, cols.size))
        np.einsum("mij,mjn->min", -R_pred, G[:, :3, :], out=J[:, :3, :])
        if not poses.position_only:
            if kinematic:
                J[:, 3:, :] = -self.length * G[:, 3:, :]
            else:
                A = -self.length * (jlog3(R_e) @ np.transpose(R_e, (0, 2, 1)))
                np.einsum("mij,mjn->min", A, G[:, 3:, :], out=J[:, 3:, :])
        return Evaluation(residual, J.reshape(k * m, cols.size), e_p, e_r)

    def _twists(self, theta, K, R_pred, p_pred, cols):
        """Body twists of ``T_pred`` per parameter in ``cols``, shape ``(m, 6, n_cols)``."""
        m = R_pred.shape[0]
        nj = self._model.njoints - 1
        B = np.zeros((6 * nj, cols.size))
        tool = np.zeros((6, cols.size))
        base = None
        for t in self._targets:
            S = t.S[:, cols]
            if not S.any():
                continue
            Gam = chain_jacobian(t.motions, t.S @ theta) @ S  # (6, n_cols)
            if t.key.startswith("joint:"):
                B[6 * (t.index - 1) : 6 * t.index] += Gam
            elif t.key == "base":
                base = Gam
            else:
                tool += Gam
        if K is None:
            G = np.broadcast_to(tool, (m, 6, cols.size)).copy()
        else:
            # One GEMM over all poses: (m*6, 6 nj) @ (6 nj, n_cols).
            G = (K.reshape(m * 6, 6 * nj) @ B).reshape(m, 6, cols.size)
            G += tool[None]
        if base is not None:
            Rt = np.transpose(R_pred, (0, 2, 1))
            Ad_inv = adjoint(Rt, -np.einsum("mij,mj->mi", Rt, p_pred))
            G -= Ad_inv @ base
        return G
