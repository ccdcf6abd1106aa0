"""The virtual testbed: a seeded simulation of the paper's experiment, down to the raw logs.

A true robot (the nominal linkage moved to Table 4's "Updated" values; its joint zero offsets
dtheta1..5 are the incremental encoders' zero errors) follows a point-to-point path through
static poses drawn uniformly in the workspace (60 for identification, 49 for verification,
and the 7 poses of Table 2 for the base frame). The DAQ logs the four encoders at
``daq_rate`` with quantisation; the tracker, on a tripod whose pose differs from run to run and
on a clock shifted by a lag, measures the three markers of each tool with 0.35 mm RMS noise
(3-D) at ``tracker_rate``, reports each tool's registered pose and fit error, and drops a
fraction of the tool blocks. Output folder::

    config.toml        encoders and tools used (what `pincal prepare` needs)
    truth.json         true parameters, lags, tripod poses, static targets, noise levels
    identification/    encoders.csv, tracker.csv, config.toml
    verification/      encoders.csv, tracker.csv, config.toml
    base/              encoders.csv, tracker.csv, config.toml   (the 7 poses of Table 2)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from pincal.exceptions import ParameterError
from pincal.geometry.rigid import matrix_to_quat
from pincal.io.budget import Estimate, announce
from pincal.io.progress import track
from pincal.io.text import json_text
from pincal.io.transaction import write_file
from pincal.measurement.config import MeasurementConfig, config_to_toml, load_config
from pincal.measurement.encoders import EncoderLog, write_encoder_csv
from pincal.measurement.tracker import ToolTrack, write_tracker_csv
from pincal.model.calibration_model import CalibrationModel
from pincal.model.paper_data import PAPER_UPDATED, TABLE2
from pincal.model.parameters import ParameterSet
from pincal.model.presets import paper_preset
from pincal.model.robot import load_linkage

RUNS = ("identification", "verification", "base")


@dataclass(frozen=True)
class TestbedSettings:
    """Settings of the simulated experiment.

    Attributes:
        daq_rate: Encoder sampling rate [Hz].
        tracker_rate: Tracker frame rate [Hz].
        marker_noise: RMS 3-D marker position error [m] (Polaris: 0.35 mm).
        missing_rate: Probability that a tool block is missing in a frame.
        dwell: Dwell at each static pose [s] (plus up to 0.5 s at random).
        max_speed: Joint speed of the point-to-point moves [rad/s].
        lag_range: Tracker clock lag range [s].
        margin: Fraction of each joint range left out when drawing poses.
        clock_offset: Added to the tracker clock on top of the lag [s] (an NDI epoch clock
            reads ~1.7e9 s); the recorded ``lag_s`` includes it.
        tracker_late: The tracker starts this long after the DAQ [s].
        tracker_early: The tracker stops this long before the DAQ [s].
    """

    daq_rate: float = 100.0
    tracker_rate: float = 20.0
    marker_noise: float = 0.35e-3
    missing_rate: float = 0.02
    dwell: float = 2.5
    max_speed: float = 0.6
    lag_range: tuple[float, float] = (0.2, 2.0)
    margin: float = 0.1
    clock_offset: float = 0.0
    tracker_late: float = 0.05
    tracker_early: float = 0.05


def _random_tripod(rng: np.random.Generator) -> pin.SE3:
    """``T_trk_ref``: the reference tool about 1.5 m in front of the tracker, any orientation."""
    R = pin.exp3(rng.normal(size=3))
    return pin.SE3(R, np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(-1.8, -1.3)]))


def _path(targets: np.ndarray, rng: np.random.Generator, s: TestbedSettings):
    """Piecewise trajectory: dwell, cosine move, dwell, ... Returns (knots, function q(t), windows)."""
    segments = []  # (t0, t1, q_from, q_to) ; q_from == q_to for dwells
    t = 0.0
    statics = []
    for k, q in enumerate(targets):
        if k > 0:
            dq = np.max(np.abs(q - targets[k - 1]))
            T = max(1.0, 1.5 * dq / s.max_speed)
            segments.append((t, t + T, targets[k - 1], q))
            t += T
        d = s.dwell + rng.uniform(0, 0.5)
        segments.append((t, t + d, q, q))
        statics.append((t, t + d))
        t += d
    starts = np.array([seg[0] for seg in segments])

    def q_of(times: np.ndarray) -> np.ndarray:
        idx = np.clip(np.searchsorted(starts, times, side="right") - 1, 0, len(segments) - 1)
        out = np.empty((len(times), targets.shape[1]))
        for i, (tt, j) in enumerate(zip(times, idx, strict=True)):
            t0, t1, a, b = segments[j]
            u = np.clip((tt - t0) / (t1 - t0), 0.0, 1.0)
            out[i] = a + (b - a) * 0.5 * (1 - math.cos(math.pi * u))
        return out

    return t, q_of, statics


def _track(
    name: str,
    markers_tool: np.ndarray,
    T_trk_tool: list[pin.SE3],
    times: np.ndarray,
    rng: np.random.Generator,
    s: TestbedSettings,
    tool,
) -> ToolTrack:
    n, k = len(times), markers_tool.shape[0]
    sigma = s.marker_noise / math.sqrt(3.0)
    markers = np.empty((n, k, 3))
    quat = np.full((n, 4), np.nan)
    pos = np.full((n, 3), np.nan)
    err = np.full(n, np.nan)
    valid = rng.uniform(size=n) >= s.missing_rate
    for i, T in enumerate(T_trk_tool):
        markers[i] = markers_tool @ T.rotation.T + T.translation + rng.normal(scale=sigma, size=(k, 3))
        if valid[i]:
            M, rms = tool.pose_from_markers(markers[i])
            quat[i] = matrix_to_quat(M.rotation[None])[0]
            pos[i] = M.translation
            err[i] = rms
    markers[~valid] = np.nan
    return ToolTrack(name, np.arange(n), times, valid, quat, pos, err, markers)


def simulate_run(
    model: CalibrationModel,
    truth: np.ndarray,
    targets: np.ndarray,
    config: MeasurementConfig,
    rng: np.random.Generator,
    s: TestbedSettings,
    folder: Path,
) -> dict:
    """Simulate one run into ``folder``; returns its truth record."""
    robot = model.robot
    duration, q_of, statics = _path(targets, rng, s)
    lag = float(rng.uniform(*s.lag_range))
    tripod = _random_tripod(rng)
    T_base_ref = model.base_pose(truth)
    # DAQ: encoders, quantised
    t_daq = np.arange(0.0, duration, 1.0 / s.daq_rate)
    q_daq = q_of(t_daq)
    counts = np.stack([config.encoders[j].to_counts(q_daq[:, k]) for k, j in enumerate(robot.joint_names)], 1)
    write_encoder_csv(folder / "encoders.csv", EncoderLog(robot.joint_names, t_daq, counts))
    # Tracker: its clock reads t_daq + lag; it starts a little after the DAQ and stops before
    t_rel = np.arange(s.tracker_late, duration - s.tracker_early, 1.0 / s.tracker_rate) + rng.uniform(0, 0.01)
    q_trk = q_of(t_rel)
    lag += s.clock_offset
    t_trk = t_rel + lag
    model_true = model.apply(truth)
    data = model_true.createData()
    fid = model_true.getFrameId(robot.frame)
    T_trk_ee, T_trk_ref = [], []
    for q in track(robot.expand_many(q_trk), f"simulate {folder.name}: tracker frames", unit="frame"):
        pin.framesForwardKinematics(model_true, data, q)
        T_trk_ee.append(tripod * T_base_ref.inverse() * data.oMf[fid])
        T_trk_ref.append(tripod)
    plat, ref = config.tool("platform"), config.tool("reference")
    tracks = [
        _track("platform", plat.markers, T_trk_ee, t_trk, rng, s, plat),
        _track("reference", ref.markers, T_trk_ref, t_trk, rng, s, ref),
    ]
    write_tracker_csv(folder / "tracker.csv", tracks)
    # Truth at the static targets
    ev_R, ev_p = model.predict(truth, targets)
    return {
        "lag_s": lag,
        "duration_s": duration,
        "tripod_T_trk_ref": tripod.homogeneous.tolist(),
        "static_windows_s": statics,
        "targets_q": targets.tolist(),
        "targets_T_ref_ee": [
            {"p": p.tolist(), "q_xyzw": matrix_to_quat(R[None])[0].tolist()} for R, p in zip(ev_R, ev_p, strict=True)
        ],
    }


def _zero_errors(ps: ParameterSet, truth: np.ndarray, joints: tuple[str, ...]) -> dict[str, float]:
    """Each encoder's zero error [rad]: the true value of its joint's zero offset parameter."""
    out = {}
    for j in joints:
        p = ps.joint_offset(j)
        if p is None:
            raise ParameterError(f"the parameter set has no zero offset for joint {j}")
        out[j] = float(truth[ps.index(p.name)])
    return out


#: Measured cost of the raw-log testbed per static pose (2-core machine, default settings;
#: docs/benchmarks.md, section 11): 1,000 poses took 57 s, 0.23 GB of memory and 66 MB of logs.
SECONDS_PER_POSE = 0.057
BYTES_PER_POSE = 230e3
DISK_PER_POSE = 66e3


def raw_log_cost(n_poses: int, n_verify: int) -> Estimate:
    """What :func:`simulate` will take for ``n_poses + n_verify`` poses (and the 7 base poses)."""
    n = n_poses + n_verify + len(TABLE2)
    return Estimate(SECONDS_PER_POSE * n, BYTES_PER_POSE * n, DISK_PER_POSE * n)


def simulate(
    out: Path,
    seed: int = 0,
    n_poses: int = 60,
    n_verify: int = 49,
    settings: TestbedSettings | None = None,
    truth_values: dict | None = None,
) -> dict:
    """Write the raw logs of the whole experiment under ``out``; returns the truth record.

    Raises:
        UsageError: Sizes whose memory or disk this machine lacks (:func:`raw_log_cost`, said
            before the work when it is long).
    """
    s = settings or TestbedSettings()
    what = f"simulating {n_poses:,} + {n_verify:,} + {len(TABLE2)} poses"
    announce(what, raw_log_cost(n_poses, n_verify), "--poses, --verify", out)
    rng = np.random.default_rng(seed)
    robot = load_linkage()
    model = CalibrationModel(robot, paper_preset(robot))
    ps = model.parameters
    truth = ps.values(truth_values if truth_values is not None else PAPER_UPDATED)
    config = load_config()
    if config.marker_rms != s.marker_noise:  # the logs' config states the noise they were made with
        config = replace(config, marker_rms=s.marker_noise, noise_source="the virtual testbed's marker noise")
    out.mkdir(exist_ok=True)  # an output folder: created when its parent exists
    write_file(out / "config.toml", config_to_toml(config))
    lo = np.array(robot.model.lowerPositionLimit)
    hi = np.array(robot.model.upperPositionLimit)
    span = hi - lo
    targets = {
        "identification": rng.uniform(lo + s.margin * span, hi - s.margin * span, size=(n_poses, robot.nq)),
        "verification": rng.uniform(lo + s.margin * span, hi - s.margin * span, size=(n_verify, robot.nq)),
        "base": np.array([q for q, _, _ in TABLE2]),
    }
    record: dict[str, Any] = {
        "seed": seed,
        "robot": "linkage",
        "parameters": {n: float(v) for n, v in zip(ps.names, truth, strict=True)},
        "encoder_zero_errors_rad": _zero_errors(ps, truth, robot.joint_names),
        "marker_noise_m": s.marker_noise,
        "missing_rate": s.missing_rate,
        "daq_rate_hz": s.daq_rate,
        "tracker_rate_hz": s.tracker_rate,
        "runs": {},
    }
    for run in RUNS:
        folder = out / run
        folder.mkdir(exist_ok=True)
        write_file(folder / "config.toml", config_to_toml(config))  # each run is self-contained
        record["runs"][run] = simulate_run(model, truth, targets[run], config, rng, s, folder)
    write_file(out / "truth.json", json_text(record))
    return record
