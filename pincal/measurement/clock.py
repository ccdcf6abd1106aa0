"""Clock lag between a DAQ log and a tracker log, from the motion both record.

The tracker reports on its own clock (NDI's ``timespec`` is epoch time, ~1.7e9 s, while a DAQ
log usually starts near 0), shifted by an unknown lag ``t_trk = t_daq + lag`` (section 5).
:func:`estimate_lag` searches every offset at which the logs overlap: the cross-correlation of
the joint and tool motion profiles, each on a 10 ms grid from its own first sample, gives
candidate peaks; the one at which the static windows of both logs agree best is the lag,
refused when a second one agrees nearly as well (ambiguous) or when too few windows overlap to
confirm it; a given lag is checked the same way and reported. :func:`static_windows` finds the
encoder log's static windows (also used by :func:`pincal.measurement.sync.prepare`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import scipy.ndimage
import scipy.signal

from pincal.exceptions import DataError
from pincal.geometry.rigid import log3
from pincal.measurement.config import PrepareSettings
from pincal.measurement.tracker import RelativePoses

log = logging.getLogger(__name__)

GRID_DT = 0.01  # [s]
#: Baseline of the motion profiles and of the tracker's static test [s].
MOTION_BASELINE_S = 0.5
#: Weight of rotation speed in the tool speed profile [m/rad].
ROTATION_LENGTH = 0.1
#: Activity = tanh(speed / (ACTIVITY_SCALE * 95th percentile of speed)): about 0 at rest, 1 moving.
ACTIVITY_SCALE = 0.1
#: Tracker frames MOTION_BASELINE_S apart are static when they differ by less than this many sigma.
STATIC_SIGMA = 5.0
#: Tracker static windows are shrunk by this at both ends before the joints are checked in them:
#: the tracker notices a move ~0.1-0.2 s after the encoders do (it needs 5 sigma of motion).
TRACKER_MARGIN_S = 0.2
#: Half-width of the lags searched around a correlation peak by the window refinement [s].
TIGHTEN_S = 0.3
#: Span of the running noise estimate of the tracker frames [s].
NOISE_WINDOW_S = 2.0
#: Offsets searched: the logs overlap over at least this fraction of the shorter one.
MIN_OVERLAP_FRACTION = 0.5
#: Correlation peaks closer than this are one peak [s].
PEAK_SEPARATION_S = 1.0
#: Distinct correlation peaks checked against the static windows.
N_CANDIDATES = 8
#: Fewest static windows (both logs together) that must overlap to confirm a lag.
MIN_CHECKED = 3
#: Fraction of the overlapping static windows of each log that must agree at the lag.
MIN_MATCHED = 0.9
#: A second peak agreeing with the windows and within this ratio of the best makes it ambiguous.
MIN_PEAK_RATIO = 1.25
#: Below this correlation the lag is refused [-].
MIN_CORRELATION = 0.5


def _pearson_all(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pearson correlation of ``x[n]`` with ``y[n + l]`` over their overlap, for every shift ``l``.

    Returns the shifts, the overlap length at each and the correlation (0 where either part is
    constant). One FFT for the cross products; the overlap sums come from cumulative sums.
    """
    c = scipy.signal.correlate(y, x, mode="full", method="fft")
    shifts = scipy.signal.correlation_lags(len(y), len(x), mode="full")
    lo = np.maximum(0, -shifts)
    hi = np.minimum(len(x), len(y) - shifts)
    n = (hi - lo).astype(float)
    cx, cx2 = np.concatenate([[0.0], np.cumsum(x)]), np.concatenate([[0.0], np.cumsum(x * x)])
    cy, cy2 = np.concatenate([[0.0], np.cumsum(y)]), np.concatenate([[0.0], np.cumsum(y * y)])
    sx, sxx = cx[hi] - cx[lo], cx2[hi] - cx2[lo]
    sy, syy = cy[hi + shifts] - cy[lo + shifts], cy2[hi + shifts] - cy2[lo + shifts]
    vx, vy = n * sxx - sx * sx, n * syy - sy * sy
    ok = (vx > 1e-9 * n * n) & (vy > 1e-9 * n * n)
    r = np.zeros(len(c))
    r[ok] = (n[ok] * c[ok] - sx[ok] * sy[ok]) / np.sqrt(vx[ok] * vy[ok])
    return shifts, n, r


