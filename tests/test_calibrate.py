"""Identification: recovery, identifiability handling, uncertainty, solvers."""

from __future__ import annotations

import logging
import re

import numpy as np
import pytest
from conftest import assert_close
from hypothesis import given, settings
from hypothesis import strategies as st

from pincal.calibration.identify import calibrate
from pincal.calibration.result_file import result_to_dict
from pincal.estimation.identifiability import analyse
from pincal.estimation.options import AnalysisOptions, SolverOptions
from pincal.exceptions import DataError, IdentifiabilityError, UsageError
from pincal.kinds.pose_block import evaluate_poses
from pincal.kinds.pose_set import read_pose_set, simulate_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.paper_data import PAPER_UPDATED
from pincal.model.presets import make_preset, paper_preset
from pincal.simulation.synthetic import sample_configurations


@pytest.fixture(scope="module")
def paper_model(linkage):
    return CalibrationModel(linkage, paper_preset(linkage))


@pytest.mark.parametrize("method", ["lm", "trf"])
def test_paper_noise_free_recovery(paper_model, method):
    """Noise-free data from Table 4's Updated values: identifiable parameters to 1e-8, residual < 1e-9 m."""
    rng = np.random.default_rng(1)
    ps = paper_model.parameters
    q = sample_configurations(paper_model, 60, rng)
    ident = analyse(
        evaluate_poses(paper_model, ps.nominal, simulate_pose_set(paper_model, ps.nominal, q), kinematic=True).jacobian[
            :, ps.free_mask
        ],
        ps,
        paper_model.length,
        60,
    )
    # The dependent parameters (one of dtheta1 ~ base rotation about z0, and d3p ~ Z) stay at
    # nominal in the truth, so that the identifiable ones have a unique true value.
    truth = ps.values({k: v for k, v in PAPER_UPDATED.items() if k not in ident.fixed})
    poses = simulate_pose_set(paper_model, truth, q)
    res = calibrate(paper_model, poses, solver=SolverOptions(method=method))
    assert res.solver.converged
    assert len(res.identifiability.fixed) == 2 and "d3p" in res.identifiability.fixed
    assert set(res.identifiability.fixed) == set(ident.fixed)
    # trf is an interior method: with a2 and a4 exactly on their bounds in the truth it stops
    # a few nm short; the default (LM with an active set) reaches 1e-9 m and 1e-8.
    tol_r, tol_p = (1e-9, 1e-8) if method == "lm" else (2e-8, 2e-7)
    assert res.identification[1].rms_translation < tol_r
    for name in res.identifiability.identifiable:
        assert abs(res.value(name) - truth[ps.index(name)]) < tol_p, name
    # a2 and a4 moved by exactly their 10 mm bound in the paper: flagged
    assert set(res.at_bound) == {"a2", "a4"}


def test_paper_fits_updated_values_to_noise_floor(paper_model):
    """With the paper's own Updated values (dtheta1, d3p included) and bounds, the fit reaches the noise floor."""
    rng = np.random.default_rng(2)
    truth = paper_model.parameters.values(PAPER_UPDATED)
    q = sample_configurations(paper_model, 60, rng)
    exact = calibrate(paper_model, simulate_pose_set(paper_model, truth, q))
    assert exact.identification[1].rms_translation < 1e-9  # reachable despite the fixed ones
    sigma = 0.35e-3
    noisy = simulate_pose_set(paper_model, truth, q, rng, sigma, 0.0)
    res = calibrate(paper_model, noisy)
    floor = sigma * np.sqrt(3 * (1 - 18 / 360))  # E|e|^2 after fitting 18 of 360 rows
    assert res.identification[1].rms_translation < 1.15 * floor
    assert res.identification[1].rms_translation > 0.85 * floor


def test_ur5_placements_noise_free_recovery(ur5):
    """ur5 with full 6-D placements: identifiable parameters to 1e-8, residual < 1e-9 m."""
    ps = make_preset("placements", ur5)
    model = CalibrationModel(ur5, ps)
    rng = np.random.default_rng(4)
    q = sample_configurations(model, 40, rng)
    ev = evaluate_poses(model, ps.nominal, simulate_pose_set(model, ps.nominal, q), kinematic=True)
    ident = analyse(ev.jacobian, ps, model.length, 40)
    assert ident.rank < len(ps)  # placements are heavily redundant
    truth = ps.nominal.copy()
    for name in ident.identifiable:
        truth[ps.index(name)] += rng.normal(scale=0.005)
    poses = simulate_pose_set(model, truth, q)
    res = calibrate(model, poses)
    assert res.solver.converged
    assert set(res.identifiability.fixed) == set(ident.fixed)
    assert res.identification[1].rms_translation < 1e-9
    err = max(abs(res.value(n) - truth[ps.index(n)]) for n in ident.identifiable)
    assert err < 1e-8


