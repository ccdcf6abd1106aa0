"""Compensation: inverse kinematics on the calibrated model, corrected commands, targets and the CLI."""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import assert_close

import pincal
import pincal.calibration.workspace_prior
import pincal.model.configurations
from pincal.calibration.identify import calibrate
from pincal.calibration.result_file import load_result, result_json
from pincal.calibration.results import CalibrationResult
from pincal.cli import main
from pincal.compensation.compensate import STATUSES, compensate, compensation_csv
from pincal.compensation.inverse_kinematics import InverseKinematics
from pincal.compensation.targets import TargetSet, read_targets, targets_csv
from pincal.exceptions import DataError, UsageError
from pincal.geometry.rigid import log3, matrix_to_quat
from pincal.kinds.pose_set import simulate_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.paper_data import PAPER_UPDATED
from pincal.model.presets import offsets_preset, paper_preset
from pincal.simulation.synthetic import perturb_parameters, sample_configurations

ROBOTS = ("linkage", "ur5", "panda")


@dataclass(frozen=True)
class Scenario:
    """A simulated true robot, its calibration from noisy poses and held-out configurations."""

    model: CalibrationModel
    truth: np.ndarray
    result: CalibrationResult
    held_out: np.ndarray


def _scenario(robot) -> Scenario:
    """Linkage: the paper's Table 4 truth; ur5/panda: 1 mm, 10 mrad errors of the offsets preset."""
    ps = paper_preset(robot) if robot.name == "linkage" else offsets_preset(robot)
    model = CalibrationModel(robot, ps)
    rng = np.random.default_rng(1)
    truth = ps.values(PAPER_UPDATED) if robot.name == "linkage" else perturb_parameters(ps, rng, 1e-3, 1e-2)
    noise = {"sigma_t": 5e-5, "sigma_r": 5e-4}
    poses = simulate_pose_set(model, truth, sample_configurations(model, 40, rng), rng, **noise)
    verify = simulate_pose_set(model, truth, sample_configurations(model, 30, rng), rng, prefix="v", **noise)
    result = calibrate(model, poses, verify)
    return Scenario(model, truth, result, sample_configurations(model, 20, rng, margin=0.15))


@pytest.fixture(scope="module")
def scenarios(linkage, ur5, panda):
    logging.getLogger("pincal").setLevel(logging.ERROR)  # bound hits of the paper preset are expected
    try:
        return {r.name: _scenario(r) for r in (linkage, ur5, panda)}
    finally:
        logging.getLogger("pincal").setLevel(logging.NOTSET)


def _errors(model, theta, q, R_t, p_t):
    """Position [m] and rotation [rad] errors of the frame at ``q`` under ``theta`` from the targets."""
    R, p = model.predict(theta, q)
    rot = None if R_t is None else np.linalg.norm(log3(np.transpose(R, (0, 2, 1)) @ R_t), axis=1)
    return np.linalg.norm(p - p_t, axis=1), rot


def _rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


# -- the inverse kinematics ----------------------------------------------------------------------


@pytest.mark.parametrize("name", ROBOTS)
@pytest.mark.parametrize("position_only", [False, True])
def test_ik_jacobian_matches_central_differences(scenarios, name, position_only):
    """dr/dq of the IK residual (mimic expansion, base frame, L-weighted log3) equals central differences."""
    s = scenarios[name]
    ik = InverseKinematics(s.model, s.result.values)
    rng = np.random.default_rng(3)
    for q in s.held_out[:4]:
        R_t, p_t = s.model.predict(s.truth, (q + rng.normal(scale=0.05, size=q.size))[None])
        R = None if position_only else R_t[0]
        r, J = ik.residual(q, p_t[0], R)
        assert J is not None and J.shape == (3 if position_only else 6, q.size)
        h = 1e-6
        fd = np.column_stack(
            [
                (ik.residual(q + h * e, p_t[0], R, False)[0] - ik.residual(q - h * e, p_t[0], R, False)[0]) / (2 * h)
                for e in np.eye(q.size)
            ]
        )
        assert_close(J, fd, atol=1e-8, what=f"{name} IK Jacobian")


