"""The virtual testbed, prepare (sync, static windows) and the whole loop."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pincal.cli import main
from pincal.kinds.pose_block import evaluate_poses
from pincal.measurement.config import load_config
from pincal.measurement.encoders import EncoderLog, read_encoder_csv, write_encoder_csv
from pincal.measurement.sync import prepare
from pincal.measurement.tracker import (
    ToolTrack,
    read_tracker_csv,
    write_tracker_csv,
)
from pincal.model.calibration_model import CalibrationModel
from pincal.model.presets import paper_preset
from pincal.simulation.testbed import simulate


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
    ev = evaluate_poses(model, truth, prep.poses, jacobian=False)
    _, p_at_targets = model.predict(truth, targets)
    _, p_at_readings = model.predict(truth, prep.poses.q)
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


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_smallest_raw_logs_simulate_accepts_can_be_prepared(tmp_path, seed, capsys):
    """The minimum, simulate --poses 4 --verify 4: pincal prepare reads every run it wrote (1 pose could not)."""
    out = tmp_path / "sim"
    assert main(["-q", "simulate", "--out", str(out), "--seed", str(seed), "--poses", "4", "--verify", "4"]) == 0
    for run in ("identification", "verification", "base"):
        folder = out / run
        args = ["--encoders", str(folder / "encoders.csv"), "--tracker", str(folder / "tracker.csv")]
        args += ["--config", str(folder / "config.toml"), "-o", str(tmp_path / f"{run}.csv")]
        assert main(["-q", "prepare", *args]) == 0, capsys.readouterr().err