def test_predictions_invariant_to_choice_of_fixed(paper_model, linkage):
    """Fixing another member of each dependent group changes the parameters, not the predictions."""
    rng = np.random.default_rng(8)
    ps = paper_model.parameters
    wide = ps.with_bounds(1.0, 3.0, {p.kind for p in ps})
    truth = ps.values(PAPER_UPDATED)
    poses = simulate_pose_set(paper_model, truth, sample_configurations(paper_model, 40, rng), rng, 0.3e-3, 3e-3)
    verify = simulate_pose_set(paper_model, truth, sample_configurations(paper_model, 20, rng))
    a = calibrate(CalibrationModel(linkage, wide), poses)
    groups = a.identifiability.groups
    assert len(groups) == 2
    alternative = [g[-1] for g in groups]  # another member of each group
    assert not set(alternative) & set(a.identifiability.fixed)
    b = calibrate(CalibrationModel(linkage, wide.with_free(alternative, False)), poses)
    assert not b.identifiability.deficient
    assert max(abs(a.value(n) - b.value(n)) for n in alternative) > 1e-4  # parameters differ
    Ra, pa = a.model.predict(a.values, verify.q)
    Rb, pb = b.model.predict(b.values, verify.q)
    assert_close(pa, pb, atol=1e-9, what="predictions with different fixed parameters")
    assert_close(Ra, Rb, atol=1e-9)


def test_uncertainty_coverage(paper_model, linkage):
    """Identified parameters lie within 3 reported std of the truth in >= 95 % of seeded trials."""
    ps = paper_model.parameters.with_bounds(1.0, 3.0, {p.kind for p in paper_model.parameters})
    model = CalibrationModel(linkage, ps)
    truth = ps.values(PAPER_UPDATED)
    truth[ps.index("Y")] = ps["Y"].nominal  # the members fixed by the analysis stay nominal
    truth[ps.index("d3p")] = 0.0
    inside = total = 0
    for seed in range(20):
        rng = np.random.default_rng(100 + seed)
        q = sample_configurations(model, 60, rng)
        poses = simulate_pose_set(model, truth, q, rng, 0.35e-3, 3.5e-3)
        res = calibrate(model, poses)
        for name, std in res.std.items():
            total += 1
            inside += abs(res.value(name) - truth[ps.index(name)]) <= 3 * std
    assert total == 20 * 18
    assert inside / total >= 0.95, inside / total


def test_strict_refuses_rank_deficiency(paper_model):
    """--strict refuses a rank-deficient set and names the groups."""
    rng = np.random.default_rng(3)
    poses = simulate_pose_set(paper_model, paper_model.parameters.nominal, sample_configurations(paper_model, 30, rng))
    with pytest.raises(IdentifiabilityError, match="d3p, Z"):
        calibrate(paper_model, poses, analysis=AnalysisOptions(strict=True))


def test_rank_deficiency_warns_with_names(paper_model, caplog):
    """The default fixes a minimal set and warns, naming each parameter and its group."""
    rng = np.random.default_rng(3)
    poses = simulate_pose_set(paper_model, paper_model.parameters.nominal, sample_configurations(paper_model, 30, rng))
    with caplog.at_level(logging.DEBUG, logger="pincal"):
        res = calibrate(paper_model, poses)
    warned = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warned) == 1 and re.match(r"2 parameters \(\S+, \S+\) fixed at their nominal values", warned[0])
    assert "d3p" in warned[0] and "2 trade off with the base or tool frame" in warned[0]
    assert re.search(r"fixed d3p .*dependent group: d3p, Z\)", caplog.text)  # the single note, at DEBUG
    assert sum("fixed d3p" in w for w in res.warnings) == 1
    d = result_to_dict(res)
    assert d["parameters"]["d3p"]["identifiable"] is False
    assert d["parameters"]["d3p"]["std"] is None
    assert ["d3p", "Z"] in d["identifiability"]["dependent_groups"]