@dataclass(frozen=True, eq=False)
class _Motion:
    """Motion profile of one log on a uniform grid from its own first sample.

    Attributes:
        t0: Time of grid sample 0 on the log's clock [s].
        activity: Saturated speed, about 0 at rest and 1 in motion.
    """

    t0: float
    activity: np.ndarray


def _profile(t0: float, v: np.ndarray) -> _Motion:
    """Activity ``tanh(v / (ACTIVITY_SCALE v_95))`` of a speed ``v`` sampled every GRID_DT from ``t0``.

    Saturating makes the profile nearly a motion/rest indicator whose edges (motion onsets and
    stops) carry the timing, whatever the units and the lever arms: the joint and tool speeds
    of one move differ in shape, which biased the peak of their raw correlation by ~20 ms.
    """
    ref = float(np.percentile(v, 95)) if v.size else 0.0
    if not ref > 0:
        return _Motion(t0, np.zeros_like(v))
    return _Motion(t0, np.tanh(v / (ACTIVITY_SCALE * ref)))


def _encoder_motion(t: np.ndarray, q: np.ndarray) -> _Motion:
    """Joint speed |q(t + W/2) - q(t - W/2)| / W [rad/s] on the DAQ's own grid."""
    grid = np.arange(0.0, t[-1] - t[0], GRID_DT)
    qi = np.stack([np.interp(grid, t - t[0], q[:, k]) for k in range(q.shape[1])], 1)
    h = max(1, int(round(0.5 * MOTION_BASELINE_S / GRID_DT)))
    v = np.zeros(len(grid))
    if len(grid) > 2 * h:
        v[h:-h] = np.linalg.norm(qi[2 * h :] - qi[: -2 * h], axis=1) / (2 * h * GRID_DT)
    return _profile(float(t[0]), v)


def _second_differences(rel: RelativePoses) -> tuple[np.ndarray, np.ndarray]:
    """``|p[i+1] - 2 p[i] + p[i-1]|^2`` and the same of the rotation increments, per frame.

    At rest both are noise only, with mean ``6 tr(Sigma)`` for frame noise of covariance
    Sigma; the platform's acceleration barely moves them (a few mm/s^2 x 2.5e-3 s^2 per frame
    at 20 Hz), so they measure the noise during motion too.
    """
    n = len(rel.time)
    d2p, d2r = np.zeros(n), np.zeros(n)
    if n >= 4:
        step = log3(np.einsum("nji,njk->nik", rel.rotation[:-1], rel.rotation[1:]))
        d2p[1:-1] = np.sum(np.diff(rel.position, 2, axis=0) ** 2, axis=1)
        d2r[1:-1] = np.sum(np.diff(step, axis=0) ** 2, axis=1)
        d2p[0], d2p[-1], d2r[0], d2r[-1] = d2p[1], d2p[-2], d2r[1], d2r[-2]
    return d2p, d2r


@dataclass(frozen=True, eq=False)
class _TrackerMotion:
    """The tracker's own view of the motion of ``T_ref_tool``.

    Attributes:
        motion: Activity of ``(|dp| + L |dtheta|) / W`` on the tracker's own grid.
        d2p: Squared second differences of the positions, per frame [m^2].
        d2r: Squared second differences of the rotation increments, per frame [rad^2].
        windows: Static windows ``(start, end)`` on the tracker clock [s], trimmed.
    """

    motion: _Motion
    d2p: np.ndarray
    d2r: np.ndarray
    windows: tuple[tuple[float, float], ...]


