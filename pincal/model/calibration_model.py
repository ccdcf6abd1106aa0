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

import contextlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from pincal.exceptions import ParameterError
from pincal.geometry.linalg import one_blas_thread
from pincal.model.chain import chain_placement, chain_transform
from pincal.model.parameters import Motion, ParameterSet, Target, TargetKind
from pincal.model.robot import Robot

#: From how many rows a GEMM of the twists runs on one BLAS thread (below, OpenBLAS uses one anyway).
BLAS_ROWS = 20_000

#: Configurations per chunk of the twists' products (their temporaries fit in the cache).
TWIST_CHUNK = 2048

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
    with the kind's twists ``B_k = Gamma_all S_k`` (:meth:`CalibrationModel._twist_blocks`);
    for compliances, ``maps`` holds their joints' axis twists in the regressor's rows.
    """

    columns: dict[TargetKind, tuple[int, slice | list[int]]]
    maps: dict[TargetKind, np.ndarray]
    compliance: np.ndarray | None = None  # which compliances (of the model's) the columns move


class FramePrediction:
    """Predicted measured frames ``T_ref_ee`` and (when the workspace computes them) their body twists.

    Attributes:
        rotation: ``R_ref_ee`` per configuration, shape ``(m, 3, 3)``.
        position: ``p_ref_ee`` per configuration, shape ``(m, 3)`` [m].

    The twists ``G`` (``T_ref_ee(theta + dtheta) = T_ref_ee exp6(G dtheta)``, shape
    ``(m, 6, n_columns)``, rows ``[v; omega]``) are what a residual's Jacobian is made of; most
    residuals need only a product ``[Mv G_v; Mw G_w]`` (:meth:`left`), which is computed without
    ``G`` (one GEMM over all configurations per group of columns). Both read the workspace's
    buffers of this evaluation: valid until the workspace evaluates again.
    """

    def __init__(
        self,
        rotation: np.ndarray,
        position: np.ndarray,
        left: Callable[[np.ndarray | None, np.ndarray | None], np.ndarray] | None = None,
    ):
        self.rotation = rotation
        self.position = position
        self._left = left
        self._G: np.ndarray | None = None

    def __repr__(self) -> str:
        return f"FramePrediction({self.rotation.shape[0]} frames, twists={self._left is not None})"

    @property
    def twists(self) -> np.ndarray | None:
        """``G``, shape ``(m, 6, n_columns)`` (None when the workspace computes no twists)."""
        if self._left is None:
            return None
        if self._G is None:
            self._G = self._left(None, None)
        return self._G

    def left(self, Mv: np.ndarray | None, Mw: np.ndarray | None) -> np.ndarray:
        """``[Mv G_v; Mw G_w]`` per configuration, shape ``(m, kv + kw, n_columns)``.

        Args:
            Mv: ``(m, kv, 3)`` (or broadcastable) applied to the translational rows of ``G``;
                None for none of them.
            Mw: ``(m, kw, 3)`` applied to the rotational rows; None for none.

        Raises:
            ValueError: The workspace computes no twists, or neither factor is given.
        """
        if self._left is None:
            raise ValueError("this prediction has no twists: make the workspace with twists=True")
        if Mv is None and Mw is None:
            raise ValueError("left(): give Mv, Mw or both")
        return self._left(Mv, Mw)


@dataclass(frozen=True)
class _Compliance:
    """The compliances of a parameter set: a joint's deflection ``-c_j tau_j(q)`` about its axis.

    ``tau_j(q)`` is the gravity torque (force) on twin joint ``j`` at the configuration, from the
    URDF's inertias at the nominal geometry (:meth:`Kinematics.torques`): what the joint's drive
    holds. A drive of stiffness ``k_j`` holding it gives way by ``tau_j / k_j`` in the sense of
    gravity, so the joint's coordinate is the reading minus ``c_j tau_j`` with ``c_j = 1 / k_j >= 0``
    (the sag under gravity). Its twist is the joint's axis twist in the frame kinematic
    regressor's block of the joint, times ``-tau_j(q)``.
    """

    index: np.ndarray  # parameter indices
    q_index: np.ndarray  # each joint's coordinate in the twin configuration
    v_index: np.ndarray  # and in its velocity (the gravity torque's row)
    axes: np.ndarray  # (6 nj, n): each joint's axis twist S_j in its block of rows

    def shift(self, theta: np.ndarray, torques: np.ndarray, nq: int) -> np.ndarray:
        """The twin configurations' deflections at ``theta``, shape ``(m, nq)``."""
        dq = np.zeros((torques.shape[0], nq))
        dq[:, self.q_index] = -torques[:, self.v_index] * np.asarray(theta)[self.index][None, :]
        return dq