def test_robust_loss_resists_outliers(paper_model):
    """A soft-L1 loss keeps the fit on the inliers when a few poses are gross outliers; so does the default."""
    rng = np.random.default_rng(9)
    truth = paper_model.parameters.values(PAPER_UPDATED)
    q = sample_configurations(paper_model, 60, rng)
    poses = simulate_pose_set(paper_model, truth, q, rng, 0.2e-3, 2e-3)
    pos = np.array(poses.position)
    pos[:4] += 0.05  # 50 mm outliers
    from pincal.kinds.pose_set import PoseSet

    bad = PoseSet(poses.joint_names, poses.labels, poses.q, pos, poses.quaternion)
    clean = simulate_pose_set(paper_model, truth, sample_configurations(paper_model, 30, rng))
    plain = calibrate(paper_model, bad, clean, solver=SolverOptions(loss="linear"))
    robust = calibrate(paper_model, bad, clean, solver=SolverOptions(loss="soft_l1", f_scale=1e-3))
    default = calibrate(paper_model, bad, clean)  # loss auto: the outliers found, the Cauchy loss at their scale
    assert robust.verification[1].rms_translation < 0.5 * plain.verification[1].rms_translation
    assert default.verification[1].rms_translation < 0.5 * plain.verification[1].rms_translation
    assert len(default.outliers.found) == 4 and default.outliers.robust == "cauchy"
    with pytest.raises(UsageError, match="needs method 'trf'"):
        calibrate(paper_model, bad, solver=SolverOptions(method="lm", loss="huber"))


def test_iteration_cap_is_not_convergence(paper_model):
    """A solve stopped by its iteration cap reports converged = False."""
    rng = np.random.default_rng(10)
    truth = paper_model.parameters.values(PAPER_UPDATED)
    poses = simulate_pose_set(paper_model, truth, sample_configurations(paper_model, 30, rng), rng, 1e-3, 1e-2)
    for method in ("lm", "trf"):
        res = calibrate(paper_model, poses, solver=SolverOptions(method=method, max_iterations=2))
        assert not res.solver.converged
        assert any("did not converge" in w for w in res.warnings)


def test_toml_parameter_set_with_priors(tmp_path, ur5):
    """A TOML file frees a subset, sets bounds and priors; priors pull unobservable values."""
    from pincal.model.presets import load_toml

    path = tmp_path / "set.toml"
    path.write_text(
        'preset = "offsets"\n'
        'fixed = ["tool.rz"]\n'
        "[bounds]\n"
        '"shoulder_lift_joint.offset" = [-0.05, 0.05]\n'
        "[priors]\n"
        '"elbow_joint.offset" = { mean = 0.01, std = 0.001 }\n'
    )
    ps = load_toml(path, ur5)
    assert not ps["tool.rz"].free and ps["shoulder_lift_joint.offset"].upper == 0.05
    assert ps["elbow_joint.offset"].prior.mean == 0.01
    model = CalibrationModel(ur5, ps)
    rng = np.random.default_rng(12)
    q = sample_configurations(model, 30, rng)
    truth = ps.values({"elbow_joint.offset": 0.01, "shoulder_lift_joint.offset": 0.02})
    res = calibrate(model, simulate_pose_set(model, truth, q))
    assert abs(res.value("elbow_joint.offset") - 0.01) < 1e-6
    assert abs(res.value("shoulder_lift_joint.offset") - 0.02) < 1e-6
    path.write_text('preset = "offsets"\nfree = ["nope"]\n')
    from pincal.exceptions import ParameterError

    with pytest.raises(ParameterError, match="unknown parameter 'nope'; parameters are: shoulder_pan_joint.offset"):
        load_toml(path, ur5)
    path.write_text('preset = "offsets"\ncolour = 1\n')
    with pytest.raises(ParameterError, match=r"unknown keys \['colour'\]"):
        load_toml(path, ur5)


