"""A pose set from a bag's joint and measurement streams, synchronised as ``pincal prepare`` does.

The streams of :func:`pincal.measurement.bag.read_streams` are handed to the measurement stage
unchanged in method (:func:`pincal.measurement.sync.prepare`): the joint readings play the
encoder log (the DAQ clock: the JointState header stamps), the measurements the tracker log
(the tracker clock: the measurement topic's header stamps), with an identity ``reference``
tool, so that ``T_ref_tool`` is the measured pose itself. ``prepare`` then estimates the clock
offset ``t_meas = t_joints + lag`` from the motion both streams record
(:func:`pincal.measurement.clock.estimate_lag`, checked on the static windows of both), finds
the static windows of the joints, and averages the measurements inside each (SE(3) mean).

Joint readings are floating point, not encoder counts: the static tests of ``prepare`` (the
joints may not move by more than one count inside a window) see them quantised to
``resolution`` (default :data:`JOINT_RESOLUTION`, 0.1 mrad); the joint values written are the
median of the raw readings inside each kept window, not quantised. Times are taken from the
first joint stamp, so the windows of the summary read in seconds into the recording.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from pincal.exceptions import DataError
from pincal.kinds.pose_set import PoseSet
from pincal.measurement.bag import JointStream, PoseStream, ros_type, stream_rate
from pincal.measurement.clock import static_windows
from pincal.measurement.config import EncoderConfig, MeasurementConfig, PrepareSettings
from pincal.measurement.encoders import EncoderLog
from pincal.measurement.sync import Prepared, prepare
from pincal.measurement.tracker import ToolTrack, TrackerLog

#: Joint readings closer than this are the same reading in the static tests [rad or m].
JOINT_RESOLUTION = 1e-4
#: Largest clock offset searched between the two streams by default [s]: both were recorded
#: together, so their stamps differ by the clocks' offset and latencies, not by hours.
MAX_LAG_S = 5.0
#: The static-window settings of a bag (``prepare``'s, with the lag bounded by MAX_LAG_S).
BAG_SETTINGS = PrepareSettings(max_lag_s=MAX_LAG_S)


@dataclass(frozen=True, eq=False)
class BagPoses:
    """A pose set from a bag and how it was made.

    Attributes:
        poses: The pose set (position-only for a point stream).
        prepared: What :func:`pincal.measurement.sync.prepare` found: the lag, the windows.
        joints: The joint stream read.
        target: The measurement stream read.
        t0: Header stamp of the first joint message [s]: the origin of the windows' times.
    """

    poses: PoseSet
    prepared: Prepared
    joints: JointStream
    target: PoseStream
    t0: float

    @property
    def lag(self) -> float:
        """Clock offset ``t_meas - t_joints`` between the header stamps of the streams [s]."""
        return self.prepared.lag

    def summary(self) -> str:
        """What a person reads after ``pincal import-bag``: the streams, then ``prepare``'s report."""
        j, m = self.joints, self.target
        lines = [_stream_line(j.topic, "sensor_msgs/JointState", j.time, f"joints {', '.join(j.names)}")]
        for n, what in ((j.skipped, "without every kept joint"), (j.duplicates, "with a repeated stamp")):
            if n:
                lines.append(f"  skipped {n} messages {what}")
        frame = f"{m.child} in frame {m.frame or '(none)'}" if m.child else f"frame {m.frame or '(none)'}"
        lines.append(_stream_line(m.topic, ros_type(m.msgtype), m.time, frame))
        for n, what in ((m.invalid, "without a valid measurement"), (m.duplicates, "with a repeated stamp")):
            if n:
                lines.append(f"  skipped {n} messages {what}")
        lines.append(
            f"clocks: 'DAQ' = {j.topic}, 'tracker' = {m.topic} (header stamps); "
            f"times in seconds from the first joint stamp ({self.t0:.3f} s)"
        )
        # prepare's report without its first line (tracker-file tool counts, meaningless here)
        lines += self.prepared.summary().splitlines()[1:]
        kind = "points" if self.poses.position_only else "poses"
        lines.append(f"{len(self.poses)} {kind} with joints {', '.join(self.poses.joint_names)}")
        return "\n".join(lines)


def _stream_line(topic: str, msgtype: str, time: np.ndarray, what: str) -> str:
    rate, gaps, longest = stream_rate(time)
    text = f"{topic} ({msgtype}): {len(time)} messages, {rate:.1f} Hz over {time[-1] - time[0]:.1f} s"
    if gaps:
        text += f", {gaps} gaps (dropped messages; longest {longest:.2f} s)"
    return f"{text}; {what}"


