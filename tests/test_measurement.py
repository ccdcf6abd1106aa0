"""Measurement pipeline: joint-level calibration, tools, tracker files, sync, base frame, testbed."""

from __future__ import annotations

import json
import math

import numpy as np
import pinocchio as pin
import pytest
from conftest import assert_close

from pincal.calibration_model import CalibrationModel
from pincal.cli import main
from pincal.exceptions import DataError
from pincal.lie import matrix_to_quat, se3_mean
from pincal.measurement.base_frame import eq13_rpy, estimate_base_frame
from pincal.measurement.config import EncoderConfig, load_config
from pincal.measurement.encoders import EncoderLog, read_encoder_csv, write_encoder_csv
from pincal.measurement.registration import kabsch
from pincal.measurement.sync import prepare
from pincal.measurement.tools import PLATFORM_TOOL, REFERENCE_TOOL, MarkerTool
from pincal.measurement.tracker import (
    ToolTrack,
    read_tracker_csv,
    recompute_from_markers,
    relative_poses,
    write_tracker_csv,
)
from pincal.paper_data import TABLE2
from pincal.presets import paper_preset, rpy_to_base
from pincal.synthetic import simulate_pose_set
from pincal.testbed import simulate

# -- joint-level calibration -----------------------------------------------------------------


def test_paper_encoder_figures():
    """Resolutions of section 2: 268,000 ppr (j1, j2), 6,400 and 797.6 counts/rev (j4, j5)."""
    cfg = load_config()
    assert cfg.encoders["j1"].pulses_per_rev == pytest.approx(268_000)
    assert cfg.encoders["j2"].pulses_per_rev == pytest.approx(268_000)
    assert cfg.encoders["j4"].counts_per_rev == pytest.approx(6400)
    assert cfg.encoders["j5"].counts_per_rev == pytest.approx(797.6)


def test_eqs_8_to_11():
    """Counts to radians follow eqs. (8)-(11) with the corrections (4 x 500 x 134 x 4; 1.6:1)."""
    cfg = load_config()
    eta = 12345
    assert cfg.encoders["j1"].to_radians(eta) == pytest.approx(2 * math.pi / (4 * 500 * 134 * 4) * eta)
    assert cfg.encoders["j2"].to_radians(eta) == pytest.approx(-2 * math.pi / (4 * 500 * 134 * 4) * eta)
    assert cfg.encoders["j4"].to_radians(eta) == pytest.approx(2 * math.pi / (4 * 1000 * 1.6) * eta)
    assert cfg.encoders["j5"].to_radians(eta) == pytest.approx(-2 * math.pi / (4 * 200 * 0.997) * eta)


def test_counts_round_trip():
    """Angles survive counts to within half a count."""
    e = EncoderConfig("j5", 200, 4, 1.0, 0.997, -1, 17)
    angles = np.linspace(-1.7, 1.7, 101)
    back = e.to_radians(e.to_counts(angles))
    assert np.all(np.abs(back - angles) <= 0.5 * 2 * math.pi / e.counts_per_rev + 1e-12)


def test_config_errors(tmp_path):
    """Bad configurations name the joint and the key."""
    p = tmp_path / "c.toml"
    p.write_text("[encoders.j1]\nquadrature = 4\n[tools.t]\nmarkers = { A = [0, 0, 0] }\n")
    with pytest.raises(DataError, match="encoders.j1: 'lines' is required"):
        load_config(p)
    p.write_text("[encoders.j1]\nlines = 500\nsign = 2\n[tools.t]\nmarkers = { A = [0, 0, 0] }\n")
    with pytest.raises(DataError, match="encoder j1: sign must be 1 or -1"):
        load_config(p)
    with pytest.raises(DataError, match="configuration file not found"):
        load_config(tmp_path / "none.toml")


# -- tools and registration ------------------------------------------------------------------


def test_paper_tools_follow_ndi_rules():
    """Both of the paper's tools satisfy the NDI design rules."""
    assert PLATFORM_TOOL.violations() == []
    assert REFERENCE_TOOL.violations() == []


