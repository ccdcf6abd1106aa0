"""Joint compliance: deflection = gain x gravity torque, identified with the geometry."""

from __future__ import annotations

import json
import logging
from dataclasses import replace
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from pincal import calibrate
from pincal.calibration.pipeline import run_calibration
from pincal.calibration.result_file import load_result, write_result
from pincal.compensation.compensate import compensate
from pincal.estimation.options import AnalysisOptions, WorkspaceOptions
from pincal.exceptions import UsageError
from pincal.kinds.pose_set import simulate_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.presets import make_preset
from pincal.model.robot import load_robot
from pincal.outputs.urdf import calibrated_urdf_text
from pincal.simulation.synthetic import sample_configurations

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "tiago"


@pytest.fixture(scope="module")
def ur5():
    robot = load_robot("ur5")
    model = CalibrationModel(robot, make_preset("compliance", robot))
    ps = model.parameters
    truth = ps.nominal.copy()
    gains = {"shoulder_lift_joint.compliance": 2e-4, "elbow_joint.compliance": 1.5e-4}
    for name, v in gains.items():
        truth[ps.index(name)] = v
    rng = np.random.default_rng(0)
    for i, p in enumerate(ps):
        if p.free and p.kind.value != "compliance":
            truth[i] += rng.normal(scale=5e-4)
    return model, truth, gains


def test_the_deflection_is_the_gain_times_pinocchios_gravity_torque(ur5):
    """An independent computation: turn each joint by -gain x computeGeneralizedGravity, forward kinematics.

    The sign is the physical one: the joint gives way to gravity, so the arm's potential energy
    falls (``dV/dq = tau``: ``V(q - c tau) < V(q)`` for a compliance ``c > 0``).
    """
    model, _, gains = ur5
    robot = model.robot
    ps = model.parameters
    theta = ps.nominal.copy()
    for name, v in gains.items():
        theta[ps.index(name)] = v
    q = sample_configurations(model, 5, np.random.default_rng(1))
    R, p = model.predict(theta, q)
    data = robot.twin.createData()
    for k, qi in enumerate(q):
        tau = pin.computeGeneralizedGravity(robot.twin, data, robot.expand(qi))
        dq = np.zeros(robot.nq)
        for name, v in gains.items():
            j = robot.joint_names.index(name.split(".")[0])
            dq[j] = -v * tau[robot.twin.joints[robot.twin_joint_id(robot.joint_names[j])].idx_v]
        T = robot.fk(qi + dq)
        assert np.allclose(p[k], T.translation, atol=1e-12)
        assert np.allclose(R[k], T.rotation, atol=1e-12)
        energy = [pin.computePotentialEnergy(robot.twin, data, robot.expand(x)) for x in (qi, qi + dq)]
        assert energy[1] < energy[0]
    # and the torques are not negligible: a 0.2 mrad/Nm shoulder moves the tool by millimetres
    R0, p0 = model.predict(ps.nominal, q)
    assert np.abs(p - p0).max() > 1e-3


def test_simulated_gains_are_recovered_with_the_geometry(ur5):
    model, truth, gains = ur5
    q = sample_configurations(model, 80, np.random.default_rng(2))
    poses = simulate_pose_set(model, truth, q, np.random.default_rng(3), 2e-5, 2e-4)
    result = calibrate(model, poses, analysis=AnalysisOptions(tolerance=None))
    for name, v in gains.items():
        est, std = result.value(name), result.std[name]
        assert abs(est - v) < 4 * std and std < 0.1 * abs(v), (name, est, v, std)
    # a gain that is zero in the truth is found near zero
    assert abs(result.value("wrist_1_joint.compliance")) < 4 * result.std["wrist_1_joint.compliance"]


