"""Base and tool frames from a pose set, before identification (the pose kinds' nuisance start).

:func:`register` -- the base frame ``T_base_ref`` and the tool (point or frame) that best fit a
pose set under the nominal kinematics: a closed-form start (:func:`register_frames`) polished by
least squares over the base and tool parameters. Within :func:`shared_registrations`
(``--preset auto``'s comparison, whose candidates register the same nominal kinematics onto the
same training poses), each distinct registration is computed once.
"""

from __future__ import annotations

import contextlib
import contextvars
import hashlib
from collections.abc import Callable, Iterator

import numpy as np
import pinocchio as pin

from pincal.estimation.identifiability import scale_columns
from pincal.estimation.problem import Problem
from pincal.estimation.solvers import solve
from pincal.exceptions import DataError
from pincal.geometry.rigid import kabsch, kabsch_rotation
from pincal.kinds.pose_block import PoseBlock
from pincal.kinds.pose_set import PoseSet
from pincal.model.calibration_model import CalibrationModel, Kinematics
from pincal.model.parameters import Kind, Motion, TargetKind, base_values


def register_frames(
    model: CalibrationModel,
    poses: PoseSet,
    iterations: int = 8,
    kinematics: Kinematics | None = None,
    block: PoseBlock | None = None,
) -> dict[str, float]:
    """Closed-form base frame and tool (point or frame) for the kinematics of the nominal values.

    Alternates (i) the rotation of ``T_base_ref`` by Kabsch registration of the measured points
    onto the predicted tool points and (ii) the tool point ``t`` (in the measured frame) and the
    base translation by linear least squares of ``R_base_ref p_meas + p_base_ref = p_base_ee +
    R_base_ee t``. For full poses the tool rotation is the SO(3) (chordal) mean of
    ``R_base_ee^T R_base_ref R_meas``. Returns values
    of the base (``X .. Rz``) and tool (``tool.*``) parameters present in the set.
    ``kinematics``: Pinocchio's passes over ``poses.q`` to share (:class:`Kinematics`); ``block``: the
    pose block of ``poses`` whose passes to share (its parts' when it is streamed).
    """
    ps = model.parameters
    tool = [p for p in ps if p.kind == Kind.TOOL]
    theta = ps.nominal.copy()
    for p in tool:
        theta[ps.index(p.name)] = p.urdf_value
    if block is not None:
        R_base_ee, p_base_ee = block.forward(theta)
    else:
        R_base_ee, p_base_ee = model.workspace(poses.q, kinematics=kinematics).forward(theta)
    _check_frame_moves(model, p_base_ee, poses)
    t = _tool_point(poses.position, p_base_ee, R_base_ee, iterations, model, poses) if tool else np.zeros(3)
    T_base_ref, _ = _kabsch(model, poses, p_base_ee + np.einsum("nij,j->ni", R_base_ee, t))
    values = base_values(T_base_ref)
    by_motion = {p.motion: p for p in tool}
    for k, mot in enumerate((Motion.TX, Motion.TY, Motion.TZ)):
        if mot in by_motion:
            values[by_motion[mot].name] = by_motion[mot].urdf_value + float(t[k])
    if Motion.RX in by_motion and not poses.position_only:
        M = np.sum(np.transpose(R_base_ee, (0, 2, 1)) @ T_base_ref.rotation @ poses.rotation, axis=0)
        U, _, Vt = np.linalg.svd(M)
        R_tool = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0]) @ Vt
        for mot, v in zip((Motion.RX, Motion.RY, Motion.RZ), pin.rpy.matrixToRpy(R_tool), strict=True):
            values[by_motion[mot].name] = by_motion[mot].urdf_value + float(v)
    return {k: v for k, v in values.items() if k in ps.names}


def _spread(points: np.ndarray) -> float:
    """How far points leave their best line [m]: the second singular value of the centred points, per point."""
    centred = points - points.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    return float(s[1] / np.sqrt(len(points))) if len(s) > 1 else 0.0


