"""The noise of a measured pose: from the tracker's marker noise through the tools to the residual.

A tracker measures marker positions with noise; a tool's pose is the least-squares (Kabsch) fit
of its markers; a calibration pose is the *relative* pose of two tools,
``T_ref_ee = T_trk_ref^-1 T_trk_ee``. To first order the error of each step is linear, so the
covariance of a measured pose follows in closed form (no Monte Carlo: the tests compare it with
one).

**One tool.** Markers ``m_k`` (tool frame, ``k = 1..n``), centroid ``c``, offsets
``r_k = m_k - c``, isotropic noise ``sigma`` per axis. With the fitted pose perturbed on the
right, ``t' = t + R dt``, ``R' = R exp(dw)`` (both in the tool's own frame)::

    Cov(dw) = sigma^2 S^-1,      S = sum_k (|r_k|^2 I - r_k r_k^T)
    dt      = e_c + c x dw,      Cov(e_c) = sigma^2 / n I,  e_c and dw uncorrelated

so the tool's covariance is constant in its own frame (:func:`tool_covariance`). A small tool
(the linkage's reference tool: markers 60-120 mm apart) has a large ``S^-1``.

**Relative pose.** With ``a = (a_t, a_w)`` the reference tool's error and ``b`` the platform
tool's, and ``T_ref_ee = (R, p)``::

    dp  = R b_t - a_t + [p]x a_w        (position error in ref) [m]
    phi = b_w - R^T a_w                 (rotation error in ee: R_meas = R_true exp(phi)) [rad]

which is exactly the residual ``[p_meas - p_pred, log3(R_pred^T R_meas)]`` of a pose set
(:mod:`pincal.kinds.pose_block`). The lever arm ``[p]x a_w`` dominates: the reference tool's
rotation noise times the distance to the platform, so the noise is anisotropic, correlated
between position and rotation and different from pose to pose (:func:`relative_pose_covariance`).
The mean of ``N`` independent frames of a static window has ``1/N`` of it.

**Joint readings.** An encoder of ``c`` counts per revolution reads the angle to within its
step ``2 pi / c``: an error of variance ``step^2 / 12`` that a window's frames do not average
(the reading is the same for all of them). Through the measured frame's Jacobian
``J = [v; w]`` (Pinocchio, frame ``ee``, per joint), the residual moves by ``[R v; w] dq``:
``C_q = A J diag(step^2 / 12) J^T A^T`` with ``A = diag(R_ref_ee, I)`` (:func:`joint_covariance`).
On the linkage, j5's 797.6 counts per revolution (a 7.9 mrad step) outweigh the averaged
tracker noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from pincal.exceptions import DataError
from pincal.measurement.tools import MarkerTool

if TYPE_CHECKING:
    from pincal.model.robot import Robot

#: The linkage's tracker (paper, section 4): Polaris, 0.350 mm RMS volumetric accuracy per marker.
POLARIS_MARKER_RMS = 0.35e-3
POLARIS_SOURCE = (
    "NDI Polaris: 0.350 mm RMS volumetric accuracy per marker (the paper's section 4, from NDI's "
    "specification: one marker over 1200 positions, mean of 30 samples, 20 C)"
)


def skew(v: np.ndarray) -> np.ndarray:
    """``[v]x`` for each vector of ``v`` (shape ``(..., 3)`` to ``(..., 3, 3)``)."""
    v = np.asarray(v, dtype=float)
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def tool_covariance(markers: np.ndarray, sigma: float) -> np.ndarray:
    """Covariance ``(6, 6)`` of a tool's fitted pose ``(dt, dw)`` in the tool's frame [m^2, m rad, rad^2].

    Args:
        markers: Marker coordinates in the tool frame, shape ``(n, 3)`` [m], ``n >= 3`` not on a line.
        sigma: Noise of one marker coordinate (per axis) [m].

    Raises:
        DataError: Fewer than 3 markers, markers on a line, ``sigma`` not > 0.
    """
    m = np.asarray(markers, dtype=float)
    if m.ndim != 2 or m.shape[1] != 3 or m.shape[0] < 3:
        raise DataError(f"a tool needs at least 3 markers [x, y, z], got an array of shape {m.shape}")
    if not (math.isfinite(sigma) and sigma > 0):
        raise DataError(f"the marker noise must be a number > 0 [m], got {sigma!r}")
    c = m.mean(axis=0)
    r = m - c
    S = np.sum(r * r) * np.eye(3) - r.T @ r
    if np.linalg.cond(S) > 1e12:
        raise DataError("the tool's markers lie on a line: its rotation about that line is not measured")
    W = sigma**2 * np.linalg.inv(S)
    C = skew(c)
    out = np.empty((6, 6))
    out[:3, :3] = sigma**2 / m.shape[0] * np.eye(3) + C @ W @ C.T
    out[:3, 3:] = C @ W
    out[3:, :3] = (C @ W).T
    out[3:, 3:] = W
    return 0.5 * (out + out.T)


def relative_pose_covariance(
    rotation: np.ndarray, position: np.ndarray, reference: np.ndarray, platform: np.ndarray
) -> np.ndarray:
    """Covariance ``(m, 6, 6)`` of the residual ``[dp (ref), phi (ee)]`` of each relative pose.

    Args:
        rotation: ``R_ref_ee`` of each pose, shape ``(m, 3, 3)``.
        position: ``p_ref_ee`` of each pose, shape ``(m, 3)`` [m].
        reference: The reference tool's covariance (:func:`tool_covariance`), ``(6, 6)``.
        platform: The platform tool's covariance, ``(6, 6)``.
    """
    R = np.asarray(rotation, dtype=float).reshape(-1, 3, 3)
    p = np.asarray(position, dtype=float).reshape(-1, 3)
    m = R.shape[0]
    JA = np.zeros((m, 6, 6))
    JA[:, :3, :3] = -np.eye(3)
    JA[:, :3, 3:] = skew(p)
    JA[:, 3:, 3:] = -np.transpose(R, (0, 2, 1))
    JB = np.zeros((m, 6, 6))
    JB[:, :3, :3] = R
    JB[:, 3:, 3:] = np.eye(3)
    out = JA @ reference @ np.transpose(JA, (0, 2, 1)) + JB @ platform @ np.transpose(JB, (0, 2, 1))
    return 0.5 * (out + np.transpose(out, (0, 2, 1)))


@dataclass(frozen=True)
class ToolNoise:
    """The noise model of two-tool relative poses: the tracker's marker noise and both tools.

    Attributes:
        marker_rms: 3-D RMS error of one marker position [m] (a tracker's volumetric accuracy;
            per axis ``marker_rms / sqrt(3)``).
        reference: The tool of the measurement reference frame ``ref``.
        platform: The tool on the measured frame ``ee``.
        source: Where ``marker_rms`` comes from (a specification, a measurement).
    """

    marker_rms: float
    reference: MarkerTool
    platform: MarkerTool
    source: str = ""

    def __post_init__(self) -> None:
        if not (isinstance(self.marker_rms, (int, float)) and math.isfinite(self.marker_rms) and self.marker_rms > 0):
            raise DataError(f"noise.marker_rms must be a number > 0 [m], got {self.marker_rms!r}")

    @property
    def sigma(self) -> float:
        """Per-axis marker noise [m]."""
        return self.marker_rms / math.sqrt(3.0)

    def covariance(self, rotation: np.ndarray, position: np.ndarray, frames: np.ndarray | None = None) -> np.ndarray:
        """Covariance ``(m, 6, 6)`` of each pose's residual; of the mean of ``frames`` frames when given."""
        cov = relative_pose_covariance(
            rotation,
            position,
            tool_covariance(self.reference.markers, self.sigma),
            tool_covariance(self.platform.markers, self.sigma),
        )
        if frames is not None:
            n = np.asarray(frames, dtype=float).reshape(-1)
            if n.shape[0] != cov.shape[0] or not np.all(n >= 1):
                raise DataError(f"frames per pose must be >= 1, one per pose ({cov.shape[0]}), got {n.shape[0]}")
            cov = cov / n[:, None, None]
        return cov

    def describe(self) -> str:
        """One line for reports and the result JSON."""
        return (
            f"tracker marker noise {self.marker_rms * 1e3:.3g} mm RMS through tools "
            f"{self.reference.name} (ref) and {self.platform.name} (ee)" + (f"; {self.source}" if self.source else "")
        )