def _tracker_motion(rel: RelativePoses, min_dwell: float, trim: float) -> _TrackerMotion:
    """Pose changes over ``MOTION_BASELINE_S`` between frames, and the tracker's static windows.

    The noise of ``T_ref_tool`` varies with the pose (the reference tool's orientation noise
    times the lever arm between the tools: 1 to 6 mm per frame on the testbed), so it is
    estimated locally: ``tr(Sigma)`` from the running median of the squared second
    differences over ``NOISE_WINDOW_S`` (x 1.27, the mean/median ratio of chi^2(3), / 6). A pair
    of frames ``W`` apart is static when ``|dp|^2 < STATIC_SIGMA^2 2 tr(Sigma_p)`` and the same
    for the rotation: 5 sigma even if all the noise is along one axis.
    """
    t = rel.time - rel.time[0]  # the tracker's own origin: its clock may read 1.7e9 s
    p, R = rel.position, rel.rotation
    d2p, d2r = _second_differences(rel)
    period = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    size = max(3, int(round(NOISE_WINDOW_S / period)) | 1)
    tr_p = np.maximum(1.27 / 6.0 * scipy.ndimage.median_filter(d2p, size=size, mode="nearest"), 1e-12)
    tr_r = np.maximum(1.27 / 6.0 * scipy.ndimage.median_filter(d2r, size=size, mode="nearest"), 1e-12)
    i = np.arange(len(t))
    # half a frame of slack: with periodic frames t + W falls on a frame, and rounding (a
    # 1.7e9 s clock resolves 2.4e-7 s) must not decide between it and the next one
    j = np.searchsorted(t, t + MOTION_BASELINE_S - 0.5 * period)
    ok = (j < len(t)) & (t[np.minimum(j, len(t) - 1)] - t <= 1.5 * MOTION_BASELINE_S)
    i, j = i[ok], j[ok]
    if i.size == 0:
        return _TrackerMotion(_profile(float(rel.time[0]), np.zeros(1)), d2p, d2r, ())
    dt = t[j] - t[i]
    dp2 = np.sum((p[j] - p[i]) ** 2, axis=1)
    dr2 = np.sum(log3(np.einsum("nji,njk->nik", R[i], R[j])) ** 2, axis=1)
    mid = 0.5 * (t[i] + t[j])
    grid = np.arange(0.0, t[-1], GRID_DT)
    speed = (np.sqrt(dp2) + ROTATION_LENGTH * np.sqrt(dr2)) / dt
    motion = _profile(float(rel.time[0]), np.interp(grid, mid, speed))
    lim = STATIC_SIGMA**2 * 2.0
    static = (dp2 < lim * 0.5 * (tr_p[i] + tr_p[j])) & (dr2 < lim * 0.5 * (tr_r[i] + tr_r[j]))
    # runs of static pairs whose mid-times follow each other without a gap in the frames
    gap = np.diff(mid) > 1.5 * MOTION_BASELINE_S
    first = static & ~(np.concatenate([[False], static[:-1] & ~gap]))
    last = static & ~(np.concatenate([static[1:] & ~gap, [False]]))
    windows: list[tuple[float, float]] = []
    for a, b in zip(np.flatnonzero(first), np.flatnonzero(last), strict=True):
        start, end = mid[a] + trim, mid[b] - trim
        if end - start >= min_dwell - 2 * trim:
            windows.append((float(start + rel.time[0]), float(end + rel.time[0])))
    return _TrackerMotion(motion, d2p, d2r, tuple(windows))