def _compile_compliance(robot: Robot, ps: ParameterSet) -> _Compliance | None:
    comp = [(i, p) for i, p in enumerate(ps) if p.target.kind == TargetKind.COMPLIANCE]
    if not comp:
        return None
    twin = robot.twin
    data = twin.createData()
    pin.forwardKinematics(twin, data, pin.neutral(twin))
    nj = twin.njoints - 1
    axes = np.zeros((6 * nj, len(comp)))
    q_index, v_index = [], []
    for k, (_, p) in enumerate(comp):
        jid = robot.twin_joint_id(p.target.name)
        joint = twin.joints[jid]
        if joint.nv != 1:
            raise ParameterError(f"parameter {p.name}: a compliance needs a joint of one degree of freedom")
        S = np.asarray(data.joints[jid].S).reshape(6, -1)[:, 0]
        axes[6 * (jid - 1) : 6 * jid, k] = S
        q_index.append(joint.idx_q)
        v_index.append(joint.idx_v)
    axes.setflags(write=False)
    return _Compliance(
        np.array([i for i, _ in comp], dtype=int), np.array(q_index, dtype=int), np.array(v_index, dtype=int), axes
    )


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
        self._compliance = _compile_compliance(robot, parameters)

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

    def workspace(
        self,
        q: np.ndarray,
        columns: np.ndarray | None = None,
        twists: bool = False,
        kinematics: Kinematics | None = None,
    ) -> Workspace:
        """A workspace evaluating this model at configurations ``q`` (twists of ``columns``).

        ``kinematics`` (:meth:`kinematics` of the same ``q``) shares Pinocchio's passes with
        other workspaces (of this model or another of the same robot).
        """
        return Workspace(self, q, columns, twists, kinematics)

    def kinematics(self, q: np.ndarray) -> Kinematics:
        """Pinocchio's passes over configurations ``q``, to share between workspaces (:class:`Kinematics`)."""
        return Kinematics(self.robot, q)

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
            if target.kind in (TargetKind.NUISANCE, TargetKind.COMPLIANCE):
                continue  # measured objects (their blocks read them); compliances (_compile_compliance)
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

    def _write(self, model: pin.Model, theta: np.ndarray) -> bytes:
        """Write the placements of ``theta`` into ``model``; the joint placements' bytes (a cache key)."""
        key = []
        for t in self._placements:
            if t.target.kind == TargetKind.BASE:
                continue
            M = t.placement(theta)
            if t.target.kind == TargetKind.JOINT:
                model.jointPlacements[t.index] = M
                key.append(M.homogeneous.tobytes())
            else:
                model.frames[t.index].placement = M
        return b"".join(key)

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
        comp = self._compliance
        if comp is not None:
            position = {int(c): k for k, c in enumerate(cols)}
            at = [k for k, i in enumerate(comp.index) if int(i) in position]
            if at:
                moved = np.array([position[int(comp.index[k])] for k in at])
                order = np.argsort(moved)
                chosen = np.array([at[k] for k in order], dtype=int)
                maps[TargetKind.COMPLIANCE] = comp.axes[:, chosen]
                columns[TargetKind.COMPLIANCE] = (len(at), _index(moved[order].tolist()))
                return _TwistPlan(columns, maps, chosen)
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
            if kind == TargetKind.COMPLIANCE:  # the joints' axes: no chain
                blocks[kind] = S_k
            elif kind == TargetKind.JOINT:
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


_I3 = np.eye(3)
_I3.setflags(write=False)


def _times_constant(M: np.ndarray, X: np.ndarray, m: int) -> np.ndarray:
    """``M_i X`` of per-pose ``M`` ``(m, k, 3)`` (or one ``(k, 3)``, or broadcast) and one ``X``: ``(m, k, c)``."""
    M = np.asarray(M)
    if M.ndim == 2 or (M.ndim == 3 and M.strides[0] == 0):  # one matrix for every pose
        one = (M if M.ndim == 2 else M[0]) @ X
        return np.broadcast_to(one, (m, *one.shape))
    if M.flags.c_contiguous:  # one GEMM over the stacked rows
        return (M.reshape(-1, M.shape[-1]) @ X).reshape(M.shape[0], M.shape[1], X.shape[1])
    return M @ X