@pytest.mark.parametrize("name", ROBOTS)
def test_ik_frame_is_the_calibration_models_prediction(scenarios, name):
    """The IK's frame at ``q`` is ``CalibrationModel.predict(theta, q)`` (twin, mimic joints, base)."""
    s = scenarios[name]
    ik = InverseKinematics(s.model, s.truth)
    R, p = ik.poses(s.held_out)
    R_ref, p_ref = s.model.predict(s.truth, s.held_out)
    assert_close(p, p_ref, atol=1e-12, what="position")
    assert_close(R, R_ref, atol=1e-12, what="rotation")


# -- corrected commands ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", ROBOTS)
def test_identity_calibration_returns_the_input_unchanged(scenarios, name):
    """Nominal = calibrated: every configuration comes back bit for bit, ok, in 0 iterations."""
    s = scenarios[name]
    identity = SimpleNamespace(model=s.model, nominal=s.result.nominal, values=s.result.nominal)
    comp = compensate(identity, configurations=s.held_out)
    assert np.array_equal(comp.q, s.held_out)
    assert set(comp.status) == {"ok"} and not comp.iterations.any() and not comp.position_error.any()
    R, p = s.model.predict(s.result.nominal, s.held_out)
    targets = TargetSet(comp.labels, p, matrix_to_quat(R), s.model.robot.joint_names, s.held_out)
    comp = compensate(identity, poses=targets)
    assert np.array_equal(comp.q, comp.start) and not comp.iterations.any()
    assert_close(comp.filtered_position, p, atol=1e-9, what="filtered = target")


@pytest.mark.parametrize("name", ("ur5", "panda"))
def test_compensated_configurations_reach_nominal_poses_to_the_calibration_accuracy(scenarios, name):
    """Under the truth, compensated commands land within the verification RMS; nominal ones are far off."""
    s = scenarios[name]
    comp = compensate(s.result, configurations=s.held_out)
    R_t, p_t = s.model.predict(s.result.nominal, s.held_out)
    assert_close(comp.target_position, p_t, atol=1e-12, what="the nominal pose is what the user meant")
    assert comp.status.count("ok") >= 18, comp.summary()
    ok = np.array(comp.status) == "ok"
    e_nom = _errors(s.model, s.truth, s.held_out, R_t, p_t)
    e_comp = _errors(s.model, s.truth, comp.q, R_t, p_t)
    after = s.result.verification[1]
    assert _rms(e_comp[0][ok]) < after.rms_translation < 0.1 * _rms(e_nom[0])
    assert _rms(e_comp[1][ok]) < after.rms_rotation < 0.1 * _rms(e_nom[1])


def test_linkage_compensation_reaches_its_positions_and_poses_it_can_take(scenarios):
    """Linkage (4 joints): nominal positions are reached where the true robot can, and full poses it takes.

    Positions within ~10 mm of the nominal reach lie outside the true robot's (Table 4 shortens
    a2 and adds a3): those are reported, and no other start reaches them closer.
    """
    s = scenarios["linkage"]
    after = s.result.verification[1]
    comp = compensate(s.result, configurations=s.held_out, position_only=True)
    _, p_t = s.model.predict(s.result.nominal, s.held_out)
    ok = np.array(comp.status) == "ok"
    assert ok.sum() >= 15 and comp.rotation_error is None
    e_nom, _ = _errors(s.model, s.truth, s.held_out, None, p_t)
    e_comp, _ = _errors(s.model, s.truth, comp.q, None, p_t)
    assert _rms(e_comp[ok]) < after.rms_translation < 0.01 * _rms(e_nom)
    ik = InverseKinematics(s.model, s.result.values)
    starts = np.random.default_rng(0).uniform(ik.lower, ik.upper, size=(20, 4))
    for i in np.flatnonzero(~ok):
        closest = min(ik.solve(q0, p_t[i]).position_error for q0 in starts)
        assert closest > comp.position_error[i] - 1e-9 > comp.position_tolerance
    R, p = s.model.predict(s.truth, s.held_out)  # poses the true robot takes, with their branch
    targets = TargetSet(comp.labels, p, matrix_to_quat(R), s.model.robot.joint_names, s.held_out)
    comp = compensate(s.result, poses=targets)
    e_nom = _errors(s.model, s.truth, comp.start, R, p)
    e_comp = _errors(s.model, s.truth, comp.q, R, p)
    assert _rms(e_comp[0]) < after.rms_translation < 0.01 * _rms(e_nom[0])
    assert _rms(e_comp[1]) < after.rms_rotation < 0.1 * _rms(e_nom[1])


