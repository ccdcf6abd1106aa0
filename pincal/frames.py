"""Base and tool frames from data, before identification.

* :func:`register` -- the base frame ``T_base_ref`` and the tool (point or frame) that best fit
  a pose set under the nominal kinematics: a closed-form start (:func:`register_frames`)
  polished by least squares over the base and tool parameters.
* :func:`estimate_base_frame` -- the paper's nominal base frame ``A_0,F200 = T_base_ref`` from
  known poses (eq. (12), Table 2). Eq. (12): ``T_base_ee = T_base_ref T_ref_ee``. At each known
  pose ``k`` the nominal model gives ``T_base_ee(q_k)`` and the tracker measures ``T_ref_ee,k``,
  so every pose yields an estimate ``T_base_ref,k = T_base_ee(q_k) T_ref_ee,k^-1``. Two
  combinations: ``mean``, the intrinsic SE(3) mean of the ``T_base_ref,k`` (the paper averages
  roll, pitch, yaw and the translations; an SE(3) mean does the same without Euler-angle
  artefacts); ``fit``, the pose minimising the RMS of the residuals of all poses (DESIGN's
  metric with the characteristic length), by least squares over X Y Z Rx Ry Rz alone ("a
  root-mean-square minimization ... very close to (13)").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from pincal.calibrate import calibrate
from pincal.calibration_model import CalibrationModel
from pincal.identifiability import scale_columns
from pincal.paper_data import EQ13
from pincal.parameters import Kind, Motion, ParameterSet, base_values
from pincal.poses import PoseSet
from pincal.residuals import PoseBlock, Problem
from pincal.rigid import kabsch, kabsch_rotation, se3_mean
from pincal.solvers import solve


def register_frames(model: CalibrationModel, poses: PoseSet, iterations: int = 8) -> dict[str, float]:
    """Closed-form base frame and tool (point or frame) for the kinematics of the nominal values.

    Alternates (i) the rotation of ``T_base_ref`` by Kabsch registration of the measured points
    onto the predicted tool points and (ii) the tool point ``t`` (in the measured frame) and the
    base translation by linear least squares of ``R_base_ref p_meas + p_base_ref = p_base_ee +
    R_base_ee t``. For full poses the tool rotation is the SO(3) (chordal) mean of
    ``R_base_ee^T R_base_ref R_meas``. Returns values
    of the base (``X .. Rz``) and tool (``tool.*``) parameters present in the set.
    """
    ps = model.parameters
    tool = [p for p in ps if p.kind == Kind.TOOL]
    theta = ps.nominal.copy()
    for p in tool:
        theta[ps.index(p.name)] = p.urdf_value
    R_base_ee, p_base_ee = model.forward(theta, poses.q)
    t = _tool_point(poses.position, p_base_ee, R_base_ee, iterations) if tool else np.zeros(3)
    T_base_ref, _ = kabsch(poses.position, p_base_ee + np.einsum("nij,j->ni", R_base_ee, t))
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


def _tool_point(P: np.ndarray, p_base_ee: np.ndarray, R_base_ee: np.ndarray, iterations: int) -> np.ndarray:
    """The alternation of :func:`register_frames` from ``t = 0``: the tool point ``t``."""
    m = len(P)
    A = np.zeros((3 * m, 6))  # [R_base_ee, -I] (t, p_base_ref) = R_base_ref p_meas - p_base_ee
    A[:, :3] = R_base_ee.reshape(3 * m, 3)
    A[:, 3:] = -np.tile(np.eye(3), (m, 1))
    kabsch(P, p_base_ee)  # the checks (>= 3 points, not collinear), once
    A_pinv = np.linalg.pinv(A)  # the same least-squares solution at every iteration
    centred = P - P.mean(axis=0)
    t = np.zeros(3)
    for _ in range(iterations):
        R = kabsch_rotation(P, p_base_ee + R_base_ee @ t, centred)
        t = (A_pinv @ (P @ R.T - p_base_ee).ravel())[:3]
    return t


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
    ps = model.parameters
    start = {k: v for k, v in register_frames(model, poses).items() if k not in ps.given}
    cols = np.array([ps.index(n) for n in ps.names if ps[n].kind in (Kind.BASE, Kind.TOOL)], dtype=int)
    theta = ps.values(start)
    problem = Problem(ps, [PoseBlock(model, poses)], model.length)
    # base + tool are identifiable from any non-degenerate data: a plain LM polish suffices
    scale = 1.0 / scale_columns(ps, tuple(ps.names[i] for i in cols), model.length)
    unbounded = np.full(cols.size, np.inf)
    sol = solve(problem.function(cols, theta), theta[cols], scale, -unbounded, unbounded, "lm")
    return {ps.names[i]: float(v) for i, v in zip(cols, sol.x, strict=True)}


@dataclass(frozen=True)
class BaseFrameEstimate:
    """Both estimates of ``T_base_ref`` and their residuals.

    Attributes:
        mean: SE(3) mean of the per-pose estimates.
        fit: RMS-minimising pose.
        rms_translation_m: RMS translation residual of the fit over the poses [m].
        rms_rotation_rad: RMS rotation residual of the fit [rad].
        poses: Number of poses used.
    """

    mean: pin.SE3
    fit: pin.SE3
    rms_translation_m: float
    rms_rotation_rad: float
    poses: int

    def summary(self) -> str:
        """Both estimates as X Y Z [mm] Rx Ry Rz [rad]."""
        lines = [f"nominal base frame A_0,F200 from {self.poses} known poses (eq. 12)"]
        for name, T in (("SE(3) mean", self.mean), ("RMS fit", self.fit)):
            v = base_values(T)
            lines.append(
                f"  {name:10s}: X {v['X'] * 1e3:9.3f} Y {v['Y'] * 1e3:9.3f} Z {v['Z'] * 1e3:9.3f} mm, "
                f"Rx {v['Rx']:7.4f} Ry {v['Ry']:7.4f} Rz {v['Rz']:7.4f} rad"
            )
        lines.append(f"  fit residual RMS: {self.rms_translation_m * 1e3:.3f} mm, {self.rms_rotation_rad:.4f} rad")
        return "\n".join(lines)


def _base_only(ps: ParameterSet, theta: np.ndarray, start: pin.SE3) -> ParameterSet:
    """The set with only the base free (wide bounds), the others at ``theta``, the base at ``start``."""
    wide = ps.with_bounds(1e3, 1e3, {Kind.BASE})
    base_free = wide.with_free(wide.names, False).with_free([p.name for p in ps if p.kind == Kind.BASE], True)
    out = base_free.with_nominal(base_values(start), recenter_bounds=True)
    return out.with_nominal({p.name: float(v) for p, v in zip(ps, theta, strict=True) if p.kind != Kind.BASE})


def estimate_base_frame(model: CalibrationModel, poses: PoseSet, theta: np.ndarray | None = None) -> BaseFrameEstimate:
    """``T_base_ref`` from known poses under the kinematics of ``theta`` (default nominal).

    Args:
        model: Calibration model with base parameters (e.g. the paper preset).
        poses: The known poses (Table 2) with their measurements ``T_ref_ee``.
        theta: Kinematic parameters; the base part is ignored.
    """
    theta = model.parameters.nominal if theta is None else np.asarray(theta, dtype=float)
    R_base_ee, p_base_ee = model.forward(theta, poses.q)
    R_meas, p_meas = poses.rotation, poses.position
    # T_base_ref,k = T_base_ee,k * T_ref_ee,k^-1
    Rk = R_base_ee @ np.transpose(R_meas, (0, 2, 1))
    pk = p_base_ee - np.einsum("nij,nj->ni", Rk, p_meas)
    mean = se3_mean(Rk, pk)
    fit_model = CalibrationModel(model.robot, _base_only(model.parameters, theta, mean), model.length)
    res = calibrate(fit_model, poses)
    after = res.identification[1]
    return BaseFrameEstimate(mean, res.base_pose(), after.rms_translation, after.rms_rotation or 0.0, len(poses))


def eq13_rpy() -> dict[str, float]:
    """X Y Z Rx Ry Rz of the paper's printed matrix (13), projected onto SO(3)."""
    M = np.array(EQ13)
    U, _, Vt = np.linalg.svd(M[:, :3])
    R = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
    return base_values(pin.SE3(R, M[:, 3]))