def _parents_from_regressor(K: np.ndarray, P: pin.SE3, root: int, F: pin.SE3) -> np.ndarray:
    """``T_base_j`` of the frame's parent joint from its LOCAL regressors ``K`` ``(m, 6, 6 nj)``.

    The block of the first joint of the frame's support (its parent is the universe; placement
    ``P``) is ``Ad(X)``, ``X = T_base_f^-1 P``: ``X``'s rotation is the block's lower right,
    ``[p]x R`` its upper right; then ``T_base_f = P X^-1`` and ``T_base_j = T_base_f F^-1``.
    """
    m = K.shape[0]
    blk = K[:, :, 6 * (root - 1) : 6 * root]
    R, pxR = blk[:, 3:, 3:], blk[:, :3, 3:]
    Rt = np.transpose(R, (0, 2, 1))
    px = np.matmul(pxR, Rt)  # [p]x (batched 3 x 3 products: GEMMs of 3 columns are slow)
    p = np.stack([px[:, 2, 1], px[:, 0, 2], px[:, 1, 0]], axis=1)
    G = np.matmul(P.rotation, Rt)  # R_base_f = P.R R^T
    Finv = F.inverse()
    T = np.zeros((m, 4, 4))
    T[:, :3, :3] = np.matmul(G, Finv.rotation)
    t = np.matmul(G, (Finv.translation[:, None] - p[:, :, None]))[:, :, 0]  # R_f (F^-1 t - R^T p)
    T[:, :3, 3] = t + P.translation
    T[:, 3, 3] = 1.0
    return T


