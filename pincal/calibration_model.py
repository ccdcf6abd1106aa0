"""The calibration model: a robot and a parameter set -> predicted frames and their Jacobian.

Predicted measurement (DESIGN): ``T_ref_ee = T_base_ref^-1 * T_base_ee(q; theta)``.

Jacobian (exact). Write every parameter's effect as a body twist ``xi`` of ``T_ref_ee``
(``T_ref_ee <- T_ref_ee exp6(xi)``), ``xi = G_i dtheta``:

* joint placement ``j``: ``T_parent_j <- T_parent_j exp6(Gamma_j dtheta)`` with ``Gamma_j`` the
  chain Jacobian (:mod:`pincal.chain`); Pinocchio's frame kinematic regressor ``K_i`` (LOCAL,
  on the non-mimic twin at the expanded configuration) maps it: ``xi = K_i[:, j] Gamma_j``;
* tool frame: ``xi = Gamma_f``;
* base frame: ``T_base_ref <- T_base_ref exp6(eta)`` gives ``T_ref_ee <- exp6(-eta) T_ref_ee``,
  so ``xi = -Ad(T_ref_ee^-1) Gamma_b``.

Couplings (the mimic theta3 = -(theta2 + dtheta2)) enter through the slot matrix ``S``:
slot values ``s = S theta``, so every column is chained through ``S``. What a measurement does
with the predicted frame and its twists (a pose, a point, a plane contact, ...) is a residual
block's business (:mod:`pincal.residuals`). Nuisance parameters (target ``nuisance:<name>``:
planes, markers, cameras) are ignored here: their twists are zero.
"""

from __future__ import annotations

import copy
import threading
import weakref
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
import pinocchio as pin