def _kabsch(model: CalibrationModel, poses: PoseSet, predicted: np.ndarray):
    """:func:`kabsch` of the measured onto the predicted points, a degenerate set said with its file and frame."""
    try:
        return kabsch(poses.position, predicted)
    except DataError as exc:
        frame = model.robot.frame
        where = f"{len(poses)} poses"
        if _spread(np.asarray(poses.position)) <= _spread(predicted):
            what = (
                f"the measured positions of its {where} lie on one line ({_spread(poses.position) * 1e3:.3g} mm off "
                "it): the base frame's rotation about it is undetermined; measure poses spread in more than one "
                "direction"
            )
        else:
            what = (
                f"the measured frame {frame!r} of robot {model.robot.name} is predicted on one line at its {where} "
                f"({_spread(predicted) * 1e3:.3g} mm off it): the joints they move do not move it (is --frame "
                f"{frame} the frame the tracker measures? give it with --frame)"
            )
        raise DataError(f"cannot register the tracker's frame ({exc}): {what}", poses.source) from None


def _check_frame_moves(model: CalibrationModel, p_base_ee: np.ndarray, poses: PoseSet) -> None:
    """A measured frame that the configurations move along a line at most cannot be registered: say which frame.

    Raises:
        DataError: The predicted positions of the measured frame are (nearly) collinear, naming
            the frame, how far it moves and the frame the data's joints move (``--frame``).
    """
    if len(p_base_ee) < 3:
        return
    centred = p_base_ee - p_base_ee.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    if s[1] > 1e-9 * max(s[0], 1e-3):  # (a plane or more: the registration is determined)
        return
    from pincal.model.robot import default_frame

    robot = model.robot
    better, joint = default_frame(robot)
    spread = float(np.ptp(p_base_ee, axis=0).max()) * 1e3
    hint = f" (e.g. --frame {better}, the link of {joint})" if better != robot.frame else ""
    raise DataError(
        f"measured frame {robot.frame!r} of robot {robot.name} moves along a line at most over these "
        f"configurations (its predicted positions span {spread:.1f} mm): the registration points are collinear; "
        f"measure a frame the data's joints move with --frame{hint}",
        poses.source,
    )


#: Above this many poses :func:`_tool_point` solves its 6-column least squares by the normal
#: equations when they are well conditioned (the pseudo-inverse of the 3m x 6 matrix took 6.5 s of
#: a 1M-pose run); smaller sets keep the pseudo-inverse, to the bit.
NORMAL_EQUATIONS_POSES = 20_000

#: Largest condition number of the normal matrix solved directly (its error ~ eps cond: 2e-8).
_NORMAL_COND = 1e8


def _tool_point(
    P: np.ndarray,
    p_base_ee: np.ndarray,
    R_base_ee: np.ndarray,
    iterations: int,
    model: CalibrationModel,
    poses: PoseSet,
) -> np.ndarray:
    """The alternation of :func:`register_frames` from ``t = 0``: the tool point ``t``."""
    m = len(P)
    _kabsch(model, poses, p_base_ee)  # the checks (>= 3 points, not collinear), once
    # [R_base_ee, -I] (t, p_base_ref) = R_base_ref p_meas - p_base_ee: the same least-squares
    # matrix at every iteration, so its solver is set up once
    solve_ls = _normal_solver(R_base_ee) if m > NORMAL_EQUATIONS_POSES else None
    if solve_ls is None:
        A = np.zeros((3 * m, 6))
        A[:, :3] = R_base_ee.reshape(3 * m, 3)
        A[:, 3:] = -np.tile(np.eye(3), (m, 1))
        A_pinv = np.linalg.pinv(A)

        def solve_ls(b: np.ndarray) -> np.ndarray:
            return A_pinv @ b.ravel()

    centred = P - P.mean(axis=0)
    t = np.zeros(3)
    for _ in range(iterations):
        R = kabsch_rotation(P, p_base_ee + R_base_ee @ t, centred)
        t = solve_ls(P @ R.T - p_base_ee)[:3]
    return t


def _normal_solver(R_base_ee: np.ndarray) -> Callable[[np.ndarray], np.ndarray] | None:
    """``b -> argmin |A x - b|`` for ``A = [R_i, -I]`` stacked, by its 6 x 6 normal matrix (None: ill-conditioned).

    ``A^T A = [[m I, -sum R_i^T], [-sum R_i, m I]]`` and ``A^T b = (sum R_i^T b_i, -sum b_i)``:
    O(m) without forming ``A``.
    """
    m = len(R_base_ee)
    S = R_base_ee.sum(axis=0)
    G = np.block([[m * np.eye(3), -S.T], [-S, m * np.eye(3)]])
    w = np.linalg.eigvalsh(G)
    if not w[0] > 0 or w[-1] / w[0] > _NORMAL_COND:
        return None
    L = np.linalg.cholesky(G)

    def solve_ls(b: np.ndarray) -> np.ndarray:
        rhs = np.concatenate([np.einsum("nji,nj->i", R_base_ee, b), -b.sum(axis=0)])
        return np.linalg.solve(L.T, np.linalg.solve(L, rhs))

    return solve_ls