def test_ndi_rule_messages():
    """A broken rule names the markers and the rule."""
    close = MarkerTool("t", ("A", "B", "C"), np.array([[0, 0, 0], [0.03, 0, 0], [0, 0.2, 0]]))
    with pytest.raises(DataError, match="markers A-B are 30.0 mm apart; every pair must be at least 50 mm"):
        close.validate()
    iso = MarkerTool("t", ("A", "B", "C"), np.array([[0, 0, 0], [0.1, 0, 0], [0.05, 0.0866, 0]]))
    assert any("differ by" in v and "at least 5 mm" in v for v in iso.violations())
    two = MarkerTool("t", ("A", "B"), np.array([[0, 0, 0], [0.1, 0, 0]]))
    assert "at least 3" in two.violations()[0]


def test_kabsch_exact_and_reflection_guard():
    """Registration recovers a pose exactly and never returns a reflection."""
    rng = np.random.default_rng(0)
    T = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(size=3))
    a = PLATFORM_TOOL.markers
    M, rms = kabsch(a, a @ T.rotation.T + T.translation)
    assert M.isApprox(T, 1e-12) and rms < 1e-12
    # mirrored observations: the best proper rotation, det = +1
    b = a.copy()
    b[:, 2] *= -1
    b = np.vstack([b, [0.01, 0.02, 0.03]])
    M, _ = kabsch(np.vstack([a, [0.01, 0.02, -0.03]]), b)
    assert np.linalg.det(M.rotation) == pytest.approx(1.0)
    with pytest.raises(DataError, match="collinear"):
        kabsch(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]]), np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]]))


def test_se3_mean_is_not_euler_average():
    """The SE(3) mean of poses straddling yaw = +-pi is near yaw pi (Euler averaging gives 0)."""
    Rs = np.array([pin.rpy.rpyToMatrix(0, 0, math.pi - 0.1), pin.rpy.rpyToMatrix(0, 0, -math.pi + 0.1)])
    T = se3_mean(Rs, np.zeros((2, 3)))
    assert abs(abs(pin.rpy.matrixToRpy(T.rotation)[2]) - math.pi) < 1e-9


# -- tracker files ---------------------------------------------------------------------------


def _tracks(n=30, seed=0, tripod=None):
    rng = np.random.default_rng(seed)
    tripod = tripod or pin.SE3(pin.exp3(rng.normal(size=3)), np.array([0.1, 0.2, -1.5]))
    t = 100.0 + np.arange(n) / 20.0
    out = []
    for tool, T_ref_tool in (
        (PLATFORM_TOOL, pin.SE3(pin.exp3(np.array([0.1, 0.2, 0.3])), np.array([0.9, 0.1, 0.2]))),
        (REFERENCE_TOOL, pin.SE3.Identity()),
    ):
        T = tripod * T_ref_tool
        markers = np.array([tool.markers @ T.rotation.T + T.translation] * n)
        q = np.tile(matrix_to_quat(T.rotation[None])[0], (n, 1))
        out.append(
            ToolTrack(
                tool.name, np.arange(n), t, np.ones(n, bool), q, np.tile(T.translation, (n, 1)), np.zeros(n), markers
            )
        )
    return out


def test_tracker_round_trip_and_tripod_invariance(tmp_path):
    """Written and re-read tracks give the platform pose in the reference tool, whatever the tripod."""
    poses = []
    for seed in (1, 2):
        path = tmp_path / f"t{seed}.csv"
        write_tracker_csv(path, _tracks(seed=seed))
        rel = relative_poses(read_tracker_csv(path))
        poses.append((rel.rotation[0], rel.position[0]))
        assert rel.counts["both"] == 30
    assert_close(poses[0][1], [0.9, 0.1, 0.2], atol=1e-6)  # mm with 4 decimals in the file
    assert_close(poses[0][0], poses[1][0], atol=1e-5)
    assert_close(poses[0][1], poses[1][1], atol=1e-6)


