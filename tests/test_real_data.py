"""Real motion-capture data (FIGAROH's TIAGo benchmark), mocap import, serial robots."""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path

import numpy as np
import pytest

from pincal.calibration.identify import calibrate
from pincal.cli import main
from pincal.estimation.identifiability import analyse
from pincal.exceptions import DataError
from pincal.kinds.pose_block import evaluate_poses
from pincal.kinds.pose_set import simulate_pose_set
from pincal.measurement.mocap import check_rigid, read_mocap_csv, to_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.presets import make_preset
from pincal.model.robot import load_urdf
from pincal.simulation.synthetic import sample_configurations

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "tiago"
TRAIN = DATA / "qualisys_2021-11-30_static_postures.csv"
VALID = DATA / "qualisys_2021-11-26_static_postures.csv"
URDF = DATA / "tiago_48_schunk.urdf"
needs_data = pytest.mark.skipif(not TRAIN.is_file(), reason=f"TIAGo data not found in {DATA} (shared/ absent)")


@needs_data
def test_import_point_and_full_pose(tmp_path):
    """One point gives a position-only set; four points a full pose whose origin is point 1."""
    m = read_mocap_csv(TRAIN)
    assert m.points.shape == (37, 4, 3) and m.joints[0] == "torso_lift_joint" and len(m.joints) == 8
    p1 = to_pose_set(m)
    assert p1.position_only and np.array_equal(p1.position, m.points[:, 0])
    full = to_pose_set(m, (1, 2, 3, 4))
    assert not full.position_only
    assert np.abs(full.position - m.points[:, 0]).max() < 1.5e-3  # registered point 1
    R = full.rotation
    template = (m.points[0] - full.position[0]) @ R[0]
    for k in range(37):  # every posture's points are the body template moved by the pose
        pred = template @ R[k].T + full.position[k]
        assert np.sqrt(np.mean(np.sum((pred - m.points[k]) ** 2, axis=1))) < 2e-3


@needs_data
def test_rigid_body_check_names_rows(tmp_path):
    """Points that stop being a rigid body are reported by row."""
    lines = TRAIN.read_text().splitlines()
    f = lines[4].split(",")
    f[6] = repr(float(f[6]) + 0.02)  # x3 of posture 4 moved 20 mm
    lines[4] = ",".join(f)
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"rigid body in rows 5 \(\d+\.\d mm\)"):
        check_rigid(read_mocap_csv(bad))
    assert main(["import-mocap", str(bad), "-o", str(tmp_path / "o.csv")]) == 1
    assert not (tmp_path / "o.csv").exists()


@needs_data
def test_joint_names_must_match(tmp_path, capsys):
    """A pose set with a joint the URDF lacks names both lists."""
    out = tmp_path / "p.csv"
    assert main(["import-mocap", str(TRAIN), "-o", str(out), "-q"]) == 0
    out.write_text(out.read_text().replace("arm_7_joint", "arm_9_joint", 1))
    assert main(["calibrate", str(out), "--robot", str(URDF), "--frame", "arm_7_link", "--preset", "offsets"]) == 1
    err = capsys.readouterr().err
    assert "arm_9_joint" in err and "the robot has" in err and "arm_7_joint" in err


@needs_data
def test_missing_meshes_warn_once(caplog):
    """The TIAGo URDF (no meshes here) loads its kinematics with a single warning."""
    with caplog.at_level(logging.WARNING, logger="pincal"):
        robot = load_urdf(URDF, frame="arm_7_link")
    mesh_warnings = [r for r in caplog.records if "mesh files not read" in r.getMessage()]
    assert len(mesh_warnings) == 1
    text = mesh_warnings[0].getMessage()
    assert "33 of 33" in text and "--package-path DIR or ROS_PACKAGE_PATH" in text and "tiago_description" in text
    assert "torso_lift_joint" in robot.joint_names


@needs_data
@pytest.mark.parametrize("preset,train_mm,valid_mm", [("registration", 3.37, 4.87), ("offsets", 2.88, 4.23)])
def test_figaroh_published_numbers(tmp_path, preset, train_mm, valid_mm):
    """Pincal reproduces FIGAROH's published RMS of point 1 to 0.01 mm (same least-squares problem).

    FIGAROH weights every posture alike: ``--noise uniform``. By default the export's
    ``marker_std_mm`` weights each posture (its covariance columns), a different estimate.
    """
    for name, src in (("train", TRAIN), ("valid", VALID)):
        assert main(["import-mocap", str(src), "-o", str(tmp_path / f"{name}.csv"), "-q"]) == 0
    assert (
        main(
            [
                "calibrate",
                str(tmp_path / "train.csv"),
                "--verify",
                str(tmp_path / "valid.csv"),
                "--robot",
                str(URDF),
                "--frame",
                "arm_7_link",
                "--preset",
                preset,
                "--noise",
                "uniform",
                "--json",
                str(tmp_path / "r.json"),
                "-q",
            ]
        )
        == 0
    )
    doc = json.loads((tmp_path / "r.json").read_text())
    assert doc["noise"]["verdict"] == "unstated" and "cov_px_px" not in (tmp_path / "train.csv").read_text()
    rms = doc["rms"]
    assert abs(rms["identification"]["after"]["translation_m"] * 1e3 - train_mm) < 0.01
    assert abs(rms["verification"]["after"]["translation_m"] * 1e3 - valid_mm) < 0.01