def test_linkage_full_poses_it_cannot_take_are_reported(scenarios):
    """A 4-joint robot cannot take the nominal orientations under the truth: closest pose, not_reached."""
    s = scenarios["linkage"]
    comp = compensate(s.result, configurations=s.held_out)
    assert "not_reached" in comp.status and comp.rotation_error is not None
    bad = np.array(comp.status) == "not_reached"
    assert "closest pose: 4 joints cannot set a 6-D pose" in {comp.notes[i] for i in np.flatnonzero(bad)}
    assert np.all(
        (comp.position_error[bad] > comp.position_tolerance) | (comp.rotation_error[bad] > comp.rotation_tolerance)
    )
    # the least-squares closest pose: the gradient of |r|^2 vanishes (no joint is on a limit)
    ik = InverseKinematics(s.model, s.result.values)
    for i in np.flatnonzero(bad)[:3]:
        r, J = ik.residual(comp.q[i], comp.target_position[i], comp.target_rotation[i])
        assert np.linalg.norm(J.T @ r) < 1e-5 * np.linalg.norm(J) * np.linalg.norm(r)


def test_filtered_targets_map_back_to_the_corrected_configurations(scenarios):
    """The controller's nominal IK of a filtered target, from the corrected configuration, returns it."""
    s = scenarios["ur5"]
    R, p = s.model.predict(s.truth, s.held_out[:6])
    comp = compensate(s.result, poses=TargetSet(tuple("abcdef"), p, matrix_to_quat(R)))
    nominal = InverseKinematics(s.model, s.result.nominal)
    for i in range(6):
        sol = nominal.solve(comp.q[i], comp.filtered_position[i], comp.filtered_rotation[i])
        assert sol.iterations == 0 or np.abs(sol.q - comp.q[i]).max() < 1e-9
        assert sol.position_error < 1e-12


def test_unreachable_targets_are_reported_by_row(scenarios, caplog):
    """A target 5 m away and one inside the workspace: the first fails by name, the second is ok."""
    s = scenarios["ur5"]
    R, p = s.model.predict(s.truth, s.held_out[:2])
    p = p.copy()
    p[0] += [5.0, 0.0, 0.0]
    with caplog.at_level(logging.WARNING, logger="pincal"):
        comp = compensate(s.result, poses=TargetSet(("far", "inside"), p, matrix_to_quat(R)))
    assert comp.status == ("not_reached", "ok") and comp.failed == ("far",)
    assert comp.position_error[0] > 3.0 and "near-singular configuration" in comp.notes[0]
    assert "target 1 (far): not_reached" in caplog.text and "inside" not in caplog.text