def register(model: CalibrationModel, poses: PoseSet) -> dict[str, float]:
    """Base and tool values registering the nominal kinematics onto ``poses``.

    A closed-form start (:func:`register_frames`) refined by least squares over the base and
    tool parameters, every other parameter at its nominal value. Starting the calibration from
    this registered nominal keeps the identifiability analysis away from the degenerate point
    "tool at the flange origin", where wrist offsets have zero columns.

    A nominal value the user gave (``ParameterSet.given``, a TOML ``[nominal]`` table) is the
    start of its parameter instead of the closed form: the polish moves it only as far as the
    data ask.
    """
    memo = _SHARED.get()
    key = _registration_key(model, poses) if memo is not None else b""
    if memo is not None and key in memo and memo[key][0] is model.robot:
        return dict(memo[key][1])
    values = _register(model, poses)
    if memo is not None:  # (the robot held: its id, in the key, is not reused while the memo lives)
        memo[key] = (model.robot, dict(values))
    return values


#: The registrations already computed, by :func:`_registration_key`, with their robot (None: not shared).
_SHARED: contextvars.ContextVar[dict[bytes, tuple[object, dict[str, float]]] | None] = contextvars.ContextVar(
    "pincal_shared_registrations", default=None
)


@contextlib.contextmanager
def shared_registrations() -> Iterator[None]:
    """Within: :func:`register` computes each registration once (the same model kinematics and poses).

    What a registration reads is its key: the robot (the same object, held while the memo
    lives), every joint placement of its twin with the parameters' nominal values written, every
    parameter that is not a joint's (base, tool, compliance, nuisance: definition, nominal value,
    bounds, given or not), the length and the poses (joint readings, measurements, covariances).
    Candidate models that differ only in which joint parameters are free get the same base and
    tool, bit for bit, as computing them again.
    """
    token = _SHARED.set({})
    try:
        yield
    finally:
        _SHARED.reset(token)


def _registration_key(model: CalibrationModel, poses: PoseSet) -> bytes:
    ps = model.parameters
    h = hashlib.blake2b(digest_size=32)
    h.update(repr((id(model.robot), model.robot.frame, float(model.length), poses.joint_names)).encode())
    twin = model.robot.twin.copy()
    model._write(twin, ps.nominal)
    for M in twin.jointPlacements:  # every joint's, in the twin's order (those without parameters too)
        h.update(M.homogeneous.tobytes())
    others = [p for p in ps if p.target.kind != TargetKind.JOINT]
    h.update(repr([(p, p.name in ps.given) for p in others]).encode())  # (a Parameter's repr: every field)
    for a in (poses.q, poses.position, poses.quaternion, poses.covariance):
        h.update(b"-" if a is None else repr(a.shape).encode() + np.ascontiguousarray(a, dtype=float).tobytes())
    return h.digest()


def _register(model: CalibrationModel, poses: PoseSet) -> dict[str, float]:
    ps = model.parameters
    block = PoseBlock(model, poses)  # its kinematics serve the closed form and the polish (one Pinocchio pass)
    start = {k: v for k, v in register_frames(model, poses, block=block).items() if k not in ps.given}
    cols = np.array([ps.index(n) for n in ps.names if ps[n].kind in (Kind.BASE, Kind.TOOL)], dtype=int)
    theta = ps.values(start)
    problem = Problem(ps, [block], model.length)
    # base + tool are identifiable from any non-degenerate data: a plain LM polish suffices
    scale = 1.0 / scale_columns(ps, tuple(ps.names[i] for i in cols), model.length)
    unbounded = np.full(cols.size, np.inf)
    sol = solve(problem.function(cols, theta), theta[cols], scale, -unbounded, unbounded, "lm")
    return {ps.names[i]: float(v) for i, v in zip(cols, sol.x, strict=True)}