def _encoder_log(joints: JointStream, t0: float, resolution: float) -> tuple[EncoderLog, MeasurementConfig]:
    """The joint stream as an encoder log of ``resolution`` per count, and its configuration."""
    counts = np.rint(joints.position / resolution).astype(np.int64)
    log = EncoderLog(joints.names, joints.time - t0, counts, joints.where)
    # one count = resolution: counts_per_rev = quadrature * lines = 2 pi / resolution
    encoders = {j: EncoderConfig(j, lines=2.0 * math.pi / resolution, quadrature=1.0) for j in joints.names}
    return log, MeasurementConfig(encoders, {})


def _tracker_log(target: PoseStream, t0: float) -> TrackerLog:
    """The measurement stream as a tracker log: ``platform`` measured, ``reference`` the identity."""
    n = len(target.time)
    identity = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    quat = identity if target.quaternion is None else target.quaternion
    frames, time, valid = np.arange(n), target.time - t0, np.ones(n, dtype=bool)
    none = np.zeros((n, 0, 3))
    tools = {
        "platform": ToolTrack("platform", frames, time, valid, quat, target.position, np.zeros(n), none),
        "reference": ToolTrack("reference", frames, time, valid, identity, np.zeros((n, 3)), np.zeros(n), none),
    }
    return TrackerLog(tools, target.where)


def poses_from_streams(
    joints: JointStream,
    target: PoseStream,
    settings: PrepareSettings = BAG_SETTINGS,
    lag: float | None = None,
    resolution: float = JOINT_RESOLUTION,
) -> BagPoses:
    """The pose set of a bag's streams (see the module docstring).

    Args:
        joints: Joint readings (header stamps).
        target: Measured poses or points (header stamps, maybe on another clock).
        settings: Static-window settings; ``max_lag_s`` bounds the offset searched.
        lag: Known offset ``t_meas - t_joints`` [s] (checked, reported as given); estimated
            when None.
        resolution: Joint readings closer than this count as unchanged [rad or m], > 0.

    Raises:
        DataError: Streams whose clocks cannot be aligned (no overlap within ``max_lag_s``, no
            motion, ambiguous), no usable static window (each names the topics).
    """
    if not (math.isfinite(resolution) and resolution > 0):
        raise DataError(f"joint resolution must be a number > 0, got {resolution!r}")
    t0 = float(joints.time[0])
    if lag is None:
        _check_overlap(joints, target, t0, settings.max_lag_s)
    enc, config = _encoder_log(joints, t0, resolution)
    config = replace(config, prepare=settings)
    q = enc.angles(config.encoders)
    if not static_windows(enc.time, q, settings.static_speed_rad_s, settings.min_dwell_s, settings.trim_s):
        raise DataError(
            f"no static window: the joints never rest (slower than {settings.static_speed_rad_s:g} rad/s for at "
            f"least {settings.min_dwell_s:g} s) in {enc.time[-1]:.1f} s of joint states; pincal needs the robot "
            "to hold each pose to be measured",
            joints.where,
        )
    prepared = prepare(enc, _tracker_log(target, t0), config, joints.names, lag=lag)
    q = _raw_medians(joints, t0, prepared)  # replaces the quantised readings
    p = prepared.poses
    quat = None if target.quaternion is None else p.quaternion
    poses = PoseSet(p.joint_names, p.labels, q, p.position, quat)
    return BagPoses(poses, prepared, joints, target, t0)


def _check_overlap(joints: JointStream, target: PoseStream, t0: float, max_lag: float) -> None:
    """The streams' stamps overlap within ``max_lag`` (the test of ``estimate_lag``, said for a bag)."""
    (a0, a1), (b0, b1) = joints.time[[0, -1]] - t0, target.time[[0, -1]] - t0
    if b0 - max_lag > a1 or b1 + max_lag < a0:
        raise DataError(
            f"the header stamps of {joints.topic} ({a0:.1f}-{a1:.1f} s) and {target.topic} ({b0:.1f}-{b1:.1f} s) "
            f"do not overlap, even allowing a clock offset of +-{max_lag:g} s: stamped on clocks "
            f"{b0 - a0:+.0f} s apart? (--max-lag S searches larger offsets, --lag S gives a known one)",
            joints.source,
        )


def _raw_medians(joints: JointStream, t0: float, prepared: Prepared) -> np.ndarray:
    """Median raw joint reading in each kept window (``prepare``'s are quantised)."""
    t = joints.time - t0
    kept = [w for w in prepared.windows if w.kept]
    if len(kept) != len(prepared.poses):
        raise DataError(f"{len(kept)} kept windows for {len(prepared.poses)} poses", joints.where)
    return np.array([np.median(joints.position[(t >= w.start) & (t <= w.end)], axis=0) for w in kept])