def test_targets_outside_the_joint_limits_are_reported(linkage):
    """Linkage j2 in [-0.8, 0.8]: a configuration at j2 = 1 is outside_limits, its pose at_limit."""
    model = CalibrationModel(linkage, paper_preset(linkage))
    identity = SimpleNamespace(model=model, nominal=model.parameters.nominal, values=model.parameters.nominal)
    q = np.array([[0.1, 1.0, 0.2, 0.3], [0.1, 0.5, 0.2, 0.3]])
    comp = compensate(identity, configurations=q)
    assert comp.status == ("outside_limits", "ok")
    assert "j2 = 1 above its upper limit 0.8" in comp.notes[0]
    assert comp.q[0, 1] == 0.8  # the command written stays inside the limits
    _, p = model.predict(model.parameters.nominal, q)
    seeds = np.array([[0.1, 0.7, 0.2, 0.3], [0.1, 0.5, 0.2, 0.3]])
    comp = compensate(identity, poses=TargetSet(("beyond", "inside"), p, None, linkage.joint_names, seeds))
    assert comp.status == ("at_limit", "ok") and "j2 = 0.8 at its upper limit 0.8" in comp.notes[0]


def test_compensate_rejects_bad_calls(scenarios):
    """Neither or both inputs, a tolerance <= 0, joints of another robot, no result: one-line errors."""
    s = scenarios["ur5"]
    with pytest.raises(UsageError, match="either configurations"):
        compensate(s.result)
    with pytest.raises(UsageError, match="either configurations"):
        compensate(s.result, configurations=s.held_out, poses=TargetSet(("a",), np.zeros((1, 3))))
    with pytest.raises(UsageError, match="position tolerance must be a finite number > 0"):
        compensate(s.result, configurations=s.held_out, position_tolerance=0.0)
    with pytest.raises(DataError, match=r"expected \(n, 6\)"):
        compensate(s.result, configurations=np.zeros((2, 4)))
    bad_starts = TargetSet(("a",), np.zeros((1, 3)), None, ("j1", "j2"), np.zeros((1, 2)))
    with pytest.raises(DataError, match="target columns j1, j2 are not the joints of robot ur5"):
        compensate(s.result, poses=bad_starts)
    with pytest.raises(UsageError, match="poses must be a TargetSet, a PoseSet or a targets CSV path"):
        compensate(s.result, poses=np.zeros((2, 3)))
    with pytest.raises(UsageError, match="without .values"):
        compensate(SimpleNamespace(model=s.model, nominal=s.result.nominal), configurations=s.held_out)


# -- files -----------------------------------------------------------------------------------------


def test_targets_round_trip_and_pose_sets_are_targets(tmp_path, pose_file):
    """targets_csv -> read_targets gives the same targets; a pose set reads as targets with starts."""
    rng = np.random.default_rng(0)
    quat = rng.normal(size=(3, 4))
    quat /= np.linalg.norm(quat, axis=1)[:, None]
    t = TargetSet(("a", "b", "c"), rng.normal(size=(3, 3)), quat, ("j1", "j2"), rng.normal(size=(3, 2)))
    path = tmp_path / "t.csv"
    path.write_text(targets_csv(t))
    back = read_targets(path)
    assert back.labels == t.labels and back.joint_names == t.joint_names
    assert np.array_equal(back.position, t.position) and np.array_equal(back.seeds, t.seeds)
    assert_close(back.quaternion, t.quaternion, atol=1e-15)
    poses = read_targets(pose_file)
    assert poses.joint_names == ("j1", "j2", "j4", "j5") and not poses.position_only
    same = TargetSet.from_pose_set(pincal.read_pose_set(pose_file))
    assert same.labels == poses.labels and np.array_equal(same.seeds, poses.seeds)
    assert_close(same.quaternion, poses.quaternion, atol=1e-15)


@pytest.mark.parametrize(
    "text,message",
    [
        ("label,x,y,z\na,1,2,3\n", "first column must be 'config'"),
        ("config,x,y\na,1,2\n", "missing columns z: expected config,x,y,z (positions) or"),
        ("config,x,y,z,qx,qy,qw\na,1,2,3,0,0,1\n", "missing columns qz: expected"),
        ("config,x,y,z,x\na,1,2,3,4\n", "duplicated columns x"),
        ("config,x,y,z\na,1,2,3\nb,1,two,3\n", "row 3, column y: 'two' is not a number"),
        ("config,x,y,z\na,1,2,3\na,1,2,3\n", "duplicated configuration label 'a'"),
        ("config,x,y,z,qx,qy,qz,qw\na,1,2,3,0,0,0,2\n", "row 2: quaternion norm 2.000000 is far from 1"),
        ("config,x,y,z\na,1,2\n", "row 2 has 3 fields, the header has 4"),
        ("config,x,y,z\n", "no targets after the header"),
    ],
)
def test_targets_reader_errors(tmp_path, text, message):
    """Each bad targets file is one DataError naming the file, the row and the column."""
    path = tmp_path / "t.csv"
    path.write_text(text)
    with pytest.raises(DataError) as exc:
        read_targets(path)
    assert message in str(exc.value) and str(path) in str(exc.value)