def test_compliance_is_in_the_json_not_in_the_urdf(ur5, tmp_path, caplog):
    model, truth, _ = ur5
    q = sample_configurations(model, 60, np.random.default_rng(4))
    poses = simulate_pose_set(model, truth, q, np.random.default_rng(5), 2e-5, 2e-4)
    run = run_calibration(poses, robot=model.robot, preset="compliance")
    path = write_result(run, tmp_path / "r.json")
    doc = json.loads(path.read_text())
    assert doc["parameters"]["shoulder_lift_joint.compliance"]["kind"] == "compliance"
    back = load_result(path)
    assert np.array_equal(back.values, run.result.values)
    with caplog.at_level(logging.WARNING, logger="pincal"):
        text = calibrated_urdf_text(run.result)
    assert "compliance" in caplog.text and "shoulder_lift_joint" in caplog.text
    assert "<robot" in text


def test_compensation_makes_up_for_the_sag_under_gravity(ur5, tmp_path):
    """The commands reach, under the whole calibrated model (geometry and sag), the poses meant.

    The sag is checked independently: each joint at the command minus compliance x Pinocchio's
    gravity torque there, forward kinematics of the calibrated geometry. Without the sag's
    correction the same commands miss by the sag itself.
    """
    from pincal.compensation.compliance import geometry_only

    model, truth, _ = ur5
    poses = simulate_pose_set(model, truth, sample_configurations(model, 60, np.random.default_rng(4)))
    result = calibrate(model, poses, analysis=AnalysisOptions(tolerance=None))
    q = sample_configurations(model, 20, np.random.default_rng(6), margin=0.1)
    comp = compensate(result, q)
    assert all(s == "ok" for s in comp.status), comp.status
    R_t, p_t = model.predict(model.parameters.nominal, q)  # what the nominal commands meant
    R, p = model.predict(result.values, comp.q)
    assert np.abs(p - p_t).max() < 1e-7 and np.allclose(comp.position_error, np.linalg.norm(p - p_t, axis=1), atol=1e-9)
    robot = model.robot
    data = robot.twin.createData()
    s = comp.q.copy()
    for k, qk in enumerate(comp.q):
        tau = pin.computeGeneralizedGravity(robot.twin, data, robot.expand(qk))
        for name in ("shoulder_lift_joint", "elbow_joint", "wrist_1_joint"):
            j = robot.joint_names.index(name)
            s[k, j] -= result.value(f"{name}.compliance") * tau[robot.twin.joints[robot.twin_joint_id(name)].idx_v]
    assert np.allclose(model.predict(geometry_only(model, result.values), s)[1], p, atol=1e-9)
    plain = compensate(replace(result, values=geometry_only(model, result.values)), q)
    _, p_plain = model.predict(result.values, plain.q)
    assert np.linalg.norm(p_plain - p_t, axis=1).max() > 1e-4  # the sag: millimetres


@pytest.mark.skipif(not DATA.is_dir(), reason="TIAGo data not found")
def test_tiago_compliance_verifies_better_than_placements_on_the_other_day():
    """Training day only, verified on the validation day: the compliance gains help (issue 24)."""
    robot = load_robot(DATA / "tiago_48_schunk.urdf", "arm_7_link")
    from pincal.measurement.mocap import read_mocap_csv, to_pose_set

    train = to_pose_set(read_mocap_csv(DATA / "qualisys_2021-11-30_static_postures.csv")).with_covariance(None)
    valid = to_pose_set(read_mocap_csv(DATA / "qualisys_2021-11-26_static_postures.csv"))
    mm = {}
    for preset in ("placements", "compliance"):
        run = run_calibration(train, valid, robot=robot, preset=preset, workspace=WorkspaceOptions())
        mm[preset] = run.result.verification[1].rms_translation * 1e3
        if preset == "compliance":
            arm3 = run.result.value("arm_3_joint.compliance")
    assert mm["compliance"] < 2.8 and mm["compliance"] < mm["placements"] - 0.25, mm
    assert 0.5e-3 < arm3 < 1.5e-3  # the shoulder pitch sags about 1 mrad/Nm (the study: -1e-3, other sign)


