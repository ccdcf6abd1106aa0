"""Synchronisation and static poses: from an encoder log and a tracker log to a pose set.

The DAQ logs the encoders continuously; the tracker reports the tools at its own rate on its
own clock, shifted by an unknown lag (section 5). :func:`prepare`:

1. joint angles from counts (joint-level calibration), joint speed on a 100 Hz grid;
2. the platform pose in the reference tool (``T_ref_ee``) per tracker frame, its speed;
3. the lag ``t_trk = t_daq + lag`` maximising the cross-correlation of the two normalised speed
   profiles (FFT over the admissible range ``|lag| <= max_lag_s``), refined by a parabola
   through the peak;
4. static windows: runs of the encoder log slower than ``static_speed_rad_s`` lasting at least
   ``min_dwell_s``, trimmed by ``trim_s`` at both ends;
5. per window: the joint readings (constant counts, else rejected), the tracker frames inside
   it (at least ``min_frames``, else rejected), their drift between the first and last thirds
   of the window (above ``max_drift_m`` and 5 sigma of the frame noise: rejected as moving),
   and the SE(3) mean of the relative poses.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
import scipy.signal

from pincal.exceptions import DataError
from pincal.measurement.config import MeasurementConfig, PrepareSettings
from pincal.measurement.encoders import EncoderLog
from pincal.measurement.tracker import RelativePoses, TrackerLog, recompute_from_markers, relative_poses
from pincal.poses import PoseSet
from pincal.rigid import log3, matrix_to_quat, se3_mean

GRID_DT = 0.01  # [s]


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
    """

    start: float
    end: float
    frames: int
    kept: bool
    reason: str = ""
    noise_t: float = float("nan")
    noise_r: float = float("nan")


@dataclass(frozen=True, eq=False)
class Prepared:
    """Result of :func:`prepare`.

    Attributes:
        poses: The pose set.
        lag: Estimated lag ``t_trk - t_daq`` [s].
        correlation: Normalised cross-correlation at the lag [-].
        windows: Every static window found, kept or not.
        counts: Tracker frame statistics (frames, both tools, missing, renormalised).
    """

    poses: PoseSet
    lag: float
    correlation: float
    windows: tuple[Window, ...]
    counts: dict[str, int] = field(default_factory=dict)

    def summary(self) -> str:
        """What a person reads after ``pincal prepare``."""
        kept = [w for w in self.windows if w.kept]
        rej = [w for w in self.windows if not w.kept]
        c = self.counts
        lines = [
            f"tracker frames {c.get('frames', 0)}, with both tools {c.get('both', 0)}, "
            + ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in c.items() if k not in ("frames", "both")),
            f"estimated lag (tracker - DAQ clock) {self.lag:+.4f} s (correlation {self.correlation:.3f})",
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
        return "\n".join(lines)


def _grid_speed(t: np.ndarray, x: np.ndarray, t0: float, t1: float, smooth: float = 0.2) -> np.ndarray:
    """Speed |dx/dt| on a uniform grid ``t0 .. t1`` (linear interpolation, moving-average smoothing)."""
    grid = np.arange(t0, t1, GRID_DT)
    xi = np.stack([np.interp(grid, t, x[:, k]) for k in range(x.shape[1])], 1)
    v = np.linalg.norm(np.gradient(xi, GRID_DT, axis=0), axis=1)
    n = max(1, int(round(smooth / GRID_DT)))
    return np.convolve(v, np.ones(n) / n, mode="same")