@pytest.fixture(scope="module")
def result_file(scenarios, tmp_path_factory):
    path = tmp_path_factory.mktemp("compensate") / "ur5.json"
    path.write_text(result_json(scenarios["ur5"].result, robot_spec="ur5", preset_spec="offsets"))
    return path


def test_loaded_result_and_calibration_result_give_the_same_commands(scenarios, result_file):
    """pincal.compensate takes a CalibrationResult, load_result's result or the JSON path alike."""
    s = scenarios["ur5"]
    a = pincal.compensate(s.result, configurations=s.held_out[:5])
    b = pincal.compensate(load_result(result_file), configurations=s.held_out[:5])
    c = pincal.compensate(str(result_file), configurations=s.held_out[:5])
    assert_close(b.q, a.q, atol=1e-12, what="loaded")
    assert np.array_equal(b.q, c.q)


def test_cli_output_follows_the_contract_and_round_trips(scenarios, result_file, tmp_path, capsys):
    """The output is the configurations CSV plus the DESIGN columns, read back by both readers; '-' is stdout."""
    s = scenarios["ur5"]
    joints = s.model.robot.joint_names
    program = tmp_path / "program.csv"
    program.write_text(
        pincal.model.configurations.configurations_csv(
            pincal.model.configurations.ConfigurationSet.of(joints, s.held_out)
        )
    )
    out = tmp_path / "corrected.csv"
    assert main(["compensate", str(result_file), "--joints", str(program), "-o", str(out), "--check"]) == 0
    assert "compensated 20 configurations: 20 ok" in capsys.readouterr().out
    header = out.read_text().splitlines()[0].split(",")
    assert header == ["config", *joints, "position_error_m", "rotation_error_rad", "iterations", "status"]
    expected = pincal.compensate(load_result(result_file), configurations=s.held_out)
    for read in (
        pincal.model.configurations.read_configurations(out, joints),
        pincal.model.configurations.read_configurations(out),
    ):
        assert read.labels == expected.labels and read.joint_names == joints
        assert np.array_equal(read.q, expected.q)
    assert np.array_equal(pincal.calibration.workspace_prior.read_configurations(out, joints), expected.q)
    R, p = s.model.predict(s.truth, s.held_out[:3])
    targets = tmp_path / "targets.csv"
    targets.write_text(targets_csv(TargetSet(("t1", "t2", "t3"), p, matrix_to_quat(R))))
    assert main(["compensate", str(result_file), "--poses", str(targets), "-o", str(out), "-q"]) == 0
    text = out.read_text()
    assert text.splitlines()[0].endswith("iterations,status,fx,fy,fz,fqx,fqy,fqz,fqw")
    assert pincal.model.configurations.read_configurations(out).labels == ("t1", "t2", "t3")
    assert text == compensation_csv(pincal.compensate(load_result(result_file), poses=targets))
    capsys.readouterr()
    assert main(["compensate", str(result_file), "--poses", str(targets), "-o", "-"]) == 0
    captured = capsys.readouterr()
    assert captured.out == text and "compensated 3 Cartesian targets: 3 ok" in captured.err