@dataclass(frozen=True)
class LagEstimate:
    """The clock lag ``t_trk - t_daq`` and how well the two logs agree at it.

    Attributes:
        lag: The lag [s].
        given: True when the user gave it, False when it was estimated.
        correlation: Pearson correlation of the joint and tool motion profiles over the
            overlap of the logs at ``lag`` [-].
        second_correlation: The same at the second-best distinct peak of the correlation [-].
        second_lag: Lag of that peak [s].
        overlap_s: Time both logs cover at ``lag`` [s].
        overlap_fraction: ``overlap_s`` over the duration of the shorter log [-].
        encoder_windows: ``(matched, checked)``: encoder static windows inside the tracker log
            whose tracker frames are static too.
        tracker_windows: ``(matched, checked)``: tracker static windows inside the encoder log
            in which the joint readings stay constant.
        notes: Warnings about the lag (also issued as ``UserWarning``).
    """

    lag: float
    given: bool
    correlation: float = float("nan")
    second_correlation: float = float("nan")
    second_lag: float = float("nan")
    overlap_s: float = float("nan")
    overlap_fraction: float = float("nan")
    encoder_windows: tuple[int, int] = (0, 0)
    tracker_windows: tuple[int, int] = (0, 0)
    notes: tuple[str, ...] = ()

    @property
    def peak_ratio(self) -> float:
        """``correlation / second_correlation`` (inf without a positive second peak) [-]."""
        if not np.isfinite(self.second_correlation) or self.second_correlation <= 0:
            return float("inf")
        return self.correlation / self.second_correlation

    def describe(self) -> str:
        """One line: the lag, given or estimated, and the agreement figures."""
        how = "given" if self.given else "estimated"
        parts = []
        if np.isfinite(self.correlation):
            parts.append(f"correlation {self.correlation:.3f}")
        if not self.given and np.isfinite(self.second_lag):
            parts.append(
                f"next peak {self.second_correlation:.3f} at {self.second_lag:+.3f} s (ratio {self.peak_ratio:.2f})"
            )
        if np.isfinite(self.overlap_s):
            parts.append(f"overlap {self.overlap_s:.1f} s = {100 * self.overlap_fraction:.0f} % of the shorter log")
        (ma, ca), (mb, cb) = self.encoder_windows, self.tracker_windows
        parts.append(f"static windows matched: encoder {ma}/{ca}, tracker {mb}/{cb}")
        return f"lag (tracker - DAQ clock) {self.lag:+.4f} s ({how}; {'; '.join(parts)})"


@dataclass(frozen=True)
class _Check:
    """Agreement of the two logs' static windows at one lag."""

    lag: float
    correlation: float
    encoder: tuple[int, int]
    tracker: tuple[int, int]
    bad: tuple[str, ...]

    @property
    def agrees(self) -> bool:
        """At least MIN_MATCHED of the overlapping windows of each log agree."""
        (ma, ca), (mb, cb) = self.encoder, self.tracker
        return ma >= MIN_MATCHED * ca and mb >= MIN_MATCHED * cb

    @property
    def confirmed(self) -> bool:
        """It agrees on at least MIN_CHECKED windows."""
        return self.agrees and self.encoder[1] + self.tracker[1] >= MIN_CHECKED

    @property
    def score(self) -> int:
        """Static windows of both logs that agree at this lag."""
        return self.encoder[0] + self.tracker[0]

    def matched(self) -> str:
        """``a/b encoder and c/d tracker windows``."""
        return f"{self.encoder[0]}/{self.encoder[1]} encoder and {self.tracker[0]}/{self.tracker[1]} tracker windows"

    def rivals(self, other: _Check) -> bool:
        """Whether ``other`` (also confirmed) makes this lag ambiguous.

        It does when it explains nearly as many windows (all but one) with a correlation within
        MIN_PEAK_RATIO, or when it correlates better while explaining fewer: evidence that
        points two ways.
        """
        close = other.score >= self.score - 1 and other.correlation * MIN_PEAK_RATIO >= self.correlation
        return close or other.correlation > self.correlation