def _times(T: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``T_i F`` of stacked ``(m, 4, 4)`` poses and one ``F``: one GEMM (new array)."""
    return (T.reshape(-1, 4) @ F).reshape(T.shape)


class Kinematics:
    """Pinocchio's passes over one configuration set, kept for the next evaluation that needs them.

    A pass runs ``forwardKinematics`` at every configuration and keeps the measured frame's
    parent joint placement ``T_base_j`` (the frame is ``T_base_j F`` with ``F`` its placement in
    the joint, one product over all configurations); a pass with the regressor keeps Pinocchio's
    frame kinematic regressor as well. An evaluation whose joint placements are those of a kept
    pass (the tool and the base moved, or the same point again: a solve's start after the
    analysis, the statistics at the solution) runs no Pinocchio loop. The workspaces of one
    residual block share one (:meth:`CalibrationModel.kinematics`); one thread at a time.

    Args:
        robot: The robot (its twin's structure; placements come with each pass).
        q: Independent configurations, shape ``(m, nq)`` [rad or m].
        keep: How many joint-placement passes to keep (the regressor: the last one).
    """

    def __init__(self, robot: Robot, q: np.ndarray, keep: int = 2):
        self.robot = robot
        self.Q = robot.expand_many(q)
        self._data = robot.twin.createData()
        self._keep = keep
        self._joints: dict[bytes, np.ndarray] = {}  # joint placements -> T_base_j (m, 4, 4)
        self._K: np.ndarray | None = None
        self._K_key: bytes | None = None
        self.generation = 0  # counts the regressor buffer's overwrites (a prediction's twists check it)
        self._torques: np.ndarray | None = None
        self.passes = 0  # Pinocchio loops run (for tests and benchmarks)
        #: Read the frame's parent placements off the regressors in a regressor pass instead of
        #: copying them at each configuration (a third of the loop's time; the same poses to
        #: ~1e-16, not the same bits: a streamed block's parts, :mod:`pincal.kinds.pose_block`).
        self.frames_from_regressor = False

    def __len__(self) -> int:
        return self.Q.shape[0]

    def torques(self) -> np.ndarray:
        """The gravity torques (forces) on the twin's joints at every configuration, ``(m, nv)`` [N m, N].

        ``computeGeneralizedGravity`` with the URDF's inertias at the robot's nominal geometry
        (computed once): what a joint's compliance multiplies.
        """
        if self._torques is None:
            tau = self.robot.gravity_torques(self.Q)
            tau.setflags(write=False)
            self._torques = tau
        return self._torques

    def drop_regressor(self) -> None:
        """Free the regressors' buffer (a streamed block's parts keep only their frames' passes)."""
        self._K = None
        self._K_key = None

    def frames(self, twin: pin.Model, fid: int, key: bytes, shift: np.ndarray | None = None) -> np.ndarray:
        """``T_base_f`` at every configuration (new array), with the twin's placements (``key``: its joints').

        ``shift``: deflections added to the configurations (``key`` must tell them apart).
        """
        frame = twin.frames[fid]
        T_j = self._joints.get(key)
        if T_j is None:
            T_j = self._forward(twin, frame.parentJoint, key, shift)
        return _times(T_j, frame.placement.homogeneous)

    def regressor(
        self, twin: pin.Model, fid: int, key: bytes, shift: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(T_base_f, K)``: the frame's poses and its LOCAL kinematic regressors ``(m, 6, 6 nj)``.

        ``K`` is this object's buffer: valid until the next regressor pass (:attr:`generation`).
        ``shift``: deflections added to the configurations (``key`` must tell them apart).
        """
        frame = twin.frames[fid]
        F = frame.placement.homogeneous
        full = key + F.tobytes()
        if self._K_key != full or key not in self._joints:
            m, nj = len(self), twin.njoints - 1
            if self._K is None:
                self._K = np.empty((m, 6, 6 * nj))
            T_j = np.empty((m, 4, 4))
            K, data, parent = self._K, self._data, frame.parentJoint
            Q = self.Q if shift is None else self.Q + shift
            fk, reg, local, oMi = pin.forwardKinematics, pin.computeFrameKinematicRegressor, pin.LOCAL, data.oMi
            self._K_key = None  # until the loop has finished (an exception leaves no stale key)
            self.generation += 1
            root = int(twin.supports[parent][1]) if self.frames_from_regressor and parent > 0 else 0
            if root:  # the loop without the frames' copies: they are read off the regressors after it
                for i in range(m):
                    fk(twin, data, Q[i])
                    K[i] = reg(twin, data, fid, local)
                T_j = _parents_from_regressor(K, twin.jointPlacements[root], root, frame.placement)
            else:
                for i in range(m):  # the hot loop: local names, one copy of each result per configuration
                    fk(twin, data, Q[i])
                    K[i] = reg(twin, data, fid, local)
                    T_j[i] = oMi[parent].homogeneous
            self.passes += 1
            self._remember(key, T_j)
            self._K_key = full
        assert self._K is not None
        return _times(self._joints[key], F), self._K

    def _forward(self, twin: pin.Model, parent: int, key: bytes, shift: np.ndarray | None) -> np.ndarray:
        m = len(self)
        T_j = np.empty((m, 4, 4))
        Q = self.Q if shift is None else self.Q + shift
        data, fk, oMi = self._data, pin.forwardKinematics, self._data.oMi
        for i in range(m):
            fk(twin, data, Q[i])
            T_j[i] = oMi[parent].homogeneous
        self.passes += 1
        self._remember(key, T_j)
        return T_j

    def _remember(self, key: bytes, T_j: np.ndarray) -> None:
        self._joints.pop(key, None)
        self._joints[key] = T_j
        while len(self._joints) > self._keep:
            self._joints.pop(next(iter(self._joints)))


class Workspace:
    """What evaluations of one model at one configuration set need: Pinocchio's ``Data`` for pincal.

    A copy of the twin (its placements written at each evaluation), its Pinocchio data, the
    twin configurations, the column plan of the twists and the buffers of the kinematic pass.
    One thread at a time; a solve makes its own (:meth:`CalibrationModel.workspace`). A
    prediction's twists read this evaluation's buffers: they are valid until the next one.

    Args:
        model: The calibration model.
        q: Independent configurations, shape ``(m, nq)`` [rad or m].
        columns: Parameter indices of the twists (default: all).
        twists: Whether evaluations compute the twists.
    """

    def __init__(
        self,
        model: CalibrationModel,
        q: np.ndarray,
        columns: np.ndarray | None = None,
        twists: bool = False,
        kinematics: Kinematics | None = None,
    ):
        self.model = model
        self._twin = model.robot.twin.copy()
        if kinematics is not None and (kinematics.robot is not model.robot or kinematics.Q.shape[0] != len(q)):
            raise ValueError("the kinematics passed belong to another robot or configuration set")
        self._kinematics = kinematics if kinematics is not None else Kinematics(model.robot, q)
        n_params = len(model.parameters)
        self._cols = np.arange(n_params) if columns is None else np.asarray(columns, dtype=int)
        self._twists = bool(twists)
        self._plan = model._twist_plan(self._cols) if twists else None
        # the regressor is needed only when a joint placement moves with the columns
        self._need_K = self._plan is not None and (
            TargetKind.JOINT in self._plan.maps or TargetKind.COMPLIANCE in self._plan.maps
        )
        # Whether the groups of columns (joints, tool, base) are apart and cover every column:
        # then each group's product is written in place, else they are summed into zeros.
        apart = False
        if self._plan is not None:
            every = self._group_columns()
            apart = every.size == self._cols.size and np.unique(every).size == every.size
        self._set_groups(apart)

    def _group_columns(self) -> np.ndarray:
        """The columns' positions, group by group (joints, tool, base: the plan's order)."""
        assert self._plan is not None
        taken = [np.arange(self._cols.size)[where] for _, where in self._plan.columns.values()]
        return np.concatenate(taken) if taken else np.zeros(0, dtype=int)

    def _set_groups(self, apart: bool) -> None:
        """Where each group of columns writes.

        ``apart``: the groups (joints, tool, base) move different columns and cover them all;
        each group's product is then written, not summed into zeros. Groups scattered among the
        columns (a subset of the parameters) then write consecutive columns of a chunk in group
        order, put in column order at once (numpy's assignment through a list of columns was the
        slowest step).
        """
        self._apart = apart
        self._grouped: dict[TargetKind, slice | list[int]] = {}
        self._inverse: np.ndarray | None = None  # group order -> column order, when they differ
        if self._plan is None:
            return
        self._grouped = {kind: where for kind, (_, where) in self._plan.columns.items()}
        every = self._group_columns()
        if apart and not np.array_equal(every, np.arange(every.size)):
            start, self._grouped = 0, {}
            for kind, (n, _) in self._plan.columns.items():
                self._grouped[kind] = slice(start, start + n)
                start += n
            self._inverse = np.argsort(every)

    def __repr__(self) -> str:
        return f"Workspace({len(self._kinematics)} configurations, {self._cols.size} columns, twists={self._twists})"

    def forward(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(R_base_ee, p_base_ee)`` at ``theta`` (new arrays)."""
        H = self._pass(np.asarray(theta, dtype=float))
        return H[:, :3, :3].copy(), H[:, :3, 3].copy()

    def __call__(self, theta: np.ndarray) -> FramePrediction:
        """The predicted frames at ``theta`` (new arrays) and, if asked, their twists."""
        model = self.model
        theta = np.asarray(theta, dtype=float)
        K = None
        key, shift = self._write(theta)
        if self._need_K:
            H, K = self._kinematics.regressor(self._twin, model._fid, key, shift)
        else:
            H = self._kinematics.frames(self._twin, model._fid, key, shift)
        T_ref_base = model.base_pose(theta).inverse()
        R_ref_ee = T_ref_base.rotation @ H[:, :3, :3]
        p_ref_ee = H[:, :3, 3] @ T_ref_base.rotation.T + T_ref_base.translation
        if not self._twists:
            return FramePrediction(R_ref_ee, p_ref_ee)
        assert self._plan is not None
        blocks = model._twist_blocks(model._chains(theta), self._plan)
        kinematics, generation = self._kinematics, self._kinematics.generation

        def left(Mv: np.ndarray | None, Mw: np.ndarray | None) -> np.ndarray:
            if K is not None and generation != kinematics.generation:
                raise RuntimeError("the twists of an earlier evaluation: the regressors have been computed again since")
            return self._left_twists(blocks, K, R_ref_ee, p_ref_ee, Mv, Mw, torques)

        torques = None
        if self._plan.compliance is not None and model._compliance is not None:
            torques = self._kinematics.torques()[:, model._compliance.v_index[self._plan.compliance]]
        return FramePrediction(R_ref_ee, p_ref_ee, left)

    def _write(self, theta: np.ndarray) -> tuple[bytes, np.ndarray | None]:
        """The twin's placements at ``theta`` written; the passes' key and the compliances' deflections."""
        key = self.model._write(self._twin, theta)
        comp = self.model._compliance
        if comp is None:
            return key, None
        values = np.asarray(theta)[comp.index]
        if not values.any():
            return key, None  # (no deflection: the same passes as without compliances)
        shift = comp.shift(theta, self._kinematics.torques(), self._twin.nq)
        return key + b"compliance" + values.tobytes(), shift

    def _pass(self, theta: np.ndarray) -> np.ndarray:
        """``T_base_ee`` at every configuration (Pinocchio's kinematics, or a kept pass's)."""
        key, shift = self._write(theta)
        return self._kinematics.frames(self._twin, self.model._fid, key, shift)

    def _left_twists(
        self,
        blocks: dict[TargetKind, np.ndarray],
        K: np.ndarray | None,
        R_ref_ee: np.ndarray,
        p_ref_ee: np.ndarray,
        Mv: np.ndarray | None,
        Mw: np.ndarray | None,
        torques: np.ndarray | None = None,
    ) -> np.ndarray:
        """``M G`` with ``M = [Mv 0; 0 Mw]`` (identity when both are None), shape ``(m, k, n_cols)``.

        ``G`` itself is never formed: per group of columns, the joint placements' is
        ``(M K) B_J`` (``K`` the regressors, one GEMM over all poses into the group's columns),
        the tool's ``M B_F`` and the base's ``-(M Ad(T_ref_ee^-1)) B_B`` (:meth:`CalibrationModel._twist_blocks`).
        """
        plan = self._plan
        assert plan is not None
        m = R_ref_ee.shape[0]
        identity = Mv is None and Mw is None
        kv = 3 if identity else (0 if Mv is None else np.shape(Mv)[-2])
        kw = 3 if identity else (0 if Mw is None else np.shape(Mw)[-2])
        k = kv + kw

        if Mv is not None and np.ndim(Mv) == 2:
            Mv = np.broadcast_to(Mv, (m, *np.shape(Mv)))
        if Mw is not None and np.ndim(Mw) == 2:
            Mw = np.broadcast_to(Mw, (m, *np.shape(Mw)))
        J = (np.empty if self._apart else np.zeros)((m, k, self._cols.size))
        # Chunks of configurations: each chunk's temporaries stay in the cache (one pass over
        # the whole set per product was memory-bound); tall, narrow GEMMs on one BLAS thread
        # (two OpenBLAS threads are slower here than one).
        with one_blas_thread() if m * k >= BLAS_ROWS else contextlib.nullcontext():
            scratch = None if self._inverse is None else np.empty((min(TWIST_CHUNK, m), k, self._cols.size))
            for a in range(0, m, TWIST_CHUNK):
                c = slice(a, min(a + TWIST_CHUNK, m))
                out = J[c] if scratch is None else scratch[: c.stop - c.start]
                self._left_chunk(
                    blocks,
                    None if K is None else K[c],
                    R_ref_ee[c],
                    p_ref_ee[c],
                    None if Mv is None else Mv[c],
                    None if Mw is None else Mw[c],
                    out,
                    kv,
                    identity,
                    None if torques is None else torques[c],
                )
                if scratch is not None:
                    np.take(out, self._inverse, axis=2, out=J[c])  # type: ignore[arg-type]
        return J

    def _left_chunk(
        self,
        blocks: dict[TargetKind, np.ndarray],
        K: np.ndarray | None,
        R_ref_ee: np.ndarray,
        p_ref_ee: np.ndarray,
        Mv: np.ndarray | None,
        Mw: np.ndarray | None,
        J: np.ndarray,
        kv: int,
        identity: bool,
        torques: np.ndarray | None = None,
    ) -> None:
        """:meth:`_left_twists` on one chunk of configurations, into ``J`` (its rows of the result)."""
        plan = self._plan
        assert plan is not None
        out = _Out(J, kv, identity, self._apart, (_I3, _I3) if identity else (Mv, Mw))
        if TargetKind.JOINT in blocks and K is not None:
            out.joints(K, blocks[TargetKind.JOINT], self._grouped[TargetKind.JOINT])
        if TargetKind.FRAME in blocks:  # M B_F
            B, where = blocks[TargetKind.FRAME], self._grouped[TargetKind.FRAME]
            if out.kv:
                out.put(where, out.v, _times_constant(out.Mv, B[:3], out.m))
            if out.kw:
                out.put(where, out.w, _times_constant(out.Mw, B[3:], out.m))
        if TargetKind.BASE in blocks:
            out.base(R_ref_ee, p_ref_ee, blocks[TargetKind.BASE], self._grouped[TargetKind.BASE])
        if TargetKind.COMPLIANCE in blocks and K is not None and torques is not None:
            out.compliance(K, blocks[TargetKind.COMPLIANCE], torques, self._grouped[TargetKind.COMPLIANCE])


class _Out:
    """One chunk's rows ``J`` of ``M G`` being written, group of columns by group."""

    def __init__(self, J: np.ndarray, kv: int, identity: bool, apart: bool, M: tuple):
        self.J, self.m, self.k, self.kv = J, J.shape[0], J.shape[1], kv
        self.kw = self.k - kv
        self.v, self.w = slice(0, kv), slice(kv, self.k)
        self.identity, self.apart = identity, apart
        self.Mv, self.Mw = M

    def put(self, where: slice | list[int], rows: slice, term: np.ndarray) -> None:
        if self.apart:
            self.J[:, rows, where] = term
        else:
            self.J[:, rows, where] += term

    def joints(self, K: np.ndarray, B: np.ndarray, where: slice | list[int]) -> None:
        """``M K B_J``: the GEMM first when it has fewer columns than ``K`` (joint offsets), else ``(M K) B_J``."""
        m, k = self.m, self.k
        if B.shape[1] < K.shape[2]:
            G = (K.reshape(m * 6, -1) @ B).reshape(m, 6, -1)
            if self.kv:
                self.put(where, self.v, G[:, :3] if self.identity else self.Mv @ G[:, :3])
            if self.kw:
                self.put(where, self.w, G[:, 3:] if self.identity else self.Mw @ G[:, 3:])
            return
        if self.identity:
            MK = K.reshape(m * 6, -1)
        else:
            MK3 = np.empty((m, k, K.shape[2]))
            if self.kv:
                np.matmul(self.Mv, K[:, :3], out=MK3[:, self.v])
            if self.kw:
                np.matmul(self.Mw, K[:, 3:], out=MK3[:, self.w])
            MK = MK3.reshape(m * k, -1)
        J2 = self.J.reshape(m * k, -1)
        if self.apart and isinstance(where, slice):
            np.matmul(MK, B, out=J2[:, where])
        elif self.apart:
            J2[:, where] = MK @ B
        else:
            J2[:, where] += MK @ B

    def compliance(self, K: np.ndarray, axes: np.ndarray, torques: np.ndarray, where: slice | list[int]) -> None:
        """``-M (K S_j) tau_j``: each joint's axis twist at the frame, times minus its gravity torque here."""
        G = (K.reshape(self.m * 6, -1) @ axes).reshape(self.m, 6, -1) * -torques[:, None, :]
        if self.kv:
            self.put(where, self.v, G[:, :3] if self.identity else self.Mv @ G[:, :3])
        if self.kw:
            self.put(where, self.w, G[:, 3:] if self.identity else self.Mw @ G[:, 3:])

    def base(self, R_ref_ee: np.ndarray, p_ref_ee: np.ndarray, B: np.ndarray, where: slice | list[int]) -> None:
        """``-M Ad(T_ref_ee^-1) B_B`` with ``Ad(T^-1) = [R^T, -R^T [p]x; 0, R^T]``.

        Rows v: ``-(Mv R^T)(C - p x D)``, rows w: ``-(Mw R^T) D``, for ``B_B = [C; D]``.
        """
        C, D = B[:3], B[3:]
        Rt = np.transpose(R_ref_ee, (0, 2, 1))
        if self.kv:
            E = np.empty((self.m, 3, D.shape[1]))  # C - p x D, column by column
            p0, p1, p2 = p_ref_ee[:, 0, None], p_ref_ee[:, 1, None], p_ref_ee[:, 2, None]
            E[:, 0] = C[0] - (p1 * D[2] - p2 * D[1])
            E[:, 1] = C[1] - (p2 * D[0] - p0 * D[2])
            E[:, 2] = C[2] - (p0 * D[1] - p1 * D[0])
            self.put(where, self.v, -((Rt if self.identity else self.Mv @ Rt) @ E))
        if self.kw:
            self.put(where, self.w, -_times_constant(Rt if self.identity else self.Mw @ Rt, D, self.m))