@pytest.mark.skipif(not DATA.is_dir(), reason="TIAGo data not found")
def test_tiago_preset_auto_chooses_compliance_from_the_training_day_alone():
    """The cross-validation on the training day prefers compliance beyond one standard error.

    Its verification on the other day is then below every geometric model's (3.076 mm with
    placements and the workspace prior, FIGAROH 3.219 mm).
    """
    robot = load_robot(DATA / "tiago_48_schunk.urdf", "arm_7_link")
    from pincal.measurement.mocap import read_mocap_csv, to_pose_set

    train = to_pose_set(read_mocap_csv(DATA / "qualisys_2021-11-30_static_postures.csv")).with_covariance(None)
    valid = to_pose_set(read_mocap_csv(DATA / "qualisys_2021-11-26_static_postures.csv"))
    run = run_calibration(train, valid, robot=robot, preset="auto")
    assert run.choice is not None and (run.choice.chosen, run.choice.regularize) == ("compliance", "workspace")
    placements = next(c for c in run.choice.candidates if c.preset == "placements")
    assert placements.excess > placements.excess_se > 0
    assert run.result.verification[1].rms_translation * 1e3 < 2.8
    assert not any(n.endswith(".compliance") for n in run.result.workspace_prior.names)


def test_a_payload_adds_its_weight_to_the_gravity_torques_and_round_trips(ur5, tmp_path):
    """tau(payload) - tau(robot) = J_c^T (m g) at the payload's centre (an independent computation)."""
    model, truth, _ = ur5
    robot = model.robot
    mass, centre = 2.0, np.array([0.0, 0.0, 0.1])
    loaded = robot.with_payload(mass, centre)
    assert loaded.payload == (2.0, (0.0, 0.0, 0.1))
    q = robot.expand(sample_configurations(model, 1, np.random.default_rng(6))[0])
    d0, d1 = robot.twin.createData(), loaded.twin.createData()
    tau0 = pin.computeGeneralizedGravity(robot.twin, d0, q)
    tau1 = pin.computeGeneralizedGravity(loaded.twin, d1, q)
    pin.framesForwardKinematics(robot.twin, d0, q)
    fid = robot.frame_id(robot.frame)
    p_world = d0.oMf[fid].act(centre)
    J = pin.computeFrameJacobian(robot.twin, d0, q, fid, pin.LOCAL_WORLD_ALIGNED)
    lever = p_world - d0.oMf[fid].translation
    Jp = J[:3] - pin.skew(lever) @ J[3:]  # the velocity of the point at the centre
    expected = -Jp.T @ (mass * robot.twin.gravity.linear)
    assert np.allclose(tau1 - tau0, expected, atol=1e-9)
    # calibrated with it, a result JSON rebuilds it
    q_data = sample_configurations(model, 40, np.random.default_rng(7))
    poses = simulate_pose_set(model, truth, q_data, np.random.default_rng(8), 2e-5, 2e-4)
    run = run_calibration(poses, robot=robot, preset="compliance", payload=(mass, centre))
    back = load_result(write_result(run, tmp_path / "r.json"))
    assert back.model.robot.payload == loaded.payload
    assert np.allclose(back.model.predict(back.values, q_data)[1], run.model.predict(run.result.values, q_data)[1])
    with pytest.raises(UsageError, match="payload mass"):
        robot.with_payload(-1.0)


