"""The pipeline: --preset auto chosen by the data, the setup that rebuilds the model, --check exit statuses."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pincal.calibration.identify import calibrate
from pincal.calibration.pipeline import default_preset, run_calibration
from pincal.calibration.selection import CANDIDATES, fold_indices
from pincal.cli import main
from pincal.estimation.options import SolverOptions
from pincal.kinds.pose_set import simulate_pose_set, write_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.presets import make_preset
from pincal.simulation.synthetic import perturb_parameters, sample_configurations


def _ur5_poses(ur5, kind: str, n: int, seed: int, n_verify: int = 0):
    """ur5 poses, and verification poses of the same robot.

    ``placements``: joint placement errors; ``registration``: only base and tool differ from the
    nominal robot (the same base and tool as ``placements`` with the same seed).
    """
    model = CalibrationModel(ur5, make_preset("placements", ur5))
    ps = model.parameters
    rng = np.random.default_rng(seed)
    truth = perturb_parameters(ps, rng, 1e-3, 2e-3)
    if kind == "registration":
        moved = {i for i, p in enumerate(ps) if p.kind.value in ("base", "tool")}
        truth = np.array([truth[i] if i in moved else ps.nominal[i] for i in range(len(ps))])
    sets = [
        simulate_pose_set(model, truth, sample_configurations(model, m, rng), rng, 1e-4, 1e-3)
        for m in (n, n_verify)
        if m
    ]
    return (sets[0], sets[1]) if n_verify else sets[0]


def test_fold_indices_partition():
    """The folds are disjoint, cover every pose, and are the same for the same seed."""
    folds = fold_indices(23, 5)
    assert sorted(np.concatenate(folds).tolist()) == list(range(23)) and len(folds) == 5
    assert all(np.array_equal(a, b) for a, b in zip(folds, fold_indices(23, 5), strict=True))


@pytest.mark.slow
def test_auto_is_the_default_and_follows_the_data(ur5):
    """Auto picks placements for placement errors, registration when only base and tool differ.

    With placement errors it verifies better than offsets; the verification poses play no part
    in the choice.
    """
    assert default_preset(ur5) == "auto"
    poses, verify = _ur5_poses(ur5, "placements", 50, 1, 40)
    run = run_calibration(poses, verify, robot=ur5)
    assert run.choice is not None and run.choice.chosen == "placements" and run.choice.regularize == "workspace"
    assert run.setup.preset == "placements" and run.result.workspace_prior is not None
    assert [(c.preset, c.regularize == "workspace") for c in run.choice.candidates] == list(CANDIDATES)
    offsets = run_calibration(poses, verify, robot=ur5, preset="offsets").result
    assert run.result.verification[1].rms_rotation < offsets.verification[1].rms_rotation
    assert run.result.verification[1].rms_translation < offsets.verification[1].rms_translation
    # the same identification poses with other verification poses: the same choice and scores
    again = run_calibration(poses, _ur5_poses(ur5, "registration", 10, 9), robot=ur5)
    assert again.result.verification is not None
    assert again.choice == run.choice
    exact = run_calibration(_ur5_poses(ur5, "registration", 40, 3), robot=ur5)
    assert exact.choice.chosen == "registration"


def test_setup_rebuilds_the_model(ur5):
    """Setup.model() is the calibration model of the run (same predictions at the nominal and identified values)."""
    run = run_calibration(_ur5_poses(ur5, "placements", 30, 4), robot=ur5, preset="offsets")
    rebuilt = run.setup.model()
    q = run.poses.q
    for theta in (run.result.nominal, run.result.values):
        assert np.abs(rebuilt.predict(theta, q)[1] - run.model.predict(theta, q)[1]).max() < 1e-12


def test_concerns_no_convergence(ur5):
    """A solve stopped after one iteration is a concern (not converged), named with its status."""
    model = CalibrationModel(ur5, make_preset("offsets", ur5))
    res = calibrate(model, _ur5_poses(ur5, "placements", 30, 5), solver=SolverOptions(max_iterations=1))
    assert not res.solver.converged
    assert any("did not converge" in c for c in res.concerns())
    assert "WARNING: the solver did not converge" in res.summary()


@pytest.fixture()
def worse_files(tmp_path, ur5):
    """Identification poses of a robot with placement errors, and two verification sets.

    ``good.csv``: the same robot; ``nominal.csv``: the robot without those errors, with the same
    base and tool (calibrating makes the prediction worse there).
    """
    ident, good = _ur5_poses(ur5, "placements", 30, 6, 15)
    write_pose_set(tmp_path / "id.csv", ident)
    write_pose_set(tmp_path / "nominal.csv", _ur5_poses(ur5, "registration", 15, 6))
    write_pose_set(tmp_path / "good.csv", good)
    return tmp_path


def test_check_exit_statuses(worse_files, capsys):
    """--check: 3 when worse than nominal on verification (a loud warning either way), 0 when it helped.

    Offsets on a robot with placement errors also make the orientation worse on good verification
    poses (the issue's 6.4 -> 16.1 mrad): that too is flagged.
    """
    base = ["calibrate", str(worse_files / "id.csv"), "--robot", "ur5", "-q"]
    bad = [*base, "--preset", "offsets", "--verify", str(worse_files / "nominal.csv")]
    assert main([*bad, "--json", str(worse_files / "bad.json")]) == 0
    err = capsys.readouterr().err
    assert "CALIBRATION DID NOT HELP" in err and "worse than the nominal one on the 15 verification poses" in err
    assert main([*bad, "--check"]) == 3
    d = json.loads((worse_files / "bad.json").read_text())
    assert d["concerns"] and "worse than the nominal" in d["concerns"][0]
    rotation = [*base, "--preset", "offsets", "--verify", str(worse_files / "good.csv"), "--check"]
    assert main(rotation) == 3
    assert "rotation" in capsys.readouterr().err
    good = [*base, "--preset", "placements", "--verify", str(worse_files / "good.csv"), "--check"]
    assert main(good) == 0
    assert "CALIBRATION DID NOT HELP" not in capsys.readouterr().err
    assert main([*good, "--method", "nope"]) == 2


def test_help_documents_exit_statuses_and_units(capsys):
    """``pincal --help`` and ``calibrate --help`` list the exit statuses and the units."""
    for argv in (["--help"], ["calibrate", "--help"]):
        with pytest.raises(SystemExit):
            main(argv)
        out = capsys.readouterr().out
        assert "exit statuses" in out and "130" in out and "--check" in out
        assert "scalar-last" in out
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    out = capsys.readouterr().out
    assert exc.value.code == 0 and out.startswith("pincal ") and "Pinocchio" in out


def test_python_objects_are_short_and_complete(ur5):
    """Short reprs, a summary, an HTML table for notebooks, to_dict, and the public names resolve."""
    import pincal

    poses, verify = _ur5_poses(ur5, "placements", 24, 8, 12)
    run = run_calibration(poses, verify, robot=ur5, preset="placements")
    for obj, most in ((run.result, 300), (run, 320), (poses, 250), (ur5, 400)):
        text = repr(obj)
        assert len(text) < most and "\n" not in text, text
    assert "verification (12 poses): RMS" in run.result.summary()
    html = run.result._repr_html_()
    assert html.count("<tr>") == 1 + len(run.model.parameters.free_names) and "wrist_3_joint.rz" in html
    d = run.result.to_dict()
    assert d["rms"]["verification"]["poses"] == 12 and set(d["parameters"]) == set(run.model.parameters.names)
    assert pincal.__all__ == sorted(pincal.__all__)
    for name in ("export_urdf", "write_report", "render_report", "prepare", "simulate", "write_result", "__version__"):
        assert name in pincal.__all__ and getattr(pincal, name) is not None


def test_joints_the_data_lack_are_named_in_the_start_line(ur5, tmp_path, capsys):
    """A pose set without wrist_3_joint: the 'calibrating' line names the held joint; no line of its own."""
    from pincal.kinds.pose_set import PoseSet

    model = CalibrationModel(ur5, make_preset("offsets", ur5))
    rng = np.random.default_rng(3)
    q = sample_configurations(model, 30, rng)
    q[:, 5] = 0.0  # wrist_3 at its neutral value, as the robot holds it
    poses = simulate_pose_set(model, model.parameters.nominal, q, rng, 1e-4, 1e-3)
    five = PoseSet(ur5.joint_names[:5], poses.labels, poses.q[:, :5], poses.position, poses.quaternion)
    write_pose_set(tmp_path / "five.csv", five)
    assert main(["calibrate", str(tmp_path / "five.csv"), "--robot", "ur5", "--preset", "offsets"]) == 0
    lines = capsys.readouterr().err.splitlines()
    (start,) = [line for line in lines if line.startswith("calibrating ")]
    assert start.endswith("; 1 joint held at their neutral value (wrist_3_joint)"), start
    assert not any(line.startswith("holding") for line in lines)


def test_large_sets_are_compared_on_a_seeded_subsample(ur5, monkeypatch):
    """Above CV_CONFIGURATIONS the comparison scores a seeded, file-ordered subsample; smaller sets are untouched."""
    from pincal.calibration import selection

    poses = _ur5_poses(ur5, "placements", 90, 2)
    assert selection.subsample([poses]) == [poses]  # (60 poses: every configuration, as before)
    monkeypatch.setattr(selection, "CV_CONFIGURATIONS", 30)
    (sub,) = selection.subsample([poses])
    assert len(sub) == 30 and set(sub.labels) <= set(poses.labels)
    assert list(sub.labels) == sorted(sub.labels, key=poses.labels.index)
    assert selection.subsample([poses])[0].labels == sub.labels  # seeded
    two = selection.subsample([poses, poses.subset(np.arange(30))])
    assert [len(m) for m in two] == [22, 8]  # in proportion to 90 and 30
    run = run_calibration(poses, robot=ur5)
    assert run.choice is not None and run.choice.poses == 30 and run.choice.subsample_of == 90
    assert "30 of the 90 identification configurations" in run.choice.summary()
    assert run.choice.to_dict()["subsample_of"] == 90
