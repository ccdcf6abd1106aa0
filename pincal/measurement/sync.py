"""Synchronisation and static poses: from an encoder log and a tracker log to a pose set.

The DAQ logs the encoders continuously; the tracker reports the tools at its own rate on its
own clock (NDI's ``timespec`` is epoch time, ~1.7e9 s, while a DAQ log usually starts near 0),
shifted by an unknown lag ``t_trk = t_daq + lag`` (section 5). :func:`prepare`:

1. joint angles from counts (joint-level calibration); the platform pose in the reference tool
   (``T_ref_ee``) per tracker frame;
2. the lag (:func:`pincal.measurement.clock.estimate_lag`), searched over every offset at
   which the logs overlap and checked on the static windows of both logs;
3. static windows: runs of the encoder log slower than ``static_speed_rad_s`` lasting at least
   ``min_dwell_s``, trimmed by ``trim_s`` at both ends;
4. per window: the joint readings (constant counts, else rejected), the tracker frames inside
   it (at least ``min_frames``, else rejected), their drift between the first and last thirds
   of the window (above ``max_drift_m`` and 5 sigma of the frame noise: rejected as moving),
   and the SE(3) mean of the relative poses.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from pincal.exceptions import DataError
from pincal.geometry.rigid import log3, matrix_to_quat, se3_mean
from pincal.io.display import html_repr, short_repr
from pincal.kinds.pose_set import PoseSet
from pincal.measurement.clock import LagEstimate, estimate_lag, static_windows
from pincal.measurement.config import MeasurementConfig, PrepareSettings
from pincal.measurement.encoders import EncoderLog
from pincal.measurement.noise import encoder_variance, joint_covariance, scatter_covariance
from pincal.measurement.tracker import RelativePoses, TrackerLog, recompute_from_markers, relative_poses

if TYPE_CHECKING:
    from pincal.model.robot import Robot

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Window:
    """One static window and what became of it.

    Attributes:
        start: Window start, DAQ clock [s] (after trimming).
        end: Window end, DAQ clock [s].
        frames: Tracker frames inside it.
        kept: Whether it became a pose.
        reason: Why it was rejected ("" when kept).
        noise_t: RMS position deviation of its frames from their mean [m].
        noise_r: RMS rotation deviation of its frames from their mean [rad].
        scatter: The covariance of the window's mean pose from its frames' scatter, ``(6, 6)``
            (:func:`pincal.measurement.noise.scatter_covariance`), when kept.
    """

    start: float
    end: float
    frames: int
    kept: bool
    reason: str = ""
    noise_t: float = float("nan")
    noise_r: float = float("nan")
    scatter: np.ndarray | None = field(default=None, repr=False, compare=False)


@dataclass(frozen=True, eq=False)
class Prepared:
    """Result of :func:`prepare`.

    Attributes:
        poses: The pose set.
        lag: Lag ``t_trk - t_daq`` used [s], estimated or given.
        correlation: Correlation of the joint and tool motion at the lag [-] (NaN if unknown).
        windows: Every static window found, kept or not.
        counts: Tracker frame statistics (frames, both tools, missing, renormalised).
        sync: How the lag was found and the agreement figures (:class:`LagEstimate`).
    """

    __repr__ = short_repr
    _repr_html_ = html_repr

    poses: PoseSet
    lag: float
    correlation: float
    windows: tuple[Window, ...]
    counts: dict[str, int] = field(default_factory=dict)
    sync: LagEstimate | None = None

    @property
    def lag_given(self) -> bool:
        """True when the lag was given rather than estimated."""
        return self.sync is not None and self.sync.given

    def summary(self) -> str:
        """What a person reads after ``pincal prepare``."""
        kept = [w for w in self.windows if w.kept]
        rej = [w for w in self.windows if not w.kept]
        c = self.counts
        if self.sync is not None:
            lag_lines = [self.sync.describe()] + [f"  warning: {n}" for n in self.sync.notes]
        else:
            lag_lines = [f"lag (tracker - DAQ clock) {self.lag:+.4f} s (correlation {self.correlation:.3f})"]
        lines = [
            f"tracker frames {c.get('frames', 0)}, with both tools {c.get('both', 0)}, "
            + ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in c.items() if k not in ("frames", "both")),
            *lag_lines,
            f"static windows found {len(self.windows)}, kept {len(kept)}, rejected {len(rej)}",
        ]
        for w in rej:
            lines.append(f"  rejected window {w.start:.2f}-{w.end:.2f} s: {w.reason}")
        if kept:
            nt = np.array([w.noise_t for w in kept]) * 1e3
            nr = np.array([w.noise_r for w in kept]) * 1e3
            fr = np.array([w.frames for w in kept])
            lines.append(
                f"noise per window (RMS about the mean): position median {np.median(nt):.3f} mm "
                f"(max {nt.max():.3f}), rotation median {np.median(nr):.3f} mrad (max {nr.max():.3f}); "
                f"frames per window {fr.min()}-{fr.max()}"
            )
        cov = self.poses.covariance
        if cov is not None:
            sd = np.sqrt(np.trace(cov[:, :3, :3], axis1=1, axis2=2)) * 1e3
            lines.append(
                f"noise model: {self.poses.noise} (written as covariance columns): position noise of the "
                f"poses median {np.median(sd):.3f} mm (max {sd.max():.3f})"
            )
        return "\n".join(lines)


def _window(
    start: float, end: float, counts: np.ndarray, frames: np.ndarray, rel: RelativePoses, s: PrepareSettings
) -> tuple[Window, pin.SE3 | None]:
    """What becomes of one static window: kept with its mean pose, or rejected with the reason."""
    if np.any(counts.max(axis=0) - counts.min(axis=0) > 1):
        return Window(start, end, 0, False, "joints moved during the window"), None
    if frames.size < s.min_frames:
        reason = f"too few tracker frames with both tools ({frames.size} < {s.min_frames})"
        return Window(start, end, int(frames.size), False, reason), None
    p = rel.position[frames]
    # Motion shows as a drift between the first and last thirds of the window, beyond
    # what the frame noise explains (a plain spread would reject every noisy window).
    third = max(1, frames.size // 3)
    drift = float(np.linalg.norm(p[-third:].mean(axis=0) - p[:third].mean(axis=0)))
    # frame noise from successive differences: blind to a slow drift, unlike the spread
    sigma = float(np.sqrt(0.5 * np.mean(np.sum(np.diff(p, axis=0) ** 2, axis=1))))
    limit = max(s.max_drift_m, 5.0 * sigma * np.sqrt(2.0 / third))
    if drift > limit:
        reason = f"platform moved during the window (drift {drift * 1e3:.2f} mm > {limit * 1e3:.2f} mm)"
        return Window(start, end, int(frames.size), False, reason), None
    T = se3_mean(rel.rotation[frames], p)
    dev_t = np.linalg.norm(p - T.translation, axis=1)
    dev_r = np.linalg.norm(log3(np.einsum("ji,njk->nik", T.rotation, rel.rotation[frames])), axis=1)
    noise_t, noise_r = float(np.sqrt(np.mean(dev_t**2))), float(np.sqrt(np.mean(dev_r**2)))
    # deviations in the residual's frames: position in ref, rotation in the mean's (ee) frame
    dev = np.hstack([p - T.translation, log3(np.einsum("ji,njk->nik", T.rotation, rel.rotation[frames]))])
    scatter = scatter_covariance(dev)
    return Window(start, end, int(frames.size), True, "", noise_t, noise_r, scatter), T


def prepare(
    encoders: EncoderLog,
    tracker: TrackerLog,
    config: MeasurementConfig,
    joint_names: tuple[str, ...],
    lag: float | None = None,
    from_markers: bool = False,
    robot: Robot | None = None,
) -> Prepared:
    """Pose set from raw logs (see the module docstring).

    Args:
        encoders: Encoder log (DAQ clock).
        tracker: Tracker log (tracker clock) with the ``platform`` and ``reference`` tools.
        config: Encoders, tools and settings.
        joint_names: Joint columns of the pose set, in model order.
        lag: Known lag ``t_trk - t_daq`` [s] (checked against the static windows, reported as
            given); estimated when None (:func:`estimate_lag`).
        from_markers: Recompute each tool's pose from its marker positions and the tool
            definition of ``config`` instead of using the poses the tracker reported.
        robot: The robot (measured frame ``ee``); when given, the encoders' quantisation
            through its Jacobian joins the poses' covariance (:func:`with_noise`).

    Raises:
        DataError: Logs that cannot be synchronised (see :func:`estimate_lag`), tools never
            seen, no usable static window.
    """
    s = config.prepare
    if tuple(sorted(encoders.joints)) != tuple(sorted(joint_names)):
        raise DataError(
            f"encoder joints {', '.join(encoders.joints)} do not match the robot's {', '.join(joint_names)}",
            encoders.source,
        )
    order = [encoders.joints.index(j) for j in joint_names]
    q = encoders.angles(config.encoders)[:, order]
    counts = encoders.counts[:, order]
    if from_markers:
        tracker = TrackerLog(
            {name: recompute_from_markers(track, config.tool(name)) for name, track in tracker.tools.items()},
            tracker.source,
        )
    rel = relative_poses(tracker, "platform", "reference")
    sync = estimate_lag(encoders.time, q, counts, rel, s, (str(encoders.source), str(tracker.source)), lag)
    lag = sync.lag
    t_daq = rel.time - lag
    windows: list[Window] = []
    labels: list[str] = []
    Q, P, quats = [], [], []
    for start, end in static_windows(encoders.time, q, s.static_speed_rad_s, s.min_dwell_s, s.trim_s):
        inside = (encoders.time >= start) & (encoders.time <= end)
        if not inside.any():
            continue
        frames = np.flatnonzero((t_daq >= start) & (t_daq <= end))
        window, T = _window(start, end, counts[inside], frames, rel, s)
        windows.append(window)
        if T is None:
            continue
        labels.append(f"w{len(labels) + 1:03d}")
        Q.append(np.median(q[inside], axis=0))
        P.append(T.translation)
        quats.append(matrix_to_quat(T.rotation[None])[0])
    if not labels:
        reasons = "; ".join(sorted({w.reason for w in windows})) or "no static window found"
        raise DataError(f"no usable static pose ({len(windows)} windows: {reasons})", encoders.source)
    poses = PoseSet(tuple(joint_names), tuple(labels), np.array(Q), np.array(P), np.array(quats))
    poses = with_noise(poses, [w for w in windows if w.kept], config, robot)
    return Prepared(poses, float(lag), sync.correlation, tuple(windows), rel.counts, sync)


def with_noise(poses: PoseSet, kept: list[Window], config: MeasurementConfig, robot: Robot | None = None) -> PoseSet:
    """``poses`` with the covariance of each window's mean (its noise model).

    With the tracker's marker noise in the configuration (``[noise]``): that noise through
    both tools and the pose's lever arm, over the window's frames (:mod:`pincal.measurement.noise`);
    a model, so it does not scatter with the few frames of a window. Without it: each window's
    own scatter over its frames (needs at least 7 frames for a 6x6 covariance of full rank).
    Either way, with ``robot``, plus the encoders' quantisation through its Jacobian (not averaged:
    a window reads one count; on the linkage it outweighs the averaged tracker noise).
    """
    frames = np.array([w.frames for w in kept], dtype=float)
    scatter = [w.scatter for w in kept]
    model = config.noise
    if model is not None:
        cov = model.covariance(poses.rotation, poses.position, frames)
        what = f"{model.describe()}, mean of each window's frames"
        if all(c is not None for c in scatter):
            ratio = [np.trace(a[:3, :3]) / np.trace(b[:3, :3]) for a, b in zip(scatter, cov, strict=True)]  # type: ignore[index]
            log.info(
                "the windows' position scatter is %.2f times the tracker model's variance (median over %d windows; "
                "near 1 when the stated marker noise is right)",
                float(np.median(ratio)),
                len(ratio),
            )
    else:
        if any(c is None for c in scatter) or frames.min() < 7:
            return poses
        cov = np.array(scatter)
        eig = np.linalg.eigvalsh(cov)
        if not np.all(eig[:, 0] > 1e-12 * eig[:, -1]):
            return poses  # a window whose frames do not vary in every direction (a perfect or quantised log)
        what = "each static window's scatter over its frames"
    if robot is not None:
        var = encoder_variance(config.encoder_steps, poses.joint_names)
        order = [poses.joint_names.index(j) for j in robot.joint_names]
        cov = cov + joint_covariance(robot, poses.reordered(robot.joint_names).q, poses.rotation, var[order])
        what += ", and the encoders' steps"
    return poses.with_covariance(cov, what)