def test_a_prior_on_a_gain_gravity_never_loads_leaves_the_workspace_prior_as_without_it(ur5):
    """UR5's shoulder pan is vertical: no gravity torque, so its compliance moves nothing anywhere.

    A Gaussian prior makes it identifiable. The compliances have a flat workspace prior (their
    scale is not the geometry's), so the fit is the one without that parameter, with the gain at
    its prior mean. And a direction the workspace does not move (lambda = 0) has no say in
    kappa: it used to drive kappa to 1e-300, overflow, and end at the nominal model.
    """
    import warnings
    from dataclasses import replace

    from pincal.calibration.workspace_prior import type2_kappa
    from pincal.model.parameters import ParameterSet, Prior, Target
    from pincal.model.presets import _axis_motion

    model, truth, _ = ur5
    q = sample_configurations(model, 60, np.random.default_rng(4))
    poses = simulate_pose_set(model, truth, q, np.random.default_rng(5), 2e-5, 2e-4)
    ps = model.parameters
    pan = "shoulder_pan_joint.compliance"
    assert pan not in ps.names  # (the preset leaves out the joints gravity never loads)
    lift = ps["shoulder_lift_joint.compliance"]
    added = replace(
        lift,
        name=pan,
        target=Target.compliance("shoulder_pan_joint"),
        motion=_axis_motion(model.robot, "shoulder_pan_joint"),
        owner="shoulder_pan_joint",
        prior=Prior(0.0, 1e-3),
    )
    k = ps.index(lift.name)
    with_prior = ParameterSet((*ps.parameters[:k], added, *ps.parameters[k:]), ps.couplings, ps.name)
    without = ps
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        a = calibrate(CalibrationModel(model.robot, with_prior), poses, workspace=WorkspaceOptions())
    b = calibrate(CalibrationModel(model.robot, without), poses, workspace=WorkspaceOptions())
    assert not any(n.endswith(".compliance") for n in a.workspace_prior.names)
    assert a.workspace_prior.names == b.workspace_prior.names
    assert a.value(pan) == pytest.approx(0.0, abs=1e-12)
    assert a.workspace_prior.kappa == pytest.approx(b.workspace_prior.kappa, rel=1e-6)
    for name in b.workspace_prior.names:  # the same solution, to the solver's tolerance
        assert abs(a.value(name) - b.value(name)) < 1e-2 * b.std[name], name
    assert a.value("shoulder_lift_joint.compliance") == pytest.approx(2e-4, rel=0.2)
    # the unmoved directions of the eigenproblem: kappa as without them
    rng = np.random.default_rng(6)
    c, lam = rng.normal(size=8), np.exp(rng.normal(size=8))
    moved = type2_kappa(c, lam, 0.3)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        assert type2_kappa(np.r_[c, 5.0, -2.0], np.r_[lam, 0.0, -1e-18], 0.3) == pytest.approx(moved, rel=1e-9)


def test_the_report_of_a_compliance_calibration_draws_the_gains(ur5, tmp_path):
    """The parameter plot has a panel per unit (it had lengths and angles only: KeyError 'rad/Nm')."""
    from pincal.cli import main
    from pincal.kinds.pose_set import write_pose_set

    model, truth, _ = ur5
    q = sample_configurations(model, 40, np.random.default_rng(7))
    write_pose_set(tmp_path / "id.csv", simulate_pose_set(model, truth, q, np.random.default_rng(8), 2e-5, 2e-4))
    args = ["calibrate", str(tmp_path / "id.csv"), "--robot", "ur5", "--preset", "compliance", "-q"]
    assert main([*args, "--report", str(tmp_path / "rep")]) == 0
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "| shoulder_lift_joint.compliance | mrad/Nm |" in md
    assert (tmp_path / "rep" / "plots" / "parameters.png").stat().st_size > 10_000


def test_joints_gravity_never_loads_have_no_compliance_and_zero_is_rigid_not_a_concern(ur5):
    """UR5's shoulder pan (vertical) carries no gravity torque; compliances are 1 / stiffness >= 0.

    A compliance at 0 is a rigid joint: named in its own note and flagged ``rigid``, not among
    the bound-limited estimates; one at its upper bound is.
    """
    from pincal.calibration.notes import grouped_notes, rigid_compliances

    model, _, _ = ur5
    ps = model.parameters
    names = [p.name for p in ps if p.kind.value == "compliance"]
    assert "shoulder_pan_joint.compliance" not in names and "shoulder_lift_joint.compliance" in names
    assert all(ps[n].lower == 0.0 and ps[n].upper > 0 for n in names)
    values = ps.nominal.copy()
    values[ps.index("elbow_joint.compliance")] = ps["elbow_joint.compliance"].upper
    hits = ["shoulder_lift_joint.compliance", "elbow_joint.compliance"]
    assert rigid_compliances(ps, values, hits) == ("shoulder_lift_joint.compliance",)
    notes = grouped_notes([], [], ps, (), hits, rigid_compliances(ps, values, hits))
    assert any(n.startswith("1 parameter ended at a bound (elbow_joint.compliance)") for n in notes)
    assert any(n.startswith("1 joint compliance is 0 (shoulder_lift_joint)") for n in notes)