def estimate_lag(
    t_enc: np.ndarray, q: np.ndarray, rel: RelativePoses, max_lag: float, sources: tuple[str, str] = ("", "")
) -> tuple[float, float]:
    """Lag ``t_trk - t_daq`` [s] and the normalised correlation at it.

    Raises:
        DataError: The logs cannot overlap within ``max_lag``, or no clear correlation peak.
    """
    te0, te1 = float(t_enc[0]), float(t_enc[-1])
    tt0, tt1 = float(rel.time[0]), float(rel.time[-1])
    if tt0 - max_lag > te1 or tt1 + max_lag < te0:
        raise DataError(
            f"the encoder log ({sources[0]}: {te0:.3f}-{te1:.3f} s) and the tracker log "
            f"({sources[1]}: {tt0:.3f}-{tt1:.3f} s) do not overlap in time, even allowing a "
            f"clock lag of +-{max_lag} s"
        )
    x = _grid_speed(t_enc, q, te0, te1)
    y = _grid_speed(rel.time, rel.position, tt0, tt1)
    x = (x - x.mean()) / (x.std() or 1.0)
    y = (y - y.mean()) / (y.std() or 1.0)
    c = scipy.signal.correlate(y, x, mode="full", method="fft")
    lags_idx = scipy.signal.correlation_lags(len(y), len(x), mode="full")
    lags = tt0 - te0 + lags_idx * GRID_DT
    ok = np.abs(lags) <= max_lag
    if not ok.any():
        raise DataError(f"no admissible lag within +-{max_lag} s between {sources[0]} and {sources[1]}")
    # normalise by the number of overlapping samples so that partial overlaps compare
    overlap = np.minimum(len(x), len(y) - lags_idx) - np.maximum(0, -lags_idx)
    cn = np.where(ok & (overlap > 0), c / np.maximum(overlap, 1), -np.inf)
    k = int(np.argmax(cn))
    frac = 0.0
    if 0 < k < len(c) - 1 and np.isfinite(cn[k - 1]) and np.isfinite(cn[k + 1]):
        a, b, d = cn[k - 1], cn[k], cn[k + 1]
        den = a - 2 * b + d
        frac = 0.5 * (a - d) / den if den != 0 else 0.0
    lag = float(lags[k] + frac * GRID_DT)
    # Pearson correlation of the overlapping parts at the chosen lag
    shift = int(round((lag - (tt0 - te0)) / GRID_DT))
    if shift >= 0:
        xs, ys = x[: max(0, min(len(x), len(y) - shift))], y[shift : shift + len(x)]
    else:
        xs, ys = x[-shift : -shift + len(y)], y[: max(0, min(len(y), len(x) + shift))]
    m = min(len(xs), len(ys))
    corr = float(np.corrcoef(xs[:m], ys[:m])[0, 1]) if m > 10 else 0.0
    if not np.isfinite(corr) or corr < 0.3:
        raise DataError(
            f"could not synchronise {sources[0]} with {sources[1]}: best correlation of joint and "
            f"tool speed {corr:.2f} (< 0.3); do the logs record the same motion?"
        )
    return lag, corr


def static_windows(
    t: np.ndarray, q: np.ndarray, speed_limit: float, min_dwell: float, trim: float
) -> list[tuple[float, float]]:
    """Static windows ``(start, end)`` [s] of a joint trajectory, trimmed at both ends."""
    grid = np.arange(t[0], t[-1], GRID_DT)
    if grid.size < 3:
        return []
    qi = np.stack([np.interp(grid, t, q[:, k]) for k in range(q.shape[1])], 1)
    # speed over a 0.2 s baseline so that single encoder counts do not read as motion
    n = max(1, int(round(0.2 / GRID_DT)))
    d = np.zeros(len(grid))
    d[n:] = np.max(np.abs(qi[n:] - qi[:-n]), axis=1) / (n * GRID_DT)
    d[:n] = d[n] if len(d) > n else 0.0
    static = d < speed_limit
    out = []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], static.astype(int), [0]])))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        start, end = grid[a] + trim, grid[b - 1] - trim
        # the speed baseline looks back 0.2 s: the window really starts when motion stopped
        if end - start >= min_dwell - 2 * trim:
            out.append((float(start), float(end)))
    return out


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
    return Window(start, end, int(frames.size), True, "", noise_t, noise_r), T


def prepare(
    encoders: EncoderLog,
    tracker: TrackerLog,
    config: MeasurementConfig,
    joint_names: tuple[str, ...],
    lag: float | None = None,
    from_markers: bool = False,
) -> Prepared:
    """Pose set from raw logs (see the module docstring).

    Args:
        encoders: Encoder log (DAQ clock).
        tracker: Tracker log (tracker clock) with the ``platform`` and ``reference`` tools.
        config: Encoders, tools and settings.
        joint_names: Joint columns of the pose set, in model order.
        lag: Known lag ``t_trk - t_daq`` [s]; estimated when None.
        from_markers: Recompute each tool's pose from its marker positions and the tool
            definition of ``config`` instead of using the poses the tracker reported.

    Raises:
        DataError: Logs that do not overlap, tools never seen, no usable static window.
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
    corr = float("nan")
    if lag is None:
        lag, corr = estimate_lag(encoders.time, q, rel, s.max_lag_s, (str(encoders.source), str(tracker.source)))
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
    return Prepared(poses, float(lag), corr, tuple(windows), rel.counts)