def _check_lag(
    lag: float,
    correlation: float,
    t_enc: np.ndarray,
    counts: np.ndarray,
    enc_windows: list[tuple[float, float]],
    rel: RelativePoses,
    trk: _TrackerMotion,
    s: PrepareSettings,
) -> _Check:
    """Whether the static windows of both logs agree at ``lag``.

    Every encoder static window that the tracker log covers must map onto tracker frames
    that are static (position and rotation drift between the first and last thirds within
    5 sigma of the window's frame noise, or below ``max_drift_m`` and ``max_drift_m / L``); every
    tracker static window that the encoder log covers must map onto constant joint readings
    (at most one count of jitter). A wrong lag that pairs the dwells of one log with another
    pose's dwell, or with motion, fails one of the two.
    """
    t_daq = rel.time - lag
    bad: list[str] = []
    ma = ca = 0
    for start, end in enc_windows:
        a, b = np.searchsorted(t_daq, [start, end + 1e-9])
        if b - a < s.min_frames:
            continue  # outside the tracker log, or occluded: nothing to check
        ca += 1
        third = max(1, (b - a) // 3)
        p, R = rel.position[a:b], rel.rotation[a:b]
        w = log3(np.einsum("ji,njk->nik", R[0], R))
        dp = float(np.linalg.norm(p[-third:].mean(axis=0) - p[:third].mean(axis=0)))
        dr = float(np.linalg.norm(w[-third:].mean(axis=0) - w[:third].mean(axis=0)))
        # the window's own noise, sqrt(tr Sigma), from second differences (blind to a drift)
        k = STATIC_SIGMA * np.sqrt(2.0 / third)
        sig_p = float(np.sqrt(np.mean(trk.d2p[a:b]) / 6.0))
        sig_r = float(np.sqrt(np.mean(trk.d2r[a:b]) / 6.0))
        if dp <= max(s.max_drift_m, k * sig_p) and dr <= max(s.max_drift_m / ROTATION_LENGTH, k * sig_r):
            ma += 1
        else:
            bad.append(f"the tracker saw motion in encoder window {start:.2f}-{end:.2f} s")
    mb = cb = 0
    for start, end in trk.windows:
        start, end = start + TRACKER_MARGIN_S, end - TRACKER_MARGIN_S
        a, b = np.searchsorted(t_enc, [start - lag, end - lag + 1e-9])
        if start - lag < t_enc[0] or end - lag > t_enc[-1] or b - a < 2:
            continue
        cb += 1
        c = counts[a:b]
        if np.all(c.max(axis=0) - c.min(axis=0) <= 1):
            mb += 1
        else:
            bad.append(f"the joints moved in tracker window {start - lag:.2f}-{end - lag:.2f} s (DAQ clock)")
    return _Check(lag, correlation, (ma, ca), (mb, cb), tuple(bad))


@dataclass(frozen=True, eq=False)
class _Search:
    """Both logs' motion, their correlation at every grid shift, and the encoder's static windows."""

    t_enc: np.ndarray
    counts: np.ndarray
    rel: RelativePoses
    settings: PrepareSettings
    trk: _TrackerMotion
    enc_windows: list[tuple[float, float]]
    offsets: np.ndarray  # lag of each grid shift [s]
    overlap: np.ndarray  # overlap at each shift [samples]
    shorter: int  # samples of the shorter log
    r: np.ndarray  # correlation of the activity profiles

    def index(self, lag: float) -> int:
        """Grid shift nearest ``lag``."""
        return int(np.clip(round((lag - self.offsets[0]) / GRID_DT), 0, len(self.offsets) - 1))

    def check(self, lag: float) -> _Check:
        """Agreement of the static windows at ``lag``."""
        k = self.index(lag)
        corr = float(self.r[k]) if self.overlap[k] > 0 else float("nan")
        return _check_lag(lag, corr, self.t_enc, self.counts, self.enc_windows, self.rel, self.trk, self.settings)

    def estimate(self, lag: float, given: bool, check: _Check, second: _Check | None, notes: list[str]) -> LagEstimate:
        """The report of ``lag``."""
        k = self.index(lag)
        return LagEstimate(
            lag,
            given,
            check.correlation,
            second.correlation if second else float("nan"),
            second.lag if second else float("nan"),
            float(self.overlap[k] * GRID_DT),
            float(self.overlap[k] / self.shorter),
            check.encoder,
            check.tracker,
            tuple(notes),
        )


def _search(
    t_enc: np.ndarray,
    q: np.ndarray,
    counts: np.ndarray,
    rel: RelativePoses,
    s: PrepareSettings,
    what: str,
    need_motion: bool = True,
) -> _Search:
    """Motion profiles of both logs and their correlation at every shift."""
    enc = _encoder_motion(t_enc, q)
    trk = _tracker_motion(rel, s.min_dwell_s, s.trim_s)
    for name, m in (("joints", enc), ("tool", trk.motion)):
        if need_motion and not np.any(m.activity > 0.5):
            raise DataError(f"{what}: the {name} never move, so the motion cannot align the clocks")
    shifts, n, r = _pearson_all(enc.activity, trk.motion.activity)
    offsets = (trk.motion.t0 - enc.t0) + shifts * GRID_DT
    shorter = min(len(enc.activity), len(trk.motion.activity))
    windows = static_windows(t_enc, q, s.static_speed_rad_s, s.min_dwell_s, s.trim_s)
    return _Search(t_enc, counts, rel, s, trk, windows, offsets, n, shorter, r)


def _peaks(r: np.ndarray, admissible: np.ndarray) -> list[int]:
    """Distinct local maxima of ``r`` where admissible, best first, at most N_CANDIDATES."""
    rr = np.where(admissible, r, -np.inf)
    left = np.concatenate([[-np.inf], rr[:-1]])
    right = np.concatenate([rr[1:], [-np.inf]])
    peak = np.flatnonzero(admissible & (rr >= left) & (rr >= right))
    peak = peak[np.argsort(-rr[peak], kind="stable")]
    sep = int(round(PEAK_SEPARATION_S / GRID_DT))
    chosen: list[int] = []
    for k in peak:
        if all(abs(int(k) - c) >= sep for c in chosen):
            chosen.append(int(k))
            if len(chosen) == N_CANDIDATES:
                break
    return chosen


def _refine(search: _Search, k: int) -> float:
    """Lag of peak ``k``, refined by a parabola through it and its neighbours."""
    r, frac = search.r, 0.0
    if 0 < k < len(r) - 1:
        a, b, d = r[k - 1], r[k], r[k + 1]
        den = a - 2 * b + d
        frac = float(np.clip(0.5 * (a - d) / den, -0.5, 0.5)) if den < 0 else 0.0
    return float(search.offsets[k] + frac * GRID_DT)


def _warn(notes: list[str], src_enc: str, src_trk: str) -> None:
    """One warning on the ``pincal`` logger with the first notes."""
    if notes:
        more = f" (and {len(notes) - 3} more)" if len(notes) > 3 else ""
        log.warning("%s, %s: %s%s", src_enc, src_trk, "; ".join(notes[:3]), more)


def _tighten(search: _Search, lag: float) -> float:
    """``lag`` moved to the middle of the lags at which the joints stay still in every tracker window.

    The correlation of a short log (a few moves) can be off by a tenth of a second. Tracker
    static windows (trimmed by ``trim_s``, no extra margin) map onto constant joint readings
    for lags within about ``trim_s`` minus the tracker's detection delay of the true one, on
    both sides alike: when ``lag`` lies outside that interval it moves to its middle.
    """
    t_enc, counts = search.t_enc, search.counts
    windows = []
    for start, end in search.trk.windows:
        if start - lag - TIGHTEN_S >= t_enc[0] and end - lag + TIGHTEN_S <= t_enc[-1]:
            windows.append((start, end))
    if not windows:
        return lag
    grid = lag + np.arange(-TIGHTEN_S, TIGHTEN_S + 0.5 * GRID_DT, GRID_DT)
    ok = np.ones(len(grid), dtype=bool)
    for start, end in windows:
        for i, g in enumerate(grid):
            if ok[i]:
                a, b = np.searchsorted(t_enc, [start - g, end - g + 1e-9])
                c = counts[a:b]
                ok[i] = b - a < 2 or bool(np.all(c.max(axis=0) - c.min(axis=0) <= 1))
    mid = len(grid) // 2
    if ok[mid] or not ok.any():
        return lag
    good = np.flatnonzero(ok)
    k = good[np.argmin(np.abs(good - mid))]  # the passing run nearest the estimate
    lo, hi = k, k
    while lo > 0 and ok[lo - 1]:
        lo -= 1
    while hi < len(ok) - 1 and ok[hi + 1]:
        hi += 1
    return float(0.5 * (grid[lo] + grid[hi]))


def estimate_lag(
    t_enc: np.ndarray,
    q: np.ndarray,
    counts: np.ndarray,
    rel: RelativePoses,
    settings: PrepareSettings,
    sources: tuple[str, str] = ("", ""),
    lag: float | None = None,
) -> LagEstimate:
    """Lag ``t_trk - t_daq`` [s] from the motion both logs record, checked on the static windows.

    Each log is put on a 10 ms grid from its own first sample (a tracker clock reading 1.7e9 s
    is never gridded as such); grid shift ``l`` stands for the lag ``(t0_trk - t0_daq) + l dt``.
    The Pearson correlation of the saturated joint and tool speed profiles over their overlap
    is computed for every shift at once (one FFT), over every lag at which the overlap is at
    least ``MIN_OVERLAP_FRACTION`` of the shorter log (and ``|lag| <= settings.max_lag_s``).
    Its ``N_CANDIDATES`` best distinct peaks are refined (a parabola through the best 10 ms
    shift, then :func:`_tighten`) and checked against the static windows of both logs
    (:func:`_check_lag`). Dwell/move sequences that repeat give several similar peaks: the
    window check, not the correlation, tells them apart. The lag is the peak that agrees with
    the windows and explains the most of them (a wrong one overlaps less, or fails some), then
    the best correlation. It is refused as ambiguous when another agreeing peak explains all
    but one as many windows with a correlation within ``MIN_PEAK_RATIO``, or correlates better
    (a short log with a few dwells can fit several places of a long one).

    Args:
        t_enc: DAQ time of the encoder samples [s].
        q: Joint angles [rad], shape ``(n, nj)``.
        counts: Raw counts, shape ``(n, nj)`` (the window check allows one count of jitter).
        rel: Relative tool poses on the tracker clock.
        settings: Static-window settings and the optional bound ``max_lag_s``.
        sources: Encoder and tracker file names, for messages.
        lag: A known lag: not searched, only checked and reported (``given``).

    Raises:
        DataError: Logs that cannot overlap within ``max_lag_s``; no motion in a log; no peak
            consistent with the static windows; a second consistent peak nearly as good
            (ambiguous); too few static windows in the overlap to confirm the lag; a
            correlation below ``MIN_CORRELATION``. The message names both files and the figures.
    """
    src_enc, src_trk = sources
    what = f"could not synchronise {src_enc} with {src_trk}"
    if lag is not None:
        _check_given_lag(t_enc, rel, lag, sources)
        search = _search(t_enc, q, counts, rel, settings, what, need_motion=False)
        check = search.check(lag)
        notes = [f"given lag {lag:+.3f} s: {b}" for b in check.bad]
        _warn(notes, src_enc, src_trk)
        return search.estimate(lag, True, check, None, notes)
    search, admissible = _admissible(t_enc, q, counts, rel, settings, sources, what)
    checks = []
    for k in _peaks(search.r, admissible):
        c = search.check(_tighten(search, _refine(search, k)))
        checks.append(_Check(c.lag, float(search.r[k]), c.encoder, c.tracker, c.bad))
    best = _choose(checks, what)
    top = checks[0]
    notes = []
    if best is not top:
        notes.append(
            f"the highest correlation peak ({top.correlation:.2f} at lag {top.lag:+.3f} s) contradicts the "
            f"static windows ({top.matched()}); lag {best.lag:+.3f} s agrees with them"
        )
    notes += [f"lag {best.lag:+.3f} s: {b}" for b in best.bad]
    _warn(notes, src_enc, src_trk)
    others = [c for c in checks if c is not best]
    second = max(others, key=lambda c: c.correlation) if others else None
    return search.estimate(best.lag, False, best, second, notes)


def _check_given_lag(t_enc: np.ndarray, rel: RelativePoses, lag: float, sources: tuple[str, str]) -> None:
    """Refuse a known lag (``--lag``) that leaves the logs overlapping over less than half the shorter one.

    Said as what it is (the lag moves one log away from the other) rather than as its
    consequence (no static window with tracker frames).
    """
    src_enc, src_trk = sources
    te0, te1 = float(t_enc[0]), float(t_enc[-1])
    tt0, tt1 = float(rel.time[0]) - lag, float(rel.time[-1]) - lag  # on the DAQ clock
    overlap = max(0.0, min(te1, tt1) - max(te0, tt0))
    shorter = min(te1 - te0, tt1 - tt0)
    if overlap >= MIN_OVERLAP_FRACTION * shorter:
        return
    start = float(rel.time[0]) - te0
    raise DataError(
        f"--lag {lag:g} s puts the tracker log ({src_trk}: {tt0:.1f} to {tt1:.1f} s on the DAQ clock) "
        f"{'outside' if overlap == 0 else 'mostly outside'} the encoder log ({src_enc}: {te0:.1f} to {te1:.1f} s): "
        f"they overlap {overlap:.1f} s, less than half the shorter log; the lag is t_tracker - t_daq (the logs "
        f"start {start:+.1f} s apart): leave --lag out to estimate it"
    )


def _admissible(
    t_enc: np.ndarray,
    q: np.ndarray,
    counts: np.ndarray,
    rel: RelativePoses,
    settings: PrepareSettings,
    sources: tuple[str, str],
    what: str,
) -> tuple[_Search, np.ndarray]:
    """The correlation search and the lags it may choose (overlap, the optional bound)."""
    src_enc, src_trk = sources
    te0, te1 = float(t_enc[0]), float(t_enc[-1])
    tt0, tt1 = float(rel.time[0]), float(rel.time[-1])
    max_lag = math.inf if settings.max_lag_s is None else float(settings.max_lag_s)
    if tt0 - max_lag > te1 or tt1 + max_lag < te0:
        raise DataError(
            f"the encoder log ({src_enc}: {te0:.3f}-{te1:.3f} s) and the tracker log "
            f"({src_trk}: {tt0:.3f}-{tt1:.3f} s) do not overlap in time, even allowing a "
            f"clock lag of +-{max_lag} s"
        )
    search = _search(t_enc, q, counts, rel, settings, what)
    admissible = (search.overlap >= MIN_OVERLAP_FRACTION * search.shorter) & (np.abs(search.offsets) <= max_lag)
    if not admissible.any():
        raise DataError(f"{what}: at no lag within +-{max_lag} s do the logs overlap over half the shorter one")
    return search, admissible


def _choose(checks: list[_Check], what: str) -> _Check:
    """The checked peak that is the lag, or a DataError saying why none can be trusted."""
    good = [c for c in checks if c.confirmed]
    top = checks[0]
    if not good and top.agrees:
        raise DataError(
            f"{what}: only {top.encoder[1]} encoder and {top.tracker[1]} tracker static windows overlap at the "
            f"best lag {top.lag:+.3f} s (correlation {top.correlation:.2f}), fewer than the {MIN_CHECKED} needed "
            "to confirm it (give --lag if it is known)"
        )
    if not good:
        raise DataError(
            f"{what}: no clock lag makes the static windows of both logs agree; the best correlation "
            f"{top.correlation:.2f} at lag {top.lag:+.3f} s matches {top.matched()}"
            + (f" ({top.bad[0]})" if top.bad else "")
            + "; do the logs record the same motion? (give --lag if it is known)"
        )
    # the lag that explains the most windows (a wrong one overlaps less, or fails some), then
    # the best correlation
    best = max(good, key=lambda c: (c.score, c.correlation))
    rivals = [c for c in good if c is not best and best.rivals(c)]
    if rivals:
        raise DataError(
            f"{what}: ambiguous clock lag: {best.lag:+.3f} s (correlation {best.correlation:.2f}) and "
            f"{rivals[0].lag:+.3f} s (correlation {rivals[0].correlation:.2f}) both match the static windows "
            f"({best.matched()}; {rivals[0].matched()}); the logs are too short or too regular to tell "
            "(give --lag if it is known)"
        )
    if best.correlation < MIN_CORRELATION:
        raise DataError(
            f"{what}: weak correlation of joint and tool motion {best.correlation:.2f} (< {MIN_CORRELATION}) "
            f"at lag {best.lag:+.3f} s; do the logs record the same motion?"
        )
    return best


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
