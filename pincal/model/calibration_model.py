"""The calibration model: a robot and a parameter set -> predicted frames and their Jacobian.

Predicted measurement (DESIGN): ``T_ref_ee = T_base_ref^-1 * T_base_ee(q; theta)``.

Jacobian (exact). Write every parameter's effect as a body twist ``xi`` of ``T_ref_ee``
(``T_ref_ee <- T_ref_ee exp6(xi)``), ``xi = G_i dtheta``:

* joint placement ``j``: ``T_parent_j <- T_parent_j exp6(Gamma_j dtheta)`` with ``Gamma_j`` the
  chain Jacobian (:mod:`pincal.model.chain`); Pinocchio's frame kinematic regressor ``K_i`` (LOCAL,
  on the non-mimic twin at the expanded configuration) maps it: ``xi = K_i[:, j] Gamma_j``;
* tool frame: ``xi = Gamma_f``;
* base frame: ``T_base_ref <- T_base_ref exp6(eta)`` gives ``T_ref_ee <- exp6(-eta) T_ref_ee``,
  so ``xi = -Ad(T_ref_ee^-1) Gamma_b``.

Pinocchio computes the kinematics: per configuration ``forwardKinematics`` and the frame
kinematic regressor on the twin; the twists of all configurations are then one matrix product.

Couplings (the mimic theta3 = -(theta2 + dtheta2)) enter through the slot matrix ``S``:
slot values ``s = S theta``, so every column is chained through ``S``. What a measurement does
with the predicted frame and its twists (a pose, a point, a plane contact, ...) is a residual
block's business (:mod:`pincal.kinds`). Nuisance parameters (target ``nuisance:<name>``:
planes, markers, cameras) are ignored here: their twists are zero.

Model and workspace apart, as Pinocchio's ``Model`` and ``Data``: a :class:`CalibrationModel` is
immutable (shared freely, between threads too); an evaluation runs in a :class:`Workspace`
(a twin whose placements it writes, its Pinocchio data, buffers), made for one configuration
set and column set and used by one thread (a solve makes its own).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from pincal.exceptions import ParameterError
from pincal.geometry.rigid import adjoint
from pincal.model.chain import chain_placement, chain_transform
from pincal.model.parameters import Motion, ParameterSet, Target, TargetKind
from pincal.model.robot import Robot

#: Default characteristic length weighting rotation errors [m per rad] (docs/notation.md).
DEFAULT_LENGTH = 0.1


def _index(columns: list[int]) -> slice | list[int]:
    """A slice when ``columns`` (sorted, unique) are consecutive: slices index without copies."""
    if columns[-1] - columns[0] + 1 == len(columns):
        return slice(columns[0], columns[-1] + 1)
    return columns


@dataclass(frozen=True)
class _Placement:
    """A compiled target: its chain and where its placement goes in the twin."""

    target: Target
    index: int  # twin joint id, frame id, or -1 for the base
    motions: tuple[Motion, ...]
    S: np.ndarray  # (n_slots, n_params): slot values = S @ theta
    N: pin.SE3  # fixed prefix: placement = N * chain(S theta)

    def placement(self, theta: np.ndarray) -> pin.SE3:
        return self.N * chain_placement(self.motions, self.S @ theta)


@dataclass(frozen=True)
class _TwistPlan:
    """The theta-independent part of the twists of some columns.

    Per kind of target moved by the columns: ``columns``, how many it moves and where they are
    among ``cols`` (a slice when consecutive); ``maps``, ``S_k`` (all slots x the kind's columns)
    with the kind's twists ``B_k = Gamma_all S_k`` (:meth:`CalibrationModel._twist_blocks`).
    """

    columns: dict[TargetKind, tuple[int, slice | list[int]]]
    maps: dict[TargetKind, np.ndarray]


@dataclass(frozen=True)
class FramePrediction:
    """Predicted measured frames ``T_ref_ee`` and (optionally) their body twists.

    Attributes:
        rotation: ``R_ref_ee`` per configuration, shape ``(m, 3, 3)``.
        position: ``p_ref_ee`` per configuration, shape ``(m, 3)`` [m].
        twists: ``G`` with ``T_ref_ee(theta + dtheta) = T_ref_ee exp6(G dtheta)``, shape
            ``(m, 6, n_columns)`` (rows ``[v; omega]``), or None.
    """

    rotation: np.ndarray
    position: np.ndarray
    twists: np.ndarray | None


def _structure(ps: ParameterSet) -> tuple[object, ...]:
    """What :meth:`CalibrationModel._compile` reads of a parameter set (values excepted)."""
    return (tuple((p.name, p.target, p.slot, p.motion, p.urdf_value) for p in ps), ps.couplings)


class CalibrationModel:
    """Predictions and the identification Jacobian of a parameterised robot (immutable).

    Args:
        robot: The robot (its twin is used for kinematics and regressors).
        parameters: The parameter set.
        length: Characteristic length ``L`` weighting rotation residuals [m/rad].

    The robot is never mutated. Evaluations run in a :class:`Workspace` of their own
    (:meth:`workspace`); the one-call methods (:meth:`predict`, :meth:`predict_frames`,
    :meth:`forward`) make one each time, so a model may be used from several threads.
    """

    def __init__(self, robot: Robot, parameters: ParameterSet, length: float = DEFAULT_LENGTH):
        if isinstance(length, bool) or not isinstance(length, (int, float)) or not length > 0 or length == np.inf:
            raise ParameterError(f"characteristic length must be a finite number > 0 [m/rad], got {length!r}")
        self.robot = robot
        self.parameters = parameters
        self.length = float(length)
        self._fid = robot.frame_id(robot.frame)
        self._placements = self._compile()
        self._stack_slots()

    def with_parameters(self, parameters: ParameterSet) -> CalibrationModel:
        """The model with another parameter set of the same structure, without compiling it again.

        The structure is what the placement chains are made of: each parameter's name, target,
        slot, motion and URDF value, and the couplings; nominal values, bounds and free flags
        may differ (a registered nominal, recentred bounds). Another structure gives a new
        model.
        """
        if _structure(parameters) != _structure(self.parameters):
            return CalibrationModel(self.robot, parameters, self.length)
        other = object.__new__(CalibrationModel)
        other.__dict__.update(self.__dict__)  # (the compiled chains are immutable: shared)
        other.parameters = parameters
        return other

    def __repr__(self) -> str:
        return (
            f"CalibrationModel(robot={self.robot.name!r}, frame={self.robot.frame!r}, "
            f"parameters={self.parameters.name!r} ({len(self.parameters.free_names)} free), length={self.length})"
        )

    def workspace(self, q: np.ndarray, columns: np.ndarray | None = None, twists: bool = False) -> Workspace:
        """A workspace evaluating this model at configurations ``q`` (twists of ``columns``)."""
        return Workspace(self, q, columns, twists)

    # -- structure ---------------------------------------------------------------------------

    def _compile(self) -> list[_Placement]:
        ps = self.parameters
        slots: dict[Target, dict[int, Motion]] = {}
        entries: dict[Target, list[tuple[int, int]]] = {}  # (slot, parameter) of each target
        for i, p in enumerate(ps):
            slots.setdefault(p.target, {})[p.slot] = p.motion
            entries.setdefault(p.target, []).append((p.slot, i))
        for c in ps.couplings:
            slots.setdefault(c.target, {}).setdefault(c.slot, c.motion)
        reference = np.array([p.urdf_value for p in ps])
        out = []
        for target in ps.targets():
            if target.kind == TargetKind.NUISANCE:
                continue  # measured objects, not the robot: their blocks read them
            order = sorted(slots[target])
            motions = tuple(slots[target][k] for k in order)
            S = self._slot_matrix(target, order, entries.get(target, []))
            index, placed = self._locate(target)
            # The base chain *is* T_base_ref (X Y Z Rx Ry Rz); joint and frame chains are
            # corrections of the URDF placement: N makes the reference values reproduce it.
            N = placed if target.kind == TargetKind.BASE else placed * chain_placement(motions, S @ reference).inverse()
            S.setflags(write=False)
            out.append(_Placement(target, index, motions, S, N))
        return out

    def _slot_matrix(self, target: Target, order: list[int], entries: list[tuple[int, int]]) -> np.ndarray:
        """``S`` of one target: its parameters' slots (``entries``), then the couplings into it."""
        ps = self.parameters
        row = {k: r for r, k in enumerate(order)}
        S = np.zeros((len(order), len(ps)))
        for slot, i in entries:
            S[row[slot], i] = 1.0
        for c in ps.couplings:
            if c.target == target:
                S[row[c.slot], ps.index(c.source)] += c.multiplier
        return S

    def _locate(self, target: Target) -> tuple[int, pin.SE3]:
        robot = self.robot
        if target.kind == TargetKind.BASE:
            return -1, pin.SE3.Identity()
        if target.kind == TargetKind.JOINT:
            index = robot.twin_joint_id(target.name)
            return index, pin.SE3(robot.twin.jointPlacements[index])
        index = robot.frame_id(target.name)
        if index != self._fid:
            raise ParameterError(
                f"parameters on frame {target.name!r}: only the measured frame {robot.frame!r} "
                "can carry tool parameters"
            )
        return index, pin.SE3(robot.twin.frames[index].placement)

    def placements(self, theta: np.ndarray) -> dict[Target, pin.SE3]:
        """Placement of every target at ``theta``: ``T_parent_joint``, ``T_joint_frame``, ``T_base_ref``."""
        return {t.target: t.placement(theta) for t in self._placements}

    def base_pose(self, theta: np.ndarray) -> pin.SE3:
        """``T_base_ref`` at ``theta`` (identity when the set has no base parameters)."""
        for t in self._placements:
            if t.target.kind == TargetKind.BASE:
                return t.placement(np.asarray(theta, dtype=float))
        return pin.SE3.Identity()

    def apply(self, theta: np.ndarray) -> pin.Model:
        """A new twin model with the placements of ``theta`` (the robot's model is untouched)."""
        model = self.robot.twin.copy()
        self._write(model, np.asarray(theta, dtype=float))
        return model

    def _write(self, model: pin.Model, theta: np.ndarray) -> None:
        for t in self._placements:
            if t.target.kind == TargetKind.BASE:
                continue
            M = t.placement(theta)
            if t.target.kind == TargetKind.JOINT:
                model.jointPlacements[t.index] = M
            else:
                model.frames[t.index].placement = M

    # -- evaluation --------------------------------------------------------------------------

    def forward(self, theta: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """FK of the measured frame at every configuration: ``(R_base_ee, p_base_ee)``.

        Args:
            theta: Parameter values [m, rad].
            q: Independent configurations, shape ``(m, nq)`` [rad or m].
        """
        return self.workspace(q).forward(theta)

    def predict(self, theta: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predicted ``(R_ref_ee, p_ref_ee)`` at configurations ``q``, shapes ``(m,3,3)`` and ``(m,3)``."""
        pred = self.predict_frames(theta, q)
        return pred.rotation, pred.position

    def predict_frames(
        self, theta: np.ndarray, q: np.ndarray, columns: np.ndarray | None = None, twists: bool = False
    ) -> FramePrediction:
        """Predicted ``T_ref_ee`` at configurations ``q`` and, with ``twists``, its body Jacobian.

        Args:
            theta: Parameter values [m, rad].
            q: Independent configurations, shape ``(m, nq)``.
            columns: Parameter indices of the Jacobian (default: all).
            twists: Compute ``G`` (see :class:`FramePrediction`).
        """
        return self.workspace(q, columns, twists)(theta)

    def _twist_plan(self, cols: np.ndarray) -> _TwistPlan:
        """What the twists of ``cols`` need that does not depend on theta."""
        S = self._S_all[:, cols]
        columns: dict[TargetKind, tuple[int, slice | list[int]]] = {}
        maps: dict[TargetKind, np.ndarray] = {}
        for kind, rows in self._kind_rows.items():  # the slots of each kind's targets
            sub = S[rows]
            moved = np.flatnonzero(sub.any(axis=0))
            if not moved.size:
                continue
            maps[kind] = np.zeros((S.shape[0], moved.size))
            maps[kind][rows] = sub[:, moved]
            columns[kind] = (moved.size, _index(moved.tolist()))
        return _TwistPlan(columns, maps)

    def _chains(self, theta: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """``(R, p, Gamma)`` of every target's chain at ``theta`` (:func:`pincal.model.chain.chain_transform`)."""
        values = (self._S_all @ theta).tolist()
        slots = zip(self._placements, self._slots, strict=True)
        return [chain_transform(t.motions, tuple(values[a:b])) for t, (a, b) in slots]

    def _twist_blocks(
        self, chains: list[tuple[np.ndarray, np.ndarray, np.ndarray]], plan: _TwistPlan
    ) -> dict[TargetKind, np.ndarray]:
        """The pose-independent twists per kind of target moved by the plan's columns.

        Joints: ``(6 nj, n)``, stacked per twin joint (the regressor's columns); tool and base:
        ``(6, n)``. Every chain Jacobian side by side is ``Gamma_all`` (joints' scattered into
        their twin joint's rows); ``B_k = Gamma_all S_k`` with the plan's slot maps.
        """
        gamma = np.hstack([c[2] for c in chains]) if chains else np.zeros((6, 0))
        blocks: dict[TargetKind, np.ndarray] = {}
        for kind, S_k in plan.maps.items():
            if kind == TargetKind.JOINT:
                nj = self.robot.twin.njoints - 1
                scattered = np.zeros((nj, 6, gamma.shape[1]))
                scattered[self._joint_slot_joint, :, self._joint_slot] = gamma[:, self._joint_slot].T
                blocks[kind] = scattered.reshape(6 * nj, -1) @ S_k
            else:
                blocks[kind] = gamma @ S_k
        return blocks

    def _stack_slots(self) -> None:
        """Theta-independent arrays: every target's slot map stacked, where its slots are, per kind."""
        ps = self._placements
        self._S_all = np.vstack([t.S for t in ps]) if ps else np.zeros((0, len(self.parameters)))
        self._S_all.setflags(write=False)
        ends = np.cumsum([t.S.shape[0] for t in ps]).tolist()
        self._slots = [(a, b) for a, b in zip([0, *ends[:-1]], ends, strict=True)]
        joints = [i for i, t in enumerate(ps) if t.target.kind == TargetKind.JOINT]
        # per joint slot: its twin joint (row block) and its position among all slots
        self._joint_slot_joint = np.array([ps[i].index - 1 for i in joints for _ in range(*self._slots[i])], dtype=int)
        self._joint_slot = np.array([k for i in joints for k in range(*self._slots[i])], dtype=int)
        kinds: dict[TargetKind, list[int]] = {}
        for t, (a, b) in zip(ps, self._slots, strict=True):
            kinds.setdefault(t.target.kind, []).extend(range(a, b))
        self._kind_rows = {kind: np.array(rows, dtype=int) for kind, rows in kinds.items()}


class Workspace:
    """What evaluations of one model at one configuration set need: Pinocchio's ``Data`` for pincal.

    A copy of the twin (its placements written at each evaluation), its Pinocchio data, the
    twin configurations, the column plan of the twists and the buffers of the kinematic pass.
    One thread at a time; a solve makes its own (:meth:`CalibrationModel.workspace`).

    Args:
        model: The calibration model.
        q: Independent configurations, shape ``(m, nq)`` [rad or m].
        columns: Parameter indices of the twists (default: all).
        twists: Whether evaluations compute the twists.
    """

    def __init__(self, model: CalibrationModel, q: np.ndarray, columns: np.ndarray | None = None, twists: bool = False):
        self.model = model
        self._twin = model.robot.twin.copy()
        self._data = self._twin.createData()
        self._Q = model.robot.expand_many(q)
        n_params = len(model.parameters)
        self._cols = np.arange(n_params) if columns is None else np.asarray(columns, dtype=int)
        self._twists = bool(twists)
        self._plan = model._twist_plan(self._cols) if twists else None
        # the regressor is needed only when a joint placement moves with the columns
        self._need_K = self._plan is not None and TargetKind.JOINT in self._plan.maps
        m = self._Q.shape[0]
        self._H = np.empty((m, 4, 4))
        self._K = np.empty((m, 6, 6 * (self._twin.njoints - 1))) if self._need_K else None

    def __repr__(self) -> str:
        return f"Workspace({self._Q.shape[0]} configurations, {self._cols.size} columns, twists={self._twists})"

    def forward(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(R_base_ee, p_base_ee)`` at ``theta`` (new arrays)."""
        H = self._pass(np.asarray(theta, dtype=float), regressor=False)
        return H[:, :3, :3].copy(), H[:, :3, 3].copy()

    def __call__(self, theta: np.ndarray) -> FramePrediction:
        """The predicted frames at ``theta`` (new arrays) and, if asked, their twists."""
        model = self.model
        theta = np.asarray(theta, dtype=float)
        H = self._pass(theta, regressor=self._need_K)
        T_ref_base = model.base_pose(theta).inverse()
        R_ref_ee = T_ref_base.rotation @ H[:, :3, :3]
        p_ref_ee = H[:, :3, 3] @ T_ref_base.rotation.T + T_ref_base.translation
        G = self._twist_stack(theta, R_ref_ee, p_ref_ee) if self._twists else None
        return FramePrediction(R_ref_ee, p_ref_ee, G)

    def _pass(self, theta: np.ndarray, regressor: bool) -> np.ndarray:
        """Pinocchio's kinematics at every configuration: ``T_base_ee`` stacked (and the regressor in ``_K``)."""
        self.model._write(self._twin, theta)
        model, data, fid, Q, H, K = self._twin, self._data, self.model._fid, self._Q, self._H, self._K
        fk, frame, reg, local, oMf = (
            pin.forwardKinematics,
            pin.updateFramePlacement,
            pin.computeFrameKinematicRegressor,
            pin.LOCAL,
            data.oMf,
        )
        # The hot loop: local names, one copy of each result per pose. The regressor updates
        # data.oMf[fid] itself (it needs the frame's placement), so with it no separate
        # updateFramePlacement is needed.
        if not regressor or K is None:
            for i in range(Q.shape[0]):
                fk(model, data, Q[i])
                H[i] = frame(model, data, fid).homogeneous
        else:
            for i in range(Q.shape[0]):
                fk(model, data, Q[i])
                K[i] = reg(model, data, fid, local)
                H[i] = oMf[fid].homogeneous
        return H

    def _twist_stack(self, theta: np.ndarray, R_ref_ee: np.ndarray, p_ref_ee: np.ndarray) -> np.ndarray:
        """Body twists of ``T_ref_ee`` per column, shape ``(m, 6, n_cols)``.

        Each group of columns is computed where it is nonzero: the joint placements' through one
        GEMM over all poses on their columns only, the tool's as a constant, the base's through
        the adjoint on its columns only.
        """
        model, plan, K = self.model, self._plan, self._K
        assert plan is not None
        m = R_ref_ee.shape[0]
        nj = self._twin.njoints - 1
        blocks = model._twist_blocks(model._chains(theta), plan)
        G = np.zeros((m, 6, self._cols.size))
        if TargetKind.JOINT in blocks and K is not None:
            n, where = plan.columns[TargetKind.JOINT]
            # One GEMM over all poses: (m*6, 6 nj) @ (6 nj, columns the joints move).
            G[:, :, where] += (K.reshape(m * 6, 6 * nj) @ blocks[TargetKind.JOINT]).reshape(m, 6, n)
        if TargetKind.FRAME in blocks:
            G[:, :, plan.columns[TargetKind.FRAME][1]] += blocks[TargetKind.FRAME]
        if TargetKind.BASE in blocks:
            R_ee_ref = np.transpose(R_ref_ee, (0, 2, 1))
            Ad_ee_ref = adjoint(R_ee_ref, -np.einsum("mij,mj->mi", R_ee_ref, p_ref_ee))
            G[:, :, plan.columns[TargetKind.BASE][1]] -= Ad_ee_ref @ blocks[TargetKind.BASE]
        return G