def test_auto_leaves_compliance_out_when_the_outputs_hold_geometry_only(ur5, tmp_path, capsys):
    """With --urdf or --delta auto compares the models a URDF can hold; without, compliance too.

    A compliance result's next step does not point at a URDF as if it were the model, and its
    URDF export says what it leaves out.
    """
    import json

    from pincal.cli import main
    from pincal.kinds.pose_set import write_pose_set

    model, truth, _ = ur5
    q = sample_configurations(model, 60, np.random.default_rng(9))
    write_pose_set(tmp_path / "id.csv", simulate_pose_set(model, truth, q, np.random.default_rng(10), 2e-5, 2e-4))
    base = ["calibrate", str(tmp_path / "id.csv"), "--robot", "ur5", "-q"]
    assert main([*base, "--json", str(tmp_path / "a.json")]) == 0
    doc = json.loads((tmp_path / "a.json").read_text())
    assert doc["preset_choice"]["chosen"] == "compliance" and doc["preset_choice"]["left_out"] == []
    assert main([*base, "--json", str(tmp_path / "b.json"), "--urdf", str(tmp_path / "b.urdf")]) == 0
    choice = json.loads((tmp_path / "b.json").read_text())["preset_choice"]
    assert choice["left_out"] == ["compliance"] and choice["chosen"] != "compliance"
    assert [c["preset"] for c in choice["candidates"]] == ["registration", "offsets", "placements"]
    run = run_calibration(read_pose_set_of(tmp_path / "id.csv"), robot="ur5", preset="compliance")
    assert "the result JSON holds 2 joint compliances" in run.verdict().summary()
    capsys.readouterr()
    assert main([*base[:-1], "--preset", "compliance", "--delta", str(tmp_path / "d.yaml")]) == 0
    err = capsys.readouterr().err
    assert f"the delta {tmp_path / 'd.yaml'} carries the calibrated geometry only" in err


def read_pose_set_of(path):
    from pincal.kinds.pose_set import read_pose_set

    return read_pose_set(path)


def test_a_compliance_result_says_what_its_values_mean_and_older_ones_are_refused(ur5, tmp_path):
    """The JSON defines the compliance model; one without it (the other sign) or out of bounds is refused."""
    from pincal.exceptions import DataError
    from pincal.model.presets import COMPLIANCE_MODEL

    model, truth, _ = ur5
    poses = simulate_pose_set(model, truth, sample_configurations(model, 40, np.random.default_rng(16)))
    run = run_calibration(poses, robot=model.robot, preset="compliance")
    path = write_result(run, tmp_path / "r.json")
    doc = json.loads(path.read_text())
    assert doc["compliance_model"] == COMPLIANCE_MODEL
    rigid = [n for n, p in doc["parameters"].items() if p["rigid"]]
    assert all(
        doc["parameters"][n]["value"] == 0.0 and doc["parameters"][n]["std_note"].startswith("rigid") for n in rigid
    )
    load_result(path)
    old = dict(doc)
    del old["compliance_model"]
    (tmp_path / "old.json").write_text(json.dumps(old))
    with pytest.raises(DataError, match="other sign"):
        load_result(tmp_path / "old.json")
    doc["parameters"]["elbow_joint.compliance"]["value"] = -1e-4
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    with pytest.raises(DataError, match="elbow_joint.compliance = -0.0001 is outside its bounds"):
        load_result(tmp_path / "bad.json")