from pincal.chain import chain_placement, chain_transform
from pincal.exceptions import DataError, ParameterError
from pincal.kernel import MOTIONS, TARGET_KINDS, Kernel, Pass, Targets, placement_rows
from pincal.parameters import Motion, ParameterSet, Target, TargetKind
from pincal.poses import PoseSet
from pincal.rigid import adjoint
from pincal.robot import Robot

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
    among ``cols`` (a slice when consecutive); ``where``, the same positions as an index array
    (the kernel's); ``maps``, ``S_k`` (all slots x the kind's columns) with the kind's twists
    ``B_k = Gamma_all S_k`` (:meth:`CalibrationModel._twist_blocks`).
    """

    columns: dict[TargetKind, tuple[int, slice | list[int]]]
    where: dict[TargetKind, np.ndarray]
    maps: dict[TargetKind, np.ndarray]

    @cached_property
    def kernel_maps(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """``{kind: (S_k, where_k)}`` as :meth:`pincal.kernel.Kernel.prepare` reads them."""
        return {kind.value: (self.maps[kind], self.where[kind]) for kind in self.maps}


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


class _Scratch:
    """Buffers of one model, reused between evaluations of the same size.

    Allocating (and first touching) the regressor stack of 60,000 poses (86 MB) at each
    iteration costs more than filling it.
    """

    def __init__(self, n_regressor_columns: int):
        self.n_cols = n_regressor_columns
        self.key: tuple[int, bool] | None = None
        self.H = np.empty((0, 4, 4))
        self.K: np.ndarray | None = None

    def get(self, m: int, regressor: bool) -> tuple[np.ndarray, np.ndarray | None]:
        if self.key != (m, regressor):
            self.H = np.empty((m, 4, 4))
            self.K = np.empty((m, 6, self.n_cols)) if regressor else None
            self.key = (m, regressor)
        return self.H, self.K


def _structure(ps: ParameterSet) -> tuple[object, ...]:
    """What :meth:`CalibrationModel._compile` reads of a parameter set (values excepted)."""
    return (tuple((p.name, p.target, p.slot, p.motion, p.urdf_value) for p in ps), ps.couplings)


class CalibrationModel:
    """Predictions and the identification Jacobian of a parameterised robot.

    Args:
        robot: The robot (its twin is used for kinematics and regressors).
        parameters: The parameter set.
        length: Characteristic length ``L`` weighting rotation residuals [m/rad].

    The robot is never mutated: placements are written into a private copy of the twin.
    Evaluations may run from several threads at once (the compiled kernel serialises its calls
    on one model, the Python path holds a lock); copies and pickles rebuild the kernel.
    """

    def __init__(self, robot: Robot, parameters: ParameterSet, length: float = DEFAULT_LENGTH):
        if isinstance(length, bool) or not isinstance(length, (int, float)) or not length > 0 or length == np.inf:
            raise ParameterError(f"characteristic length must be a finite number > 0 [m/rad], got {length!r}")
        self.robot = robot
        self.parameters = parameters
        self.length = float(length)
        self._model = robot.twin.copy()
        self._data = self._model.createData()
        self._fid = robot.frame_id(robot.frame)
        self._placements = self._compile()
        self._scratch = _Scratch(6 * (self._model.njoints - 1))
        self._plans: dict[bytes, _TwistPlan] = {}
        self._lock = threading.RLock()
        self._frame_joint = int(robot.twin.frames[self._fid].parentJoint)
        self._joint_rows = np.array([placement_rows(M) for M in list(robot.twin.jointPlacements)[1:]])
        self._frame_row = placement_rows(robot.twin.frames[self._fid].placement)
        self._stack_slots()
        # the compiled kernel (pincal.kernel), or None: the Python loop below
        self._kernel = self._make_kernel()
        self._expanded: tuple[weakref.ref[np.ndarray], np.ndarray] | None = None

    def __copy__(self) -> CalibrationModel:
        # a shallow copy shares the twin, its data and buffers: it must share their lock and
        # kernel too (the default would rebuild both through __getstate__ and race on the rest)
        other = object.__new__(CalibrationModel)
        other.__dict__.update(self.__dict__)
        return other

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_kernel"] = self._kernel is not None  # rebuilt where it is unpickled, if it can be
        del state["_lock"]
        state["_expanded"] = None  # (a weak reference does not pickle)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        compiled = state.pop("_kernel")
        self.__dict__.update(state)
        self._kernel = self._make_kernel() if compiled else None
        self._lock = threading.RLock()

    def _make_kernel(self) -> Kernel | None:
        """The kernel of the twin, given this model's chains (None: the Python path)."""
        kernel = Kernel.of(self._model)
        if kernel is None:
            return None
        ps = self._placements
        kernel.set_targets(
            Targets(
                kinds=np.array([TARGET_KINDS[t.target.kind.value] for t in ps], dtype=np.intc),
                joints=np.array([t.index if t.target.kind == TargetKind.JOINT else 0 for t in ps], dtype=np.intc),
                starts=np.array([0] + [b for _, b in self._slots], dtype=np.intc),
                motions=np.array([MOTIONS[m.value] for t in ps for m in t.motions], dtype=np.intc),
                N=np.array([placement_rows(t.N) for t in ps]).reshape(-1, 12),
                S_all=np.ascontiguousarray(self._S_all, dtype=float),
                joint_rows=np.ascontiguousarray(self._joint_rows, dtype=float).reshape(-1, 12),
                frame_joint=self._frame_joint,
                frame_row=np.ascontiguousarray(self._frame_row, dtype=float),
            )
        )
        return kernel

    def _twin_configurations(self, q: np.ndarray) -> np.ndarray:
        """``robot.expand_many(q)``, remembered for a read-only array that owns its data.

        A pose set's configurations are such an array, evaluated again and again by a solve.
        """
        if isinstance(q, np.ndarray) and not q.flags.writeable and q.flags.owndata:
            hit = self._expanded
            if hit is not None and hit[0]() is q:
                return hit[1]
            Q = self.robot.expand_many(q)
            Q.setflags(write=False)
            self._expanded = (weakref.ref(q), Q)
            return Q
        return self.robot.expand_many(q)

    def with_parameters(self, parameters: ParameterSet) -> CalibrationModel:
        """The model with another parameter set of the same structure, without compiling it again.

        The structure is what the placement chains are made of: each parameter's name, target,
        slot, motion and URDF value, and the couplings; nominal values, bounds and free flags
        may differ (a registered nominal, recentred bounds). Another structure gives a new
        model. The two models share their twin, kernel and lock, as copies do.
        """
        if _structure(parameters) != _structure(self.parameters):
            return CalibrationModel(self.robot, parameters, self.length)
        other = copy.copy(self)
        other.parameters = parameters
        return other

    @property
    def compiled(self) -> bool:
        """True when evaluations run in the compiled kernel (:mod:`pincal.kernel`)."""
        return self._kernel is not None

    @property
    def kernel(self) -> Kernel | None:
        """The compiled kernel evaluations run in, or None (the pure-Python path)."""
        return self._kernel

    def __repr__(self) -> str:
        return (
            f"CalibrationModel(robot={self.robot.name!r}, frame={self.robot.frame!r}, "
            f"parameters={self.parameters.name!r} ({len(self.parameters.free_names)} free), length={self.length})"
        )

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

    def check_poses(self, poses: PoseSet) -> None:
        """Raise :class:`DataError` if ``poses`` does not belong to this robot."""
        if tuple(poses.joint_names) != tuple(self.robot.joint_names):
            raise DataError(
                f"pose set joints {', '.join(poses.joint_names)} do not match robot "
                f"{self.robot.name}'s independent joints {', '.join(self.robot.joint_names)}",
                poses.source,
            )

    def forward(
        self, theta: np.ndarray, q: np.ndarray, regressor: bool = False
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """FK of the measured frame at every configuration: ``(R_base_ee, p_base_ee, K or None)``.

        Args:
            theta: Parameter values [m, rad].
            q: Independent configurations, shape ``(m, nq)`` [rad or m].
            regressor: Also return Pinocchio's frame kinematic regressor (LOCAL) per pose.

        ``R`` and ``p`` are new arrays; ``K`` is a buffer of this model, valid until its next
        evaluation (copy it to keep it; with threads, see :class:`CalibrationModel`).
        """
        theta = np.asarray(theta, dtype=float)
        Q = self._twin_configurations(q)
        if self._kernel is not None and not regressor:
            out = self._run_kernel(theta, Q, base=False)
            return out["R"], out["p"], None
        with self._lock:
            R, p, K = self._python_forward(theta, Q, regressor)
            return R.copy(), p.copy(), K

    def _python_forward(
        self, theta: np.ndarray, Q: np.ndarray, regressor: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        # the pure-Python path of forward(): buffers of this model (the caller holds the lock)
        self._write(self._model, theta)
        model, data, fid = self._model, self._data, self._fid
        H, K = self._scratch.get(Q.shape[0], regressor)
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
        if K is None:
            for i in range(Q.shape[0]):
                fk(model, data, Q[i])
                H[i] = frame(model, data, fid).homogeneous
        else:
            for i in range(Q.shape[0]):
                fk(model, data, Q[i])
                K[i] = reg(model, data, fid, local)
                H[i] = oMf[fid].homogeneous
        return H[:, :3, :3], H[:, :3, 3], K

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
        theta = np.asarray(theta, dtype=float)
        cols = np.arange(len(self.parameters)) if columns is None else np.asarray(columns, dtype=int)
        if self._kernel is not None:
            out = self._run_kernel(theta, self._twin_configurations(q), cols if twists else None)
            return FramePrediction(out["R"], out["p"], out.get("G"))
        # the regressor is only needed when a joint placement moves with the asked columns
        need_K = twists and any(t.target.kind == TargetKind.JOINT and t.S[:, cols].any() for t in self._placements)
        with self._lock:  # the buffers are read until the twists are made
            R_base_ee, p_base_ee, K = self._python_forward(theta, self._twin_configurations(q), need_K)
            T_ref_base = self.base_pose(theta).inverse()
            R_ref_ee = T_ref_base.rotation @ R_base_ee
            p_ref_ee = p_base_ee @ T_ref_base.rotation.T + T_ref_base.translation
            G = self._twists(theta, K, R_ref_ee, p_ref_ee, cols) if twists else None
        return FramePrediction(R_ref_ee, p_ref_ee, G)

    def _twist_plan(self, cols: np.ndarray) -> _TwistPlan:
        """What the twists of ``cols`` need that does not depend on theta (cached per ``cols``)."""
        key = cols.tobytes()
        plan = self._plans.get(key)
        if plan is not None:
            return plan
        S = self._S_all[:, cols]
        columns: dict[TargetKind, tuple[int, slice | list[int]]] = {}
        where: dict[TargetKind, np.ndarray] = {}
        maps: dict[TargetKind, np.ndarray] = {}
        for kind, rows in self._kind_rows.items():  # the slots of each kind's targets
            sub = S[rows]
            moved = np.flatnonzero(sub.any(axis=0))
            if not moved.size:
                continue
            maps[kind] = np.zeros((S.shape[0], moved.size))
            maps[kind][rows] = sub[:, moved]
            c = moved.tolist()
            columns[kind], where[kind] = (len(c), _index(c)), np.asarray(c, dtype=np.intc)
        plan = _TwistPlan(columns, where, maps)
        self._plans[key] = plan
        return plan

    def _chains(self, theta: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """``(R, p, Gamma)`` of every target's chain at ``theta`` (:func:`pincal.chain.chain_transform`)."""
        values = (self._S_all @ theta).tolist()
        slots = zip(self._placements, self._slots, strict=True)
        return [chain_transform(t.motions, tuple(values[a:b])) for t, (a, b) in slots]

    def _twist_blocks(
        self, chains: list[tuple[np.ndarray, np.ndarray, np.ndarray]], cols: np.ndarray
    ) -> tuple[_TwistPlan, dict[TargetKind, np.ndarray]]:
        """The pose-independent twists per kind of target moved by ``cols`` (the Python path's).

        Joints: ``(6 nj, n)``, stacked per twin joint (the regressor's columns); tool and base:
        ``(6, n)``. Every chain Jacobian side by side is ``Gamma_all`` (joints' scattered into
        their twin joint's rows); ``B_k = Gamma_all S_k`` with the plan's slot maps.
        """
        plan = self._twist_plan(cols)
        gamma = np.hstack([c[2] for c in chains]) if chains else np.zeros((6, 0))
        blocks: dict[TargetKind, np.ndarray] = {}
        for kind, S_k in plan.maps.items():
            if kind == TargetKind.JOINT:
                nj = self._model.njoints - 1
                scattered = np.zeros((nj, 6, gamma.shape[1]))
                scattered[self._joint_slot_joint, :, self._joint_slot] = gamma[:, self._joint_slot].T
                blocks[kind] = scattered.reshape(6 * nj, -1) @ S_k
            else:
                blocks[kind] = gamma @ S_k
        return plan, blocks

    def _stack_slots(self) -> None:
        """Theta-independent arrays: every target's slot map stacked, where its slots are, per kind."""
        ps = self._placements
        self._S_all = np.vstack([t.S for t in ps]) if ps else np.zeros((0, len(self.parameters)))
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

    def _run_kernel(
        self,
        theta: np.ndarray,
        Q: np.ndarray,
        cols: np.ndarray | None = None,
        base: bool = True,
        **measured: Any,
    ) -> dict[str, np.ndarray]:
        """One pass of the compiled kernel at ``theta``; with ``cols``, the twists of those columns."""
        return self._kernel_pass(Q, cols, base, **measured)(theta)

    def _kernel_pass(self, Q: np.ndarray, cols: np.ndarray | None = None, base: bool = True, **measured: Any) -> Pass:
        """The kernel's pass over configurations ``Q`` (twists of ``cols``), to call with theta.

        The kernel evaluates the chains itself (the placements and body Jacobians
        :meth:`_chains` and :meth:`_twist_blocks` give the Python path); what it needs of
        ``cols`` is the plan's slot maps, made once per column set.
        """
        kernel = self._kernel
        assert kernel is not None
        maps = self._twist_plan(cols).kernel_maps if cols is not None else None
        n = cols.size if cols is not None else 0
        return kernel.prepare(Q, maps, n, base=base, **measured)

    def measured_pass(
        self,
        q: np.ndarray,
        position: np.ndarray,
        rotation: np.ndarray | None,
        columns: np.ndarray,
        jacobian: bool,
        kinematic: bool,
        both: bool = False,
    ) -> Pass | None:
        """The rows of measured poses (or points) in one compiled pass, to call with theta; None without the kernel.

        The rows of :class:`pincal.residuals.PoseBlock`: ``residual``, ``J`` (with ``jacobian``),
        ``e_p`` and ``e_r`` (with ``rotation``), and with ``both`` ``J_other`` (the other
        Jacobian: :meth:`pincal.kernel.Kernel.prepare`).
        """
        if self._kernel is None:
            return None
        return self._kernel_pass(
            self._twin_configurations(q),
            np.asarray(columns, dtype=int) if jacobian else None,
            frames=False,
            measured=(position, rotation),
            length=self.length,
            jacobian=jacobian,
            kinematic=kinematic,
            both=both,
        )

    def _twists(
        self, theta: np.ndarray, K: np.ndarray | None, R_ref_ee: np.ndarray, p_ref_ee: np.ndarray, cols: np.ndarray
    ) -> np.ndarray:
        """Body twists of ``T_ref_ee`` per parameter in ``cols``, shape ``(m, 6, n_cols)``.

        Each group of columns is computed where it is nonzero: the joint placements' through one
        GEMM over all poses on their columns only, the tool's as a constant, the base's through
        the adjoint on its columns only.
        """
        m = R_ref_ee.shape[0]
        nj = self._model.njoints - 1
        plan, blocks = self._twist_blocks(self._chains(theta), cols)
        G = np.zeros((m, 6, cols.size))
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