def test_cli_check_exit_status_and_errors(scenarios, result_file, tmp_path, capsys):
    """--check exits 3 on a target not reached (named on stderr); usage errors 2, data errors 1."""
    s = scenarios["ur5"]
    _, p = s.model.predict(s.truth, s.held_out[:2])
    p = p + [[4.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
    targets = tmp_path / "targets.csv"
    targets.write_text(targets_csv(TargetSet(("far", "near"), p)))
    out = tmp_path / "out.csv"
    args = ["compensate", str(result_file), "--poses", str(targets), "-o", str(out)]
    assert main(args) == 0
    assert main([*args, "--check"]) == 3
    err = capsys.readouterr().err
    assert "target 1 (far): not_reached" in err
    lines = out.read_text().splitlines()
    assert lines[1].split(",")[10] == "not_reached" and lines[2].split(",")[10] == "ok"
    assert ",fqx" not in lines[0]  # position-only targets: position-only filtered targets
    assert main(["compensate", str(result_file), "-o", str(out)]) == 2
    assert "one of the arguments --joints --poses is required" in capsys.readouterr().err
    assert main(["compensate", str(result_file), "--poses", str(targets), "-o", str(targets)]) == 2
    assert "refusing to overwrite input" in capsys.readouterr().err
    bad = tmp_path / "bad.csv"
    bad.write_text("config,shoulder_pan_joint\na,0.1\n")
    assert main(["compensate", str(result_file), "--joints", str(bad), "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert "missing joint columns shoulder_lift_joint" in err and str(bad) in err


def test_statuses_are_documented():
    """Every status the code can write has a meaning in STATUSES and in the CLI's help."""
    from pincal.cli.compensate import EPILOG

    assert set(STATUSES) == {"ok", "not_reached", "at_limit", "outside_limits"}
    assert all(s in EPILOG for s in STATUSES)


@pytest.mark.parametrize("name,index,position_only", [("panda", 162, True), ("ur5", 279, False)])
def test_long_solves_stay_well_conditioned(scenarios, name, index, position_only):
    """Far-start solves that drove the damping to 1e-17 of J^T J raise no ill-conditioning warning.

    J^T J is singular for the panda's 7 joints and a position; the damping floor keeps it invertible.
    """
    s = scenarios[name]
    rng = np.random.default_rng(11)
    q = sample_configurations(s.model, 600, rng, 0.0)
    starts = sample_configurations(s.model, 600, rng, 0.0)
    R, p = s.model.predict(s.truth, q[index : index + 1])
    ik = InverseKinematics(s.model, s.result.nominal)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # scipy's LinAlgWarning
        sol = ik.solve(starts[index], p[0], None if position_only else R[0])
    assert np.isfinite(sol.q).all()


@pytest.mark.parametrize("name,position_only", [("linkage", True), ("panda", False)])
def test_redundant_targets_stay_near_their_start(scenarios, name, position_only):
    """More joints than target rows: the corrected command is a reachable one near the nominal one."""
    s = scenarios[name]
    q = sample_configurations(s.model, 60, np.random.default_rng(7), margin=0.05)
    comp = compensate(s.result, configurations=q, position_only=position_only)
    ok = np.array(comp.status) == "ok"
    assert ok.sum() >= 50
    assert np.median(np.abs(comp.q - q)[ok]) < 0.05  # no drift along the self-motion


def test_command_line_defaults_are_the_librarys():
    """The command's default tolerances and iteration cap are the library's."""
    import importlib

    cli = importlib.import_module("pincal.cli.compensate")
    lib = importlib.import_module("pincal.compensation.compensate")  # the module (pincal.compensate is the function)

    assert (cli.POSITION_TOLERANCE, cli.ROTATION_TOLERANCE, cli.MAX_ITERATIONS) == (
        lib.POSITION_TOLERANCE,
        lib.ROTATION_TOLERANCE,
        lib.MAX_ITERATIONS,
    )


def _loop_and_batch(scenario, q, position_only):
    """The one-target solver per configuration, and the batch, on the nominal poses of ``q``."""
    from pincal.compensation.batch import solve_batch

    nominal = InverseKinematics(scenario.model, scenario.result.nominal)
    calibrated = InverseKinematics(scenario.model, scenario.result.values)
    R_t, p_t = nominal.poses(q)
    aim = None if position_only else R_t
    loop = [calibrated.solve(q[i], p_t[i], None if aim is None else aim[i]) for i in range(len(q))]
    return loop, solve_batch(calibrated, q, p_t, aim)


@pytest.mark.parametrize("position_only", [False, True])
@pytest.mark.parametrize("name", ROBOTS)
def test_batched_compensation_equals_the_loop(scenarios, name, position_only):
    """solve_batch gives each target what InverseKinematics.solve gives it: q to 1e-9, the same steps and flags.

    Configurations over the whole joint range, limits included (the active-set steps), on every
    robot. A redundant target (more joints than rows: the panda, or any robot for a position)
    has a self-motion that only rounding divided by the damping moves: there q agrees to 1e-8.
    A target the solver approaches only asymptotically (near a singularity) is compared on its
    remaining error and flags alone.
    """
    s = scenarios[name]
    robot = s.model.robot
    rng = np.random.default_rng(7)
    q = np.vstack([s.held_out, robot.random_configuration(rng, 0.0, size=60)])
    loop, batch = _loop_and_batch(s, q, position_only)
    regular = np.array([sol.converged and not sol.singular and sol.iterations < 15 for sol in loop])
    assert regular.sum() >= 40
    q_loop = np.array([sol.q for sol in loop])
    redundant = robot.nq > (3 if position_only else 6)
    assert np.abs(q_loop - batch.q)[regular].max() <= (1e-8 if redundant else 1e-9)
    assert np.array_equal(np.array([sol.iterations for sol in loop])[regular], batch.iterations[regular])
    assert [sol.converged for sol in loop] == batch.converged.tolist()
    assert [sol.at_limit for sol in loop] == list(batch.at_limit)
    assert np.abs(np.array([sol.position_error for sol in loop]) - batch.position_error).max() <= 1e-9
    if not position_only:
        assert batch.rotation_error is not None
        assert np.abs(np.array([sol.rotation_error for sol in loop]) - batch.rotation_error).max() <= 1e-9


def test_batched_log3_and_jlog3_are_exact():
    """The batch's log3 is Pinocchio's, its Jlog3 the inverse of Jexp3, to 1e-12 from 1e-9 rad to pi.

    (Pinocchio's own Jlog3 loses ~1e-9 between 1e-4 and 1e-3 rad to cancellation; the batch uses
    the Taylor series there.)
    """
    import pinocchio as pin

    from pincal.compensation.batch import log3_jlog3

    rng = np.random.default_rng(3)
    axes = rng.normal(size=(400, 3))
    axes /= np.linalg.norm(axes, axis=1)[:, None]
    angles = np.concatenate([np.geomspace(1e-9, 1.0, 200), np.linspace(1.0, np.pi - 1e-7, 200)])
    R = np.array([pin.exp3(a * w) for a, w in zip(angles, axes, strict=True)])
    w, J = log3_jlog3(R)
    for k in range(len(R)):
        assert_close(w[k], pin.log3(R[k]), atol=1e-12)
        assert_close(J[k], np.linalg.inv(pin.Jexp3(pin.log3(R[k]))), atol=1e-12 * max(1.0, np.abs(J[k]).max()))


@pytest.mark.parametrize("n", [4, 6, 7])
def test_batched_bounded_steps_are_the_solvers_to_the_bit(n):
    """bounded_steps gives every target the solver's ``_bounded_step``, bit for bit, active sets and crossings included.

    Targets on and near the box, steps that cross one bound then another (several passes), mixed
    in one batch so that the passes group targets with different free sets.
    """
    from pincal.compensation.batch import bounded_steps
    from pincal.estimation.solvers import _bounded_step

    rng = np.random.default_rng(11 + n)
    k = 400
    M = rng.normal(size=(k, n + 2, n))
    A = np.transpose(M, (0, 2, 1)) @ M
    g = rng.normal(scale=3.0, size=(k, n))
    mu = 10.0 ** rng.uniform(-6, 1, size=k)
    lo, hi = -np.ones(n), np.ones(n)
    z = rng.uniform(-1.0, 1.0, size=(k, n))
    z[rng.random((k, n)) < 0.2] = 1.0
    z[rng.random((k, n)) < 0.2] = -1.0
    active = ((z <= lo) & (g > 0)) | ((z >= hi) & (g < 0))
    v = bounded_steps(A, g, mu, z, lo, hi, active)
    ref = np.array([_bounded_step(A[i], g[i], float(mu[i]), z[i], lo, hi, active[i]) for i in range(k)])
    crossing = (z + np.linalg.solve(A + mu[:, None, None] * np.eye(n), -g[:, :, None])[:, :, 0] > hi).any(axis=1)
    assert crossing.sum() > 50 and active.any(axis=1).sum() > 50  # the test exercises the passes
    assert np.array_equal(v, ref)


def test_frame_jacobian_updates_the_frame_placement(scenarios):
    """The batch reads ``data.oMf`` after ``computeFrameJacobian`` alone: the placement updateFramePlacement gives."""
    import pinocchio as pin

    for s in scenarios.values():
        ik = InverseKinematics(s.model, s.result.values)
        model, fid = ik._model, ik._fid
        d1, d2 = model.createData(), model.createData()
        E, c = ik._E, ik._c
        for q in s.model.robot.random_configuration(np.random.default_rng(2), 0.0, size=20):
            x = E @ q + c
            pin.computeFrameJacobian(model, d1, x, fid, pin.LOCAL_WORLD_ALIGNED)
            pin.forwardKinematics(model, d2, x)
            assert np.array_equal(d1.oMf[fid].homogeneous, pin.updateFramePlacement(model, d2, fid).homogeneous)


def test_compensation_csv_labels_read_back_as_given(scenarios):
    """Labels with commas, quotes, line breaks, a carriage return or nothing read back with the csv module as given."""
    import csv
    import io

    s = scenarios["ur5"]
    labels = ("a,b", 'say "hi"', "two\nlines", "cr\rhere", "", "plain", "crlf\r\nend", " spaced ")
    q = s.model.robot.random_configuration(np.random.default_rng(4), 0.2, size=len(labels))
    cs = pincal.model.configurations.ConfigurationSet(s.model.robot.joint_names, labels, q)
    comp = compensate(s.result, configurations=cs)
    rows = list(csv.reader(io.StringIO(compensation_csv(comp), newline="")))
    assert [r[0] for r in rows[1:]] == list(labels)
    assert all(len(r) == len(rows[0]) for r in rows)
    assert [float(r[1]) for r in rows[1:]] == [float(v) for v in comp.q[:, 0]]  # the numbers round-trip


def test_commands_in_degrees_are_said(scenarios, caplog):
    """Revolute commands beyond 2 pi (a file in degrees) get a warning naming the first one; radians get none."""
    s = scenarios["ur5"]
    q = np.radians([[90.0, -90.0, 120.0, -90.0, 90.0, 0.0], [10.0, -20.0, 30.0, -40.0, 50.0, 0.0]])
    with caplog.at_level(logging.WARNING, logger="pincal"):
        compensate(s.result, configurations=q)
    assert not [r for r in caplog.records if "look like degrees" in r.getMessage()]
    with caplog.at_level(logging.WARNING, logger="pincal"):
        comp = compensate(s.result, configurations=np.degrees(q))
    said = [r.getMessage() for r in caplog.records if "look like degrees" in r.getMessage()]
    assert len(said) == 1 and "configuration 1, joint shoulder_pan_joint: 90 rad; 10 commands" in said[0]
    assert comp.summary().startswith("compensated 2 configurations: ")
    one = compensate(s.result, configurations=q[:1])
    assert one.summary().startswith("compensated 1 configuration: ")