def test_tracker_missing_and_quaternions(tmp_path):
    """Missing blocks and off-norm quaternions are counted, never used as numbers."""
    tracks = _tracks()
    tracks[0].valid[3] = False
    path = tmp_path / "t.csv"
    write_tracker_csv(path, tracks)
    lines = path.read_text().splitlines()
    f = lines[6].split(",")  # frame 5: scale the platform quaternion slightly, frame 6: a lot
    f[8:12] = [f"{float(v) * 1.01:.6f}" for v in f[8:12]]
    lines[6] = ",".join(f)
    g = lines[7].split(",")
    g[8:12] = [f"{float(v) * 1.5:.6f}" for v in g[8:12]]
    lines[7] = ",".join(g)
    path.write_text("\n".join(lines) + "\n")
    log = read_tracker_csv(path)
    plat = log.track("platform")
    assert plat.missing == 2 and plat.renormalised == 1 and plat.rejected == 1
    assert np.isnan(plat.position[3]).all()
    assert_close(np.linalg.norm(plat.quaternion[5]), 1.0, atol=1e-12)
    rel = relative_poses(log)
    assert rel.counts["both"] == 28


def test_recompute_from_markers(tmp_path):
    """A tool's pose recomputed from its marker positions equals the reported one."""
    path = tmp_path / "t.csv"
    write_tracker_csv(path, _tracks())
    track = read_tracker_csv(path).track("platform")
    again = recompute_from_markers(track, PLATFORM_TOOL)
    assert_close(again.position[track.valid], track.position[track.valid], atol=2e-7)
    assert np.all(again.error[again.valid] < 1e-6)


def test_tracker_bad_input(tmp_path):
    """Bad tracker files: clear errors naming file, row and column."""
    p = tmp_path / "t.csv"
    p.write_text("")
    with pytest.raises(DataError, match="t.csv: empty file"):
        read_tracker_csv(p)
    p.write_text("Tools,ToolInfo\n")
    with pytest.raises(DataError, match="first column must be '#Tools'"):
        read_tracker_csv(p)
    write_tracker_csv(p, _tracks())
    lines = p.read_text().splitlines()
    lines[3], lines[4] = lines[4], lines[3]
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match="row 5: unsorted timestamp for tool platform"):
        read_tracker_csv(p)
    write_tracker_csv(p, _tracks())
    text = p.read_text().replace("Enabled", "Missing")
    p.write_text(text)
    with pytest.raises(DataError, match="tool platform is missing in all 30 frames"):
        relative_poses(read_tracker_csv(p))
    write_tracker_csv(p, _tracks())
    lines = p.read_text().splitlines()
    f = lines[2].split(",")
    f[12] = "nan"
    lines[2] = ",".join(f)
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match="row 3, column Tx: value nan is not finite"):
        read_tracker_csv(p)


def test_encoder_log_bad_input(tmp_path, linkage):
    """Bad encoder logs: missing columns, NaN, non-integer counts, duplicated timestamps."""
    p = tmp_path / "e.csv"
    p.write_text("time_s,j1,j2,j4\n0,0,0,0\n")
    with pytest.raises(DataError, match="joint columns j1, j2, j4 do not match the expected j1, j2, j4, j5"):
        read_encoder_csv(p, linkage.joint_names)
    p.write_text("time_s,j1,j2,j4,j5\n0,0,0,0,0\n0.01,0,nan,0,0\n")
    with pytest.raises(DataError, match="row 3, column j2: nan is not an integer count"):
        read_encoder_csv(p, linkage.joint_names)
    p.write_text("time_s,j1,j2,j4,j5\n0,0,0,0,0\n0,0,1.5,0,0\n")
    with pytest.raises(DataError, match="row 3, column j2: 1.5 is not an integer count"):
        read_encoder_csv(p, linkage.joint_names)
    p.write_text("time_s,j1,j2,j4,j5\n0,0,0,0,0\n0,0,1,0,0\n")
    with pytest.raises(DataError, match="row 3, column time_s: duplicated timestamp"):
        read_encoder_csv(p, linkage.joint_names)
    p.write_text("")
    with pytest.raises(DataError, match="empty file"):
        read_encoder_csv(p, linkage.joint_names)


# -- base frame ------------------------------------------------------------------------------


def test_eq13_rpy():
    """The RPY of the paper's matrix (13) is -1.564, 0.950, 1.596 (Table 4's nominal)."""
    v = eq13_rpy()
    assert (round(v["Rx"], 3), round(v["Ry"], 3), round(v["Rz"], 3)) == (-1.564, 0.950, 1.596)