def test_prior_only_direction_becomes_identifiable(linkage):
    """A prior on a parameter the data cannot see makes it identifiable (pulled to the prior mean)."""
    from dataclasses import replace

    from pincal.model.parameters import ParameterSet, Prior

    ps = paper_preset(linkage)
    params = [replace(p, prior=Prior(0.002, 0.001)) if p.name == "d3p" else p for p in ps]
    ps = ParameterSet(tuple(params), ps.couplings, "paper+prior")
    model = CalibrationModel(linkage, ps)
    rng = np.random.default_rng(13)
    poses = simulate_pose_set(model, ps.nominal, sample_configurations(model, 40, rng))
    res = calibrate(model, poses)
    assert "d3p" in res.identifiability.identifiable
    assert abs(res.value("d3p") - 0.002) < 1e-6


def test_fixing_dependent_parameters_never_shrinks_the_fit(linkage):
    """Fixing a dependent parameter never shrinks the bounded fit.

    With a base estimate 40 mm off, fixing a group member would push a partner onto its bound;
    pincal releases it and reaches the optimum of the all-free bounded problem.
    """
    from pincal.estimation.identifiability import scale_columns
    from pincal.estimation.solvers import levenberg_marquardt

    base = {"X": 1.122, "Y": 0.204, "Z": -0.292, "Rx": -1.586, "Ry": 0.935, "Rz": 1.558}
    model = CalibrationModel(linkage, paper_preset(linkage, base))
    ps = model.parameters
    truth = ps.values(PAPER_UPDATED)
    rng = np.random.default_rng(21)
    poses = simulate_pose_set(model, truth, sample_configurations(model, 60, rng), rng, 0.3e-3, 3e-3)
    res = calibrate(model, poses)
    free = np.flatnonzero(ps.free_mask)

    def fun(x, jac):
        th = ps.nominal.copy()
        th[free] = x
        ev = evaluate_poses(model, th, poses, jac, columns=free)
        return ev.residual, ev.jacobian

    scale = 1 / scale_columns(ps, tuple(ps.names[i] for i in free), model.length)
    best = levenberg_marquardt(fun, ps.nominal[free], scale, ps.lower[free], ps.upper[free], 300)
    assert best.converged
    assert res.solver.cost <= best.cost * (1 + 1e-6)
    assert res.released and any("released" in w for w in res.warnings)
    for name in res.released:
        assert name not in res.std


@settings(max_examples=8, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6))
def test_world_frame_invariance(w):
    """Measuring in another reference frame changes only the base frame, not the fit."""
    import pinocchio as pin

    from pincal.geometry.rigid import matrix_to_quat
    from pincal.kinds.pose_set import PoseSet
    from pincal.kinds.registration import register
    from pincal.model.robot import load_robot

    robot = load_robot("ur5")
    ps = make_preset("offsets", robot)
    model = CalibrationModel(robot, ps)
    rng = np.random.default_rng(17)
    truth = ps.nominal + np.r_[rng.normal(scale=0.01, size=6), np.zeros(12)]
    poses = simulate_pose_set(model, truth, sample_configurations(model, 30, rng), rng, 1e-4, 1e-3)
    W = pin.SE3(pin.exp3(np.array(w[:3]) * 2.0), np.array(w[3:]))  # T_new_ref
    R = np.einsum("ij,njk->nik", W.rotation, poses.rotation)
    moved = PoseSet(
        poses.joint_names, poses.labels, poses.q, poses.position @ W.rotation.T + W.translation, matrix_to_quat(R)
    )
    fits = []
    for data in (poses, moved):
        p = ps.with_nominal(register(model, data), recenter_bounds=True)
        m = CalibrationModel(robot, p)
        fits.append(calibrate(m, data))
    a, b = fits
    assert abs(a.identification[1].rms_translation - b.identification[1].rms_translation) < 1e-9
    # parameters outside every dependent group are gauge-free: the same in both frames
    grouped = {n for g in a.identifiability.groups + b.identifiability.groups for n in g}
    free_of_gauge = [n for n in a.identifiability.identifiable if n.endswith(".offset") and n not in grouped]
    assert free_of_gauge
    for name in free_of_gauge:
        assert abs(a.value(name) - b.value(name)) < 1e-7, name
    # and the predictions agree once mapped into the same frame
    Ra, pa = a.model.predict(a.values, poses.q)
    Rb, pb = b.model.predict(b.values, poses.q)
    assert np.abs(pa @ W.rotation.T + W.translation - pb).max() < 1e-8