def joint_covariance(robot: Robot, q: np.ndarray, rotation: np.ndarray, variance: np.ndarray) -> np.ndarray:
    """Covariance ``(m, 6, 6)`` of each pose's residual from joint-reading errors of ``variance`` [rad^2 or m^2].

    Args:
        robot: The robot (its measured frame), at its nominal geometry.
        q: Joint readings, shape ``(m, nq)``, in the robot's joint order.
        rotation: ``R_ref_ee`` of each pose (measured), ``(m, 3, 3)``.
        variance: Each joint's reading variance, shape ``(nq,)``.
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    R = np.asarray(rotation, dtype=float).reshape(-1, 3, 3)
    var = np.asarray(variance, dtype=float).reshape(-1)
    J = np.array([robot.frame_jacobian(qi) for qi in q])  # (m, 6, nq) in the frame
    J[:, :3, :] = R @ J[:, :3, :]  # position rows in ref
    return np.einsum("mij,j,mkj->mik", J, var, J)


def encoder_variance(steps: dict[str, float], joint_names: tuple[str, ...]) -> np.ndarray:
    """Each joint's reading variance ``step^2 / 12`` (0 for a joint without a step) [rad^2]."""
    return np.array([steps.get(j, 0.0) ** 2 / 12.0 for j in joint_names])


def scatter_covariance(deviations: np.ndarray) -> np.ndarray:
    """Covariance ``(6, 6)`` of the mean of a static window from its frames' deviations ``(N, 6)``.

    The sample covariance of the frames about their mean, divided by ``N``: what the window's
    scatter says about its mean when the frames' errors are independent.
    """
    d = np.asarray(deviations, dtype=float)
    n = d.shape[0]
    if n < 2:
        raise DataError("a window's scatter needs at least 2 frames")
    d = d - d.mean(axis=0)
    return d.T @ d / (n - 1) / n