def test_compensation_settles_at_the_compliance_bound(ur5):
    """Every compliance at its upper bound (1e-2 rad/Nm): the fixed point is slow, not beyond reach."""
    from pincal.compensation.compliance import commands, compliances_of, sag

    model, _, _ = ur5
    values = model.parameters.nominal.copy()
    for p in model.parameters:
        if p.kind.value == "compliance":
            values[model.parameters.index(p.name)] = p.upper
    s = sample_configurations(model, 6, np.random.default_rng(17), margin=0.1)
    comp = compliances_of(model, values)
    q, settled = commands(model, comp, s)
    assert settled.all() and np.abs(q - sag(model, comp, q) - s).max() < 1e-10


def test_the_viewer_scores_a_compliance_result_with_its_sag(ur5):
    """The page's errors after are the calibrated model's, sag included (it showed the geometry's)."""
    from pincal.calibration.identify import errors
    from pincal.outputs.viewer import ViewerScene
    from pincal.outputs.viewer_page import page_data

    model, truth, _ = ur5
    poses = simulate_pose_set(model, truth, sample_configurations(model, 40, np.random.default_rng(18)))
    result = calibrate(model, poses, analysis=AnalysisOptions(tolerance=None))
    scene = ViewerScene.from_model(model, result.nominal, result.values, {"id": poses})
    after = np.array(page_data(scene)["sets"][0]["errors"]["after_mm"]) * 1e-3
    assert np.allclose(after, errors(model, result.values, poses).translation, atol=1e-9)
    assert any("sag under gravity" in n for n in scene.notes)


def test_the_joint_limits_bound_the_commands_not_where_the_joints_sag_to():
    """UR5 elbows commanded at their limits: solves stopped there are solved again with the sag's room.

    Every command is inside the limits, one at a limit is on it, and the errors reported are the
    whole calibrated model's at the commands (an independent prediction).
    """
    from types import SimpleNamespace

    robot = load_robot("ur5")
    model = CalibrationModel(robot, make_preset("compliance", robot))
    ps = model.parameters
    values = ps.nominal.copy()
    for name in ("shoulder_lift_joint.compliance", "elbow_joint.compliance"):
        values[ps.index(name)] = 2e-3
    rng = np.random.default_rng(1)
    q = np.array([robot.random_configuration(rng, 0.2) for _ in range(20)])
    j = robot.joint_names.index("elbow_joint")
    lo, hi = robot.model.lowerPositionLimit[j], robot.model.upperPositionLimit[j]
    q[:, j] = np.where(np.arange(20) % 2, hi, lo)
    comp = compensate(SimpleNamespace(model=model, nominal=ps.nominal, values=values), q)
    assert (comp.q >= robot.model.lowerPositionLimit - 1e-12).all() and (
        comp.q <= robot.model.upperPositionLimit + 1e-12
    ).all()
    R_t, p_t = model.predict(ps.nominal, q)
    R, p = model.predict(values, comp.q)
    assert np.allclose(comp.position_error, np.linalg.norm(p - p_t, axis=1), atol=1e-9)
    limited = [k for k, s in enumerate(comp.status) if s == "at_limit"]
    assert limited and all(min(abs(comp.q[k, j] - lo), abs(comp.q[k, j] - hi)) < 1e-9 for k in limited)
    assert sum(s == "ok" for s in comp.status) >= 12


def test_a_calibration_of_points_is_compensated_on_positions(ur5):
    """Points calibrate no rotation: compensation matches the positions (it followed unmeasured rotations)."""
    model, truth, _ = ur5
    pos = CalibrationModel(model.robot, make_preset("placements", model.robot, position_only=True))
    q = sample_configurations(pos, 40, np.random.default_rng(19))
    points = simulate_pose_set(pos, pos.parameters.nominal, q, np.random.default_rng(20), 2e-5, 0.0, True)
    result = calibrate(pos, points, analysis=AnalysisOptions(tolerance=None))
    assert result.identification[1].rotation is None
    comp = compensate(result, q[:5])
    assert comp.rotation_error is None
    explicit = compensate(result, q[:5], position_only=True)
    assert np.array_equal(comp.q, explicit.q)