def test_base_frame_exact_without_noise(linkage):
    """Both base-frame estimates are exact on noise-free Table 2 poses."""
    model = CalibrationModel(linkage, paper_preset(linkage))
    truth = model.parameters.values({"X": 1.1, "Y": 0.2, "Z": -0.3, "Rx": -1.5, "Ry": 0.9, "Rz": 1.6})
    q = np.array([c for c, _, _ in TABLE2])
    est = estimate_base_frame(model, simulate_pose_set(model, truth, q))
    T = rpy_to_base(1.1, 0.2, -0.3, -1.5, 0.9, 1.6)
    assert est.mean.isApprox(T, 1e-10) and est.fit.isApprox(T, 1e-10)
    assert est.rms_translation_m < 1e-10


# -- the testbed, prepare and the whole loop -------------------------------------------------


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim")
    record = simulate(out, seed=5, n_poses=14, n_verify=6)
    return out, record


def _prepared(sim, run, linkage):
    out, _ = sim
    cfg = load_config(out / "config.toml")
    enc = read_encoder_csv(out / run / "encoders.csv", linkage.joint_names)
    return prepare(enc, read_tracker_csv(out / run / "tracker.csv"), cfg, linkage.joint_names), cfg


@pytest.mark.parametrize("run", ["identification", "verification", "base"])
def test_lag_within_one_tracker_period(sim, run, linkage):
    """The estimated clock lag is within one tracker period of the truth; every window is kept."""
    prep, _ = _prepared(sim, run, linkage)
    rec = sim[1]
    assert abs(prep.lag - rec["runs"][run]["lag_s"]) < 1.0 / rec["tracker_rate_hz"]
    assert len(prep.poses) == len(rec["runs"][run]["targets_q"])


def test_prepared_poses_at_the_noise_floor(sim, linkage):
    """Prepared poses sit at the noise floor the simulation implies (tracker averaging + encoder counts)."""
    prep, cfg = _prepared(sim, "identification", linkage)
    rec = sim[1]
    run = rec["runs"]["identification"]
    targets = np.array(run["targets_q"])
    # joint readings: the targets to within half an encoder count
    half = np.array([0.5 * 2 * math.pi / cfg.encoders[j].counts_per_rev for j in linkage.joint_names])
    assert np.all(np.abs(prep.poses.q - targets) <= half + 1e-12)
    # measurements: the true T_ref_ee at the targets, within the averaging noise of each window
    true_p = np.array([t["p"] for t in run["targets_T_ref_ee"]])
    err = np.linalg.norm(prep.poses.position - true_p, axis=1)
    implied = np.array([w.noise_t / math.sqrt(w.frames) for w in prep.windows if w.kept])
    ratio = np.sqrt(np.mean(err**2)) / np.sqrt(np.mean(implied**2))
    assert 0.4 < ratio < 2.0, ratio
    # residual under the true model: tracker part and the quantisation of the readings
    model = CalibrationModel(linkage, paper_preset(linkage))
    truth = model.parameters.values(rec["parameters"])
    ev = model.evaluate(truth, prep.poses, jacobian=False)
    _, p_at_targets = model.predict(truth, simulate_pose_set(model, truth, targets))
    _, p_at_readings = model.predict(truth, prep.poses)
    quant = np.linalg.norm(p_at_readings - p_at_targets, axis=1)
    floor = math.sqrt(np.mean(implied**2) + np.mean(quant**2))
    resid = math.sqrt(np.mean(np.sum(ev.position_error**2, axis=1)))
    assert 0.4 * floor < resid < 2.0 * floor, (resid, floor)


def test_simulate_prepare_calibrate_loop(sim, linkage, tmp_path):
    """Simulate -> prepare -> calibrate through the command line improves the verification error."""
    out, _ = sim
    for run in ("identification", "verification", "base"):
        code = main(
            [
                "prepare",
                "--encoders",
                str(out / run / "encoders.csv"),
                "--tracker",
                str(out / run / "tracker.csv"),
                "--config",
                str(out / run / "config.toml"),
                "-o",
                str(tmp_path / f"{run}.csv"),
                "-q",
            ]
        )
        assert code == 0
    assert (
        main(
            [
                "calibrate",
                str(tmp_path / "identification.csv"),
                "--verify",
                str(tmp_path / "verification.csv"),
                "--json",
                str(tmp_path / "r.json"),
                "-q",
            ]
        )
        == 0
    )
    d = json.loads((tmp_path / "r.json").read_text())
    ver = d["rms"]["verification"]
    assert ver["after"]["translation_m"] < 0.5 * ver["before"]["translation_m"]


