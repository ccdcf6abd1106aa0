"""The paper's nominal base frame from known poses (eq. (12), Table 2).

Eq. (12): ``T_base_ee = T_base_ref T_ref_ee``. At each known pose ``k`` the nominal model gives
``T_base_ee(q_k)`` and the tracker measures ``T_ref_ee,k``, so every pose yields an estimate
``T_base_ref,k = T_base_ee(q_k) T_ref_ee,k^-1``. Two combinations: ``mean``, the intrinsic SE(3)
mean of the ``T_base_ref,k`` (the paper averages roll, pitch, yaw and the translations; an SE(3)
mean does the same without Euler-angle artefacts); ``fit``, the pose minimising the RMS of the
residuals of all poses (DESIGN's metric with the characteristic length), by least squares over
X Y Z Rx Ry Rz alone ("a root-mean-square minimization ... very close to (13)").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from pincal.calibration.identify import calibrate
from pincal.geometry.rigid import se3_mean
from pincal.io.display import html_repr, short_repr
from pincal.kinds.pose_set import PoseSet
from pincal.model.calibration_model import CalibrationModel
from pincal.model.paper_data import EQ13
from pincal.model.parameters import Kind, ParameterSet, base_values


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

    __repr__ = short_repr
    _repr_html_ = html_repr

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
    # every pose alike, as the paper's average of eq. (12): the nominal model's errors, not the
    # tracker's noise, dominate these residuals (a noise check would only say so)
    res = calibrate(fit_model, poses.with_covariance(None))
    after = res.identification[1]
    return BaseFrameEstimate(mean, res.base_pose(), after.rms_translation, after.rms_rotation or 0.0, len(poses))


def eq13_rpy() -> dict[str, float]:
    """X Y Z Rx Ry Rz of the paper's printed matrix (13), projected onto SO(3)."""
    M = np.array(EQ13)
    U, _, Vt = np.linalg.svd(M[:, :3])
    R = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
    return base_values(pin.SE3(R, M[:, 3]))