@pytest.mark.parametrize("robot_name", ["ur5", "panda"])
@pytest.mark.parametrize("preset", ["offsets", "placements"])
@pytest.mark.parametrize("position_only", [False, True])
def test_serial_robot_recovery(robot_name, preset, position_only, request):
    """ur5 and panda: identifiable parameters recovered to 1e-8 and residual < 1e-9 m (noise-free)."""
    robot = request.getfixturevalue(robot_name)
    ps = make_preset(preset, robot, position_only)
    model = CalibrationModel(robot, ps)
    rng = np.random.default_rng(31)
    q = sample_configurations(model, 40, rng)
    start = ps.nominal.copy()
    tool = [ps.index(n) for n in ("tool.x", "tool.y", "tool.z")]
    start[tool] = (0.02, -0.01, 0.08)  # a tool point off the flange axis
    ps = ps.with_nominal(dict(zip(ps.names, start, strict=True)))
    model = CalibrationModel(robot, ps)
    ev = evaluate_poses(
        model, ps.nominal, simulate_pose_set(model, ps.nominal, q, position_only=position_only), kinematic=True
    )
    ident = analyse(ev.jacobian, ps, model.length, len(q))
    truth = ps.nominal.copy()
    for name in ident.identifiable:
        p = ps[name]
        truth[ps.index(name)] += rng.normal(scale=2e-3 if p.unit == "m" else 5e-3)
    res = calibrate(model, simulate_pose_set(model, truth, q, position_only=position_only))
    assert res.solver.converged
    assert res.identification[1].rms_translation < 1e-9
    assert max(abs(res.value(n) - truth[ps.index(n)]) for n in ident.identifiable) < 1e-8


@needs_data
def test_workspace_prior_beats_figaroh_placements(tmp_path):
    """Full placements on TIAGo point 1: the workspace prior validates below FIGAROH's 3.22 mm.

    Plain least squares validates worse than FIGAROH's published 3.22 mm; with the workspace
    prior (its strength from the training data alone) pincal validates below it.
    """
    for name, src in (("train", TRAIN), ("valid", VALID)):
        assert main(["import-mocap", str(src), "-o", str(tmp_path / f"{name}.csv"), "-q"]) == 0
    valid_mm = {}
    for reg in ("none", "workspace"):
        out = tmp_path / f"{reg}.json"
        args = ["calibrate", str(tmp_path / "train.csv"), "--verify", str(tmp_path / "valid.csv")]
        args += ["--robot", str(URDF), "--frame", "arm_7_link", "--preset", "placements"]
        assert main([*args, "--regularize", reg, "--json", str(out), "-q"]) == 0
        doc = json.loads(out.read_text())
        valid_mm[reg] = doc["rms"]["verification"]["after"]["translation_m"] * 1e3
        assert doc["regularization"]["kind"] == reg
    assert valid_mm["none"] > 3.22 > valid_mm["workspace"]


@needs_data
@pytest.mark.slow
def test_healthy_tiago_run_prints_six_lines_and_quiet_only_the_summary(tmp_path, capsys):
    """A default TIAGo calibration prints at most 6 stderr lines (each problem once); -q only the summary.

    The summary's headline numbers are the result JSON's verification RMS.
    """
    for name, src in (("train", TRAIN), ("valid", VALID)):
        assert main(["import-mocap", str(src), "-o", str(tmp_path / f"{name}.csv"), "--points", "1,2,3,4", "-q"]) == 0
    capsys.readouterr()
    args = ["calibrate", str(tmp_path / "train.csv"), "--verify", str(tmp_path / "valid.csv"), "--robot", str(URDF)]
    assert main(args) == 0
    out, err = capsys.readouterr()
    lines = err.splitlines()
    assert len(lines) <= 6, err
    assert sum("mesh files not read" in line for line in lines) == 1
    assert sum("parameters fixed at their nominal values" in line for line in lines) == 1
    assert "measured frame arm_7_link" in err  # the default frame: the link the data's joints move
    (start,) = [line for line in lines if line.startswith("calibrating ")]
    assert "16 joints held at their neutral value (caster_back_left_1_joint," in start  # not a line of its own
    assert re.search(r"not identifiable, held at their nominal values \(\d+;", out)  # one line per joint, counted
    assert main([*args, "-q", "--json", str(tmp_path / "r.json")]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    doc = json.loads((tmp_path / "r.json").read_text())
    v = doc["rms"]["verification"]
    b, a = v["before"]["translation_m"] * 1e3, v["after"]["translation_m"] * 1e3
    head = out.splitlines()[0]
    assert head.startswith(f"verification (62 poses) {b:.3f} -> {a:.3f} mm, {100 * (1 - a / b):.0f} % better")
    assert all(line.startswith("  next: ") for line in out.splitlines()[1:]) and len(out.splitlines()) <= 4