def test_prepare_from_markers_matches_reported_poses(sim, linkage):
    """Recomputing the tool poses from the markers gives the same pose set (to the file's rounding)."""
    out, _ = sim
    cfg = load_config(out / "config.toml")
    enc = read_encoder_csv(out / "identification" / "encoders.csv", linkage.joint_names)
    log = read_tracker_csv(out / "identification" / "tracker.csv")
    a = prepare(enc, log, cfg, linkage.joint_names)
    b = prepare(enc, log, cfg, linkage.joint_names, from_markers=True)
    assert len(a.poses) == len(b.poses)
    assert np.abs(a.poses.position - b.poses.position).max() < 1e-5
    assert np.array_equal(a.poses.q, b.poses.q)


def test_prepare_rejects_moving_and_sparse_windows(sim, linkage, tmp_path):
    """A window in which the platform drifts, or with too few frames, is rejected with the reason."""
    out, rec = sim
    log = read_tracker_csv(out / "identification" / "tracker.csv")
    plat = log.track("platform")
    lag = rec["runs"]["identification"]["lag_s"]
    (a0, a1), (b0, b1) = rec["runs"]["identification"]["static_windows_s"][2:4]
    pos = plat.position.copy()
    inside = (plat.time - lag > a0) & (plat.time - lag < a1)
    pos[inside] += np.outer(np.linspace(0, 0.02, inside.sum()), [1, 0, 0])  # drifts 20 mm
    valid = plat.valid.copy()
    valid[(plat.time - lag > b0) & (plat.time - lag < b1)] = False  # occluded
    tampered = ToolTrack(plat.name, plat.frame, plat.time, valid, plat.quaternion, pos, plat.error, plat.markers)
    write_tracker_csv(tmp_path / "t.csv", [tampered, log.track("reference")])
    cfg = load_config(out / "config.toml")
    enc = read_encoder_csv(out / "identification" / "encoders.csv", linkage.joint_names)
    prep = prepare(enc, read_tracker_csv(tmp_path / "t.csv"), cfg, linkage.joint_names, lag=lag)
    reasons = [w.reason for w in prep.windows if not w.kept]
    assert len(prep.poses) == 12
    assert any("platform moved" in r for r in reasons) and any("too few tracker frames" in r for r in reasons)
    assert "rejected window" in prep.summary()


def test_prepare_bad_input_leaves_no_output(sim, tmp_path, linkage, capsys):
    """Logs that do not overlap in time (within an optional max_lag_s bound) give one clear error and no output file."""
    out, _ = sim
    enc = read_encoder_csv(out / "identification" / "encoders.csv", linkage.joint_names)
    shifted = EncoderLog(enc.joints, enc.time + 1000.0, enc.counts)
    write_encoder_csv(tmp_path / "late.csv", shifted)
    target = tmp_path / "poses.csv"
    # the default searches every lag (a 1000 s offset is just another clock): bound it
    bounded = tmp_path / "bounded.toml"
    bounded.write_text((out / "config.toml").read_text().replace("max_lag_s = inf", "max_lag_s = 10.0"))
    code = main(
        [
            "prepare",
            "--encoders",
            str(tmp_path / "late.csv"),
            "--tracker",
            str(out / "identification" / "tracker.csv"),
            "--config",
            str(bounded),
            "-o",
            str(target),
        ]
    )
    assert code == 1
    err = capsys.readouterr().err
    assert "do not overlap in time" in err and "late.csv" in err
    assert not target.exists()
    (tmp_path / "empty.csv").write_text("")
    assert (
        main(
            [
                "prepare",
                "--encoders",
                str(tmp_path / "empty.csv"),
                "--tracker",
                str(out / "identification" / "tracker.csv"),
                "-o",
                str(target),
            ]
        )
        == 1
    )
    assert "empty.csv: empty file" in capsys.readouterr().err
    assert not target.exists()