def test_duplicated_and_too_few(pose_file, linkage):
    """Duplicated poses and fewer residuals than free parameters are refused."""
    model = CalibrationModel(linkage, paper_preset(linkage))
    ps = read_pose_set(pose_file, linkage.joint_names)
    dup = ps.subset([0, 1, 2, 3, 4, 0])
    dup = type(ps)(ps.joint_names, ("a", "b", "c", "d", "e", "f"), dup.q, dup.position, dup.quaternion)
    with pytest.raises(DataError, match="duplicated poses .*a=f"):
        calibrate(model, dup)
    with pytest.raises(DataError, match="3 poses give 18 residuals, fewer than the 20 free parameters"):
        calibrate(model, ps.subset([0, 1, 2]))


@pytest.mark.parametrize("method", ["lm", "trf"])
def test_fit_keeps_the_solvers_last_jacobian_only_at_its_solution(paper_model, method):
    """The uncertainty reuses the solver's last Jacobian: it must be the problem's own at the fit."""
    from pincal.calibration.identify import solve_problem
    from pincal.estimation.problem import Problem
    from pincal.kinds.pose_block import PoseBlock

    ps = paper_model.parameters
    rng = np.random.default_rng(3)
    poses = simulate_pose_set(
        paper_model, ps.values(PAPER_UPDATED), sample_configurations(paper_model, 40, rng), rng, 3e-4
    )
    problem = Problem(ps, [PoseBlock(paper_model, poses)], paper_model.length)
    cols = np.flatnonzero(ps.free_mask)[[0, 2, 3, 4, 5, 6, 7, 8, 9, 10, 12, 13, 14, 15, 16, 17, 18, 19]]
    fit = solve_problem(problem, cols, ps.nominal, SolverOptions(method=method))
    fresh = problem.evaluate(fit.theta, cols, jacobian=True)
    # None would be allowed (a solver that ends away from its last Jacobian), never a wrong one;
    # on this problem both end where they last evaluated it
    assert fit.rows is not None
    np.testing.assert_array_equal(fit.rows.residual, fresh.residual)
    np.testing.assert_array_equal(fit.rows.jacobian, fresh.jacobian)


def test_residuals_do_not_depend_on_whether_the_jacobian_is_computed(linkage):
    """A residual-only evaluation gives the same numbers as one with the Jacobian, read-only."""
    from pincal.kinds.pose_block import PoseBlock
    from pincal.kinds.pose_set import simulate_pose_set
    from pincal.model.calibration_model import CalibrationModel
    from pincal.model.presets import make_preset
    from pincal.simulation.synthetic import sample_configurations

    model = CalibrationModel(linkage, make_preset("paper", linkage))
    rng = np.random.default_rng(2)
    theta = model.parameters.nominal
    poses = simulate_pose_set(model, theta, sample_configurations(model, 30, rng), rng, 1e-4, 1e-3)
    block = PoseBlock(model, poses)
    full = block.evaluation(theta, jacobian=True)
    again = block.evaluation(theta, jacobian=False)
    assert np.array_equal(again.residual, full.residual) and again.jacobian is None
    assert not again.residual.flags.writeable


def test_a_pose_block_subclass_keeps_its_own_evaluation_in_the_solve(linkage):
    """The solve's prepared evaluations honour a subclass's ``evaluation`` (another Jacobian)."""
    from pincal.kinds.pose_block import PoseBlock
    from pincal.model.calibration_model import CalibrationModel

    model = CalibrationModel(linkage, make_preset("paper", linkage))
    rng = np.random.default_rng(4)
    truth = model.parameters.values(dict(PAPER_UPDATED))
    poses = simulate_pose_set(model, truth, sample_configurations(model, 40, rng), rng, 1e-4, 1e-3)
    calls = []

    class Counted(PoseBlock):
        def evaluation(self, theta, columns=None, jacobian=True, kinematic=False):
            calls.append(jacobian)
            return super().evaluation(theta, columns, jacobian, kinematic)

    counted = calibrate(model, Counted(model, poses))
    plain = calibrate(model, PoseBlock(model, poses))
    assert sum(calls) >= counted.solver.evaluations + 1  # the analysis and every solver evaluation
    # the subclass runs the Python loop, the plain block the compiled one: the same steps
    assert (counted.solver.iterations, counted.solver.evaluations) == (
        plain.solver.iterations,
        plain.solver.evaluations,
    )
    np.testing.assert_allclose(counted.values, plain.values, rtol=1e-10, atol=1e-13)
