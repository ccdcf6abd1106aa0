"""Each measurement weighted by its own noise: the covariance model, the CSV columns, GLS, the noise check."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from pincal import calibrate
from pincal.calibration.noise_check import NoiseCheck, chi2_upper
from pincal.calibration.pipeline import run_calibration
from pincal.calibration.result_file import load_result, write_result
from pincal.exceptions import DataError
from pincal.geometry.rigid import log3
from pincal.kinds.pose_block import PoseBlock
from pincal.kinds.pose_set import PoseSet, covariance_columns, read_pose_set, simulate_pose_set, write_pose_set
from pincal.measurement.config import load_config
from pincal.measurement.noise import (
    POLARIS_MARKER_RMS,
    ToolNoise,
    encoder_variance,
    joint_covariance,
    tool_covariance,
)
from pincal.measurement.tools import PLATFORM_TOOL, REFERENCE_TOOL
from pincal.model.calibration_model import CalibrationModel
from pincal.model.presets import make_preset
from pincal.model.robot import load_robot
from pincal.simulation.synthetic import perturb_parameters, sample_configurations

NOISE = ToolNoise(POLARIS_MARKER_RMS, REFERENCE_TOOL, PLATFORM_TOOL, "test")


def _kabsch(model_pts: np.ndarray, seen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An independent Kabsch fit (numpy's SVD), not pincal's."""
    a, b = model_pts.mean(0), seen.mean(0)
    U, _, Vt = np.linalg.svd((model_pts - a).T @ (seen - b))
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, b - R @ a


def _measure(T_ref_ee: pin.SE3, rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` residuals ``[dp, phi]`` of a relative pose measured through both tools' noisy markers."""
    T_trk_ref = pin.SE3(pin.exp3(np.array([0.3, -0.2, 1.0])), np.array([0.1, 0.2, 1.5]))
    T_trk_ee = T_trk_ref * T_ref_ee
    out = np.empty((n, 6))
    for i in range(n):
        fits = []
        for tool, T in ((REFERENCE_TOOL, T_trk_ref), (PLATFORM_TOOL, T_trk_ee)):
            seen = tool.markers @ T.rotation.T + T.translation + rng.normal(scale=NOISE.sigma, size=(3, 3))
            fits.append(_kabsch(tool.markers, seen))
        (RA, tA), (RB, tB) = fits
        out[i, :3] = RA.T @ (tB - tA) - T_ref_ee.translation
        out[i, 3:] = log3((T_ref_ee.rotation.T @ RA.T @ RB)[None])[0]
    return out


def test_relative_pose_covariance_equals_a_monte_carlo_of_the_markers():
    """The closed-form covariance matches 20,000 simulated Kabsch fits of both tools (each entry)."""
    rng = np.random.default_rng(3)
    T = pin.SE3(pin.exp3(np.array([-0.5, 0.4, 0.2])), np.array([0.5, -0.3, 0.8]))
    E = _measure(T, rng, 20_000)
    sample = np.cov(E.T)
    model = NOISE.covariance(T.rotation[None], T.translation[None])[0]
    std = np.sqrt(np.diag(model))
    # each correlation-scaled entry within the sampling error of 20k draws (~0.7 %, 4 sigma)
    assert np.abs((sample - model) / np.outer(std, std)).max() < 0.03
    # the lever arm dominates: position noise far above a single tool's own
    assert std[:3].max() > 5 * np.sqrt(np.diag(tool_covariance(PLATFORM_TOOL.markers, NOISE.sigma))[:3]).max()


def test_tool_covariance_refuses_markers_on_a_line():
    with pytest.raises(DataError, match="on a line"):
        tool_covariance(np.array([[0, 0, 0], [0.1, 0, 0], [0.2, 0, 0]], dtype=float), 1e-4)


def test_joint_covariance_is_the_jacobian_times_the_step_variance():
    """Against finite differences of the forward kinematics (position in ref, rotation in ee)."""
    robot = load_robot("linkage")
    rng = np.random.default_rng(0)
    q = robot.random_configuration(rng, 0.1)
    R = robot.fk(q).rotation
    steps = load_config().encoder_steps
    var = encoder_variance(steps, robot.joint_names)
    C = joint_covariance(robot, q[None], R[None], var)[0]
    J = np.empty((6, robot.nq))
    T0 = robot.fk(q)
    for j in range(robot.nq):
        dq = np.zeros(robot.nq)
        dq[j] = 1e-7
        T = robot.fk(q + dq)
        J[:3, j] = R @ (T0.rotation.T @ (T.translation - T0.translation)) / 1e-7
        J[3:, j] = pin.log3(T0.rotation.T @ T.rotation) / 1e-7
    assert np.allclose(C, J @ np.diag(var) @ J.T, rtol=1e-4, atol=1e-14)
    # j5's 797.6 counts per revolution: the largest step
    assert np.argmax(var) == robot.joint_names.index("j5")


def _linkage_poses(m: int, seed: int, noise: bool = True) -> tuple[CalibrationModel, np.ndarray, PoseSet]:
    robot = load_robot("linkage")
    model = CalibrationModel(robot, make_preset("paper", robot))
    rng = np.random.default_rng(seed)
    truth = perturb_parameters(model.parameters, rng, 1e-3, 1e-3)
    q = sample_configurations(model, m, rng)
    poses = simulate_pose_set(model, truth, q)
    if noise:
        cov = NOISE.covariance(poses.rotation, poses.position)
        L = np.linalg.cholesky(cov)
        e = (L @ rng.normal(size=(m, 6, 1)))[..., 0]
        R = poses.rotation @ np.array([pin.exp3(w) for w in e[:, 3:]])
        quat = np.array([[*pin.Quaternion(r).coeffs()] for r in R])  # x y z w
        poses = PoseSet(poses.joint_names, poses.labels, q, poses.position + e[:, :3], quat)
        poses = poses.with_covariance(cov, "test")
    return model, truth, poses


def test_covariance_columns_round_trip(tmp_path):
    _, _, poses = _linkage_poses(5, 1)
    write_pose_set(tmp_path / "p.csv", poses)
    header = (tmp_path / "p.csv").read_text().splitlines()[0].split(",")
    assert header[-21:] == list(covariance_columns(6))
    back = read_pose_set(tmp_path / "p.csv", poses.joint_names)
    assert back.covariance is not None and np.array_equal(back.covariance, poses.covariance)
    assert "covariance columns of p.csv" in back.noise


@pytest.mark.parametrize(
    "change,message",
    [
        (lambda h, r: (h[:-1], [x[:-1] for x in r]), "all or none.*missing cov_rz_rz"),
        (lambda h, r: (h, [x[:-21] + ["-1e-6"] * 21 for x in r]), "row 2: the covariance columns are not"),
        (
            lambda h, r: (
                h,
                [x[:-21] + ["4" if c.split("_")[1] == c.split("_")[2] else "0" for c in h[-21:]] for x in r],
            ),
            r"a position noise of 2e\+03 mm .* not mm\^2",
        ),
        (  # the usual mistake: a 0.1 mm noise written in mm^2
            lambda h, r: (
                h,
                [x[:-21] + ["0.01" if c.split("_")[1] == c.split("_")[2] else "0" for c in h[-21:]] for x in r],
            ),
            "a position noise of 100 mm",
        ),
        (  # positions fine, rotations of 2 rad
            lambda h, r: (
                h,
                [
                    x[:-21]
                    + [("4" if c[4] == "r" else "1e-8") if c.split("_")[1] == c.split("_")[2] else "0" for c in h[-21:]]
                    for x in r
                ],
            ),
            "standard deviation of 2 m or rad",
        ),
        (
            lambda h, r: (
                h,
                [x[:-21] + ["1e-24" if c.split("_")[1] == c.split("_")[2] else "0" for c in h[-21:]] for x in r],
            ),
            "states a noise of 1e-12 .* below 1e-09",
        ),
        (lambda h, r: (h, [r[0], r[1][:-21] + [""] * 21, r[2]]), "row 3, column cov_px_px: empty; .* every row fills"),
    ],
)
def test_bad_covariance_columns_are_refused_naming_the_problem(tmp_path, change, message):
    _, _, poses = _linkage_poses(3, 1)
    write_pose_set(tmp_path / "p.csv", poses)
    lines = [x.split(",") for x in (tmp_path / "p.csv").read_text().splitlines()]
    header, rows = change(lines[0], lines[1:])
    (tmp_path / "q.csv").write_text("\n".join(",".join(x) for x in [header, *rows]) + "\n")
    with pytest.raises(DataError, match=message):
        read_pose_set(tmp_path / "q.csv", poses.joint_names)


def test_whitened_rows_are_the_generalised_least_squares_rows():
    """``|rows|^2 = sum e_i^T C_i^-1 e_i`` (an independent solve), and the Jacobian is that of the rows."""
    model, truth, poses = _linkage_poses(12, 2)
    block = PoseBlock(model, poses)
    theta = model.parameters.nominal
    cols = np.arange(len(theta))
    rows = block.evaluate(theta, cols)
    e = block.errors(theta)
    expected = sum(float(ei @ np.linalg.solve(Ci, ei)) for ei, Ci in zip(e, poses.covariance, strict=True))
    assert rows.residual @ rows.residual == pytest.approx(expected, rel=1e-9)
    k = model.parameters.index("a2")
    h = 1e-7
    t = theta.copy()
    t[k] += h
    fd = (block.evaluate(t, cols, jacobian=False).residual - rows.residual) / h
    assert np.allclose(rows.jacobian[:, k], fd, rtol=1e-4, atol=1e-3 * np.abs(fd).max())


def test_gls_is_closer_to_the_truth_than_the_uniform_weighting():
    """Over 6 simulated linkages with tool noise: GLS's parameters are nearer the truth than uniform weighting's."""
    wins = 0
    for seed in range(6):
        model, truth, poses = _linkage_poses(60, 10 + seed)
        errs = []
        for data in (poses, poses.with_covariance(None)):
            r = calibrate(model, data)
            keep = [model.parameters.index(n) for n in r.identifiability.identifiable]
            errs.append(np.linalg.norm(r.values[keep] - truth[keep]))
        wins += errs[0] < errs[1]
    assert wins >= 5


def test_the_noise_check_says_when_the_residuals_contradict_the_noise_model():
    model, _, poses = _linkage_poses(60, 4)
    right = calibrate(model, poses)
    assert right.noise is not None and right.noise.whitened
    assert right.noise.verdict == "consistent" and 0.7 < right.noise.ratio < 1.3
    wrong = calibrate(model, poses.with_covariance(poses.covariance * 0.01, "too small"))
    assert wrong.noise.verdict == "optimistic"
    assert any("10.0" in w[:40] or "times the noise model" in w for w in wrong.warnings)
    big = calibrate(model, poses.with_covariance(poses.covariance * 100, "too large"))
    assert big.noise.verdict == "pessimistic"
    # the estimate does not depend on the covariances' scale
    assert np.allclose(big.values, right.values, atol=1e-9) or np.allclose(big.values, right.values, rtol=1e-6)


def test_chi2_upper_tail_against_scipy():
    from scipy.stats import chi2

    for dof, x in ((5, 3.2), (60, 80.0), (342, 300.0), (342, 420.0), (5000, 5200.0)):
        assert chi2_upper(dof, x) == pytest.approx(chi2.sf(x, dof), abs=2e-3)


def test_noise_model_in_the_result_json(tmp_path):
    _, _, poses = _linkage_poses(30, 5)
    run = run_calibration(poses, robot="linkage", preset="paper", base="auto")
    back = load_result(write_result(run, tmp_path / "r.json"))
    assert isinstance(back.noise, NoiseCheck)
    assert back.noise.model == run.result.noise.model and back.noise.dof == run.result.noise.dof
    assert back.noise.chi2 == run.result.noise.chi2 and back.noise.verdict == run.result.noise.verdict


def test_a_whitened_fit_stores_its_sigma_without_a_unit(tmp_path):
    """Whitened rows: the residual scale is about 1 (sqrt of chi-square per dof), not metres."""
    import json

    from pincal.estimation.options import WorkspaceOptions

    _, _, poses = _linkage_poses(30, 5)
    run = run_calibration(poses, robot="linkage", preset="paper", base="auto", workspace=WorkspaceOptions())
    doc = json.loads(write_result(run, tmp_path / "r.json").read_text())
    for part in (doc["uncertainty"], doc["regularization"]):
        assert part["sigma_m"] is None and 0.5 < part["sigma_whitened"] < 2.0
    noise = run.result.noise
    assert doc["regularization"]["sigma_whitened"] ** 2 == pytest.approx(noise.chi2 / noise.dof, rel=0.05)
    back = load_result(tmp_path / "r.json")
    assert back.workspace_prior.sigma == run.result.workspace_prior.sigma
    assert back.uncertainty.sigma == run.result.uncertainty.sigma
    plain = run_calibration(poses, robot="linkage", preset="paper", base="auto", noise="uniform")
    doc = json.loads(write_result(plain, tmp_path / "u.json").read_text())
    assert 1e-6 < doc["uncertainty"]["sigma_m"] < 1e-2 and "sigma_whitened" not in doc["uncertainty"]


def test_the_linkage_defaults_to_its_tools_noise_and_uniform_turns_it_off():
    _, _, poses = _linkage_poses(30, 6)
    plain = poses.with_covariance(None)
    auto = run_calibration(plain, robot="linkage", preset="paper", base="auto")
    assert "tracker marker noise 0.35 mm" in auto.result.noise.model[0]
    assert "encoders' steps" in auto.result.noise.model[0]
    uniform = run_calibration(plain, robot="linkage", preset="paper", base="auto", noise="uniform")
    assert not uniform.result.noise.whitened
    ur5 = load_robot("ur5")
    m = CalibrationModel(ur5, make_preset("offsets", ur5))
    q = sample_configurations(m, 20, np.random.default_rng(0))
    other = run_calibration(simulate_pose_set(m, m.parameters.nominal, q), robot=ur5, preset="offsets")
    assert not other.result.noise.whitened  # elsewhere no tools are known: every pose alike


def test_the_design_prefers_configurations_measured_with_less_noise(tmp_path):
    """With the linkage's noise model, D-optimal sets carry more information under that model than without it."""
    from dataclasses import replace

    from pincal.design import design_problem, plan
    from pincal.design.plan import pose_covariance
    from pincal.measurement.config import config_to_toml

    config = load_config()
    plain = tmp_path / "plain.toml"
    plain.write_text(config_to_toml(replace(config, marker_rms=None)))
    problems = {
        name: design_problem(
            robot="linkage", candidates=300, samples=100, config_file=path, rng=np.random.default_rng(1)
        )
        for name, path in (("weighted", None), ("plain", plain))
    }
    weighted, unweighted = problems["weighted"], problems["plain"]
    assert np.array_equal(weighted.space.candidates.q, unweighted.space.candidates.q)
    cov = pose_covariance(weighted.model, config, weighted.model.robot)
    noise = cov(weighted.space.candidates.q)
    chosen = {n: plan(p.space, 15, "D").selection.indices for n, p in problems.items()}
    info = {n: np.linalg.slogdet(weighted.space.information(idx))[1] for n, idx in chosen.items()}
    assert info["weighted"] > info["plain"] + 0.5  # det more than 1.6x larger under the true noise
    pos = np.trace(noise[:, :3, :3], axis1=1, axis2=2)
    assert pos[chosen["weighted"]].mean() < pos[chosen["plain"]].mean()


def test_mocap_marker_std_becomes_each_postures_covariance(tmp_path):
    """marker_std_mm [mm] -> std^2 I [m^2] for one point; for the full pose, a Kabsch fit's covariance."""
    from pincal.measurement.mocap import body_template, read_mocap_csv, to_pose_set

    rng = np.random.default_rng(0)
    body = np.array([[0, 0, 0], [0.1, 0, 0], [0.02, 0.08, 0], [0.05, 0.03, 0.06]])
    rows = ["x1,y1,z1,x2,y2,z2,x3,y3,z3,x4,y4,z4,j1,j2,marker_std_mm"]
    for i in range(6):
        R = pin.exp3(rng.normal(size=3))
        pts = body @ R.T + rng.normal(size=3)
        rows.append(",".join(repr(float(v)) for v in [*pts.ravel(), 0.1 * i, -0.2 * i, 0.1 + 0.05 * i]))
    path = tmp_path / "m.csv"
    path.write_text("\n".join(rows) + "\n")
    m = read_mocap_csv(path)
    assert to_pose_set(m, (1,)).covariance is None  # opt-in: import-mocap --marker-noise
    point = to_pose_set(m, (1,), noise=True)
    assert np.allclose(point.covariance[3], (0.25e-3) ** 2 * np.eye(3))
    full = to_pose_set(m, (1, 2, 3, 4), noise=True)
    # posture 0 by Monte Carlo: the template's points with noise, fitted back (numpy SVD)
    template = body_template(m.points)
    T = full.rotation[0], full.position[0]
    draws = []
    for _ in range(4000):
        seen = template @ T[0].T + T[1] + rng.normal(scale=0.1e-3, size=template.shape)
        R, t = _kabsch(template, seen)
        draws.append(np.hstack([t - T[1], log3((T[0].T @ R)[None])[0]]))
    sample = np.cov(np.array(draws).T)
    model = full.covariance[0]
    std = np.sqrt(np.diag(model))
    assert np.abs((sample - model) / np.outer(std, std)).max() < 0.1
    bad = path.read_text().replace(",0.1\n", ",-1\n", 1)
    (tmp_path / "bad.csv").write_text(bad)
    with pytest.raises(DataError, match="row 2, column marker_std_mm"):
        read_mocap_csv(tmp_path / "bad.csv")


def test_a_tiny_noise_scale_changes_nothing_but_the_verdict():
    """GLS is scale invariant: covariances x 1e-7 (LM's gradient test once stopped at the start there)."""
    model, _, poses = _linkage_poses(40, 7)
    ref = calibrate(model, poses)
    tiny = calibrate(model, poses.with_covariance(poses.covariance * 1e-7, "tiny"))
    assert tiny.solver.iterations > 1
    assert np.allclose(tiny.values, ref.values, rtol=1e-6, atol=1e-9)
    assert tiny.noise.verdict == "optimistic"


def test_an_explicit_robust_loss_on_whitened_rows_fits_like_least_squares():
    """From the least-squares fit, f_scale in metres converted to the rows' unit: no crawl to the cap."""
    from pincal.estimation.options import SolverOptions

    model, _, poses = _linkage_poses(40, 8)
    ls = calibrate(model, poses, solver=SolverOptions(loss="linear"))
    for loss in ("huber", "cauchy"):
        r = calibrate(model, poses, solver=SolverOptions(loss=loss))
        assert r.solver.converged, loss
        assert r.identification[1].rms_translation < 1.05 * ls.identification[1].rms_translation


def test_the_noise_config_is_an_input_of_calibrate(tmp_path):
    from pincal.cli import main

    _, _, poses = _linkage_poses(12, 9)
    write_pose_set(tmp_path / "p.csv", poses.with_covariance(None))
    config = tmp_path / "noise.toml"
    config.write_text((Path(load_config().source)).read_text())
    before = config.read_bytes()
    assert main(["-q", "calibrate", str(tmp_path / "p.csv"), "--noise", str(config), "--json", str(config)]) == 2
    assert config.read_bytes() == before


def test_preset_auto_scores_held_out_poses_by_their_predictive_density():
    """With covariances a held-out pose scores ``e^T P^-1 e + log det`` with P its predictive covariance.

    ``P = s^2 C + J Sigma J^T`` in the rows' metric (``C`` its stated covariance, ``Sigma`` the
    fold fit's parameter covariance, ``s`` its residual scale): checked against an independent
    computation on the unwhitened rows. The fits are generalised least squares, invariant to one
    scale of every covariance; so is the standardized part, and the log det moves by a constant,
    which no comparison sees. Metres are what a set without covariances is scored in.
    """
    from pincal.calibration.pipeline import build_setup
    from pincal.calibration.selection import fold_indices, held_out_scores, scored_whitened

    model, _, poses = _linkage_poses(30, 7)
    robot = model.robot

    def build(data):
        return build_setup(robot, "paper", data, "paper")[0]

    assert scored_whitened([poses]) and not scored_whitened([poses.with_covariance(None)])
    out = held_out_scores(build, [poses], None, None, folds=3)
    # fold 0 by hand: fit on the other folds, the held-out rows in metres (rotations times L)
    held = fold_indices(len(poses), 3)[0]
    setup = build([poses.subset(np.setdiff1d(np.arange(len(poses)), held))])
    fit = calibrate(setup.model, setup.blocks[0])
    ps = setup.model.parameters
    cols = np.array([ps.index(n) for n in fit.uncertainty.names])
    raw = PoseBlock(setup.model, poses.subset(held).with_covariance(None)).evaluate(fit.values, cols)
    D = np.diag([1.0] * 3 + [setup.model.length] * 3)
    e, J = raw.residual.reshape(len(held), 6), raw.jacobian.reshape(len(held), 6, cols.size)
    s2 = fit.uncertainty.sigma**2
    for k, pose in enumerate(held):
        P = s2 * D @ poses.covariance[pose] @ D + J[k] @ fit.uncertainty.covariance @ J[k].T
        assert out.standardized[pose] == pytest.approx(float(e[k] @ np.linalg.solve(P, e[k])), rel=1e-6)
    assert np.allclose(out.translation[held], np.linalg.norm(e[:, :3], axis=1), rtol=1e-6)
    x4 = held_out_scores(build, [poses.with_covariance(poses.covariance * 4, "x4")], None, None, folds=3)
    assert np.allclose(x4.standardized, out.standardized, rtol=1e-6)
    assert np.allclose(x4.score - out.score, -6 * np.log(4.0), atol=1e-6)
    metres = held_out_scores(build, [poses.with_covariance(None)], None, None, folds=3)
    assert metres.standardized is None
    assert np.allclose(metres.score, metres.translation**2 + (model.length * metres.rotation) ** 2, rtol=1e-9)


def test_the_auto_comparison_says_it_was_whitened(tmp_path):
    model, _, poses = _linkage_poses(30, 8)
    run = run_calibration(poses, robot="linkage", preset="auto")
    assert run.choice is not None and run.choice.whitened
    assert "scored whitened" in run.choice.summary() and "whitened [-]" in run.choice.summary()
    d = run.choice.to_dict()
    assert d["score"] == "whitened" and d["candidates"][0]["cv_rms_weighted_m"] is None
    assert all(c["cv_rms_whitened"] > 0 for c in d["candidates"] if not c["error"])
    plain = run_calibration(poses.with_covariance(None), robot="linkage", preset="auto", noise="uniform")
    assert plain.choice is not None and not plain.choice.whitened and plain.choice.to_dict()["score"] == "metres"


def test_a_pose_set_without_covariance_beside_one_with_says_what_weighs_it(tmp_path, caplog):
    """Its poses get the pose kind's default noise: said once, naming both files, and in the noise model."""
    import logging

    robot = load_robot("ur5")
    ur5 = CalibrationModel(robot, make_preset("offsets", robot))
    q = sample_configurations(ur5, 40, np.random.default_rng(3))
    sim = simulate_pose_set(ur5, ur5.parameters.nominal, q, np.random.default_rng(4), 5e-5, 5e-4)
    C = np.tile(np.diag([2.5e-9] * 3 + [2.5e-7] * 3), (20, 1, 1))
    write_pose_set(tmp_path / "c.csv", sim.subset(np.arange(20)).with_covariance(C, "test"))
    write_pose_set(tmp_path / "n.csv", sim.subset(np.arange(20, 40)))
    with caplog.at_level(logging.WARNING):
        run = run_calibration(
            [read_pose_set(tmp_path / "c.csv"), read_pose_set(tmp_path / "n.csv")], robot="ur5", preset="offsets"
        )
    said = [r.getMessage() for r in caplog.records if "no covariance columns while" in r.getMessage()]
    assert len(said) == 1 and "n.csv" in said[0] and "c.csv" in said[0]
    assert any("the pose kind's default" in m for m in run.result.noise.model)
    assert sum("no covariance columns while" in w for w in run.result.warnings) == 1  # (and so in the JSON)
    assert not any("the pose kind's default" in m for m in run.result.noise.model if m.startswith("poses1"))


def _ur5_poses(n: int, seed: int):
    robot = load_robot("ur5")
    model = CalibrationModel(robot, make_preset("placements", robot))
    rng = np.random.default_rng(seed)
    truth = perturb_parameters(model.parameters, rng, 1e-3, 2e-3)
    q = sample_configurations(model, n, rng)
    poses = simulate_pose_set(model, truth, q, rng, 1e-4, 1e-3)
    C = np.tile(np.diag([1e-8] * 3 + [1e-6] * 3), (n, 1, 1))
    return poses.with_covariance(C, "test")


def test_auto_on_too_few_poses_for_its_folds_takes_the_simplest_model_that_fits(caplog):
    """3 poses: every training fold has 2, which cannot register a frame; the whole set can."""
    import logging

    poses = _ur5_poses(3, 11)
    with caplog.at_level(logging.WARNING):
        run = run_calibration(poses, robot="ur5", preset="auto")
    assert run.choice is not None and not run.choice.cross_validated
    assert run.choice.chosen == "registration" and run.result.parameters.name == "registration"
    assert "3 configurations are too few to compare the models by cross-validation" in caplog.text
    assert all(c.error.startswith("a training fold could not be fitted") and c.free > 0 for c in run.choice.candidates)
    assert " not scored: " in run.choice.summary()


def test_auto_says_when_one_observation_outweighs_the_others(caplog):
    """A pose stated 1000 times more precise than the rest does not decide the comparison alone.

    Held out, its error is the fold fit's parameter uncertainty, which its predictive covariance
    carries (the noise alone made it 100 % of a comparison). A pose 1 cm off, among poses of
    0.1 mm, does outweigh the others: said, naming it.
    """
    import logging

    poses = _ur5_poses(40, 12)
    C = poses.covariance.copy()
    C[6] *= 1e-6
    with caplog.at_level(logging.WARNING):
        precise = run_calibration(poses.with_covariance(C, "one precise"), robot="ur5", preset="auto")
        run = run_calibration(poses, robot="ur5", preset="auto")
    assert "of a comparison of the candidates" not in caplog.text
    assert precise.choice.chosen == run.choice.chosen
    # whitened per row: about 1 for the model that holds (the noise is what the covariances say)
    chosen = next(c for c in run.choice.candidates if c.preset == run.choice.chosen)
    assert 0.8 < chosen.cv_rms < 1.6
    moved = PoseSet(
        poses.joint_names,
        poses.labels,
        poses.q,
        poses.position + np.eye(len(poses))[9][:, None] * 0.01,
        poses.quaternion,
    ).with_covariance(poses.covariance, "one moved")
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        run_calibration(moved, robot="ur5", preset="auto")
    said = [r.getMessage() for r in caplog.records if "of a comparison of the candidates" in r.getMessage()]
    assert len(said) == 1 and f"pose {poses.labels[9]} " in said[0]


def test_excitation_ratios_measure_coverage_whatever_the_covariances():
    """The same configurations cover the workspace as much whatever noise each pose states (anisotropic here)."""
    from pincal.calibration.workspace_prior import excitation_ratios

    poses = _ur5_poses(30, 13)
    rng = np.random.default_rng(14)
    A = rng.normal(size=(30, 6, 6)) * np.array([1e-4] * 3 + [1e-3] * 3)[None, :, None]
    robot = load_robot("ur5")
    model = CalibrationModel(robot, make_preset("placements", robot))
    theta = model.parameters.nominal
    cols = np.array([model.parameters.index(n) for n in model.parameters.free_names[:20]])
    plain = excitation_ratios(model, theta, cols, [PoseBlock(model, poses.with_covariance(None))], samples=200)[0]
    anis = PoseBlock(model, poses.with_covariance(A @ np.transpose(A, (0, 2, 1)) + 1e-12 * np.eye(6), "random"))
    assert np.allclose(excitation_ratios(model, theta, cols, [anis], samples=200)[0], plain, rtol=1e-7)


def test_several_pose_sets_are_scored_together(tmp_path):
    """Two identification files: the identification errors cover both (each file's alone: the blocks table)."""
    poses = _ur5_poses(40, 15)
    write_pose_set(tmp_path / "a.csv", poses.subset(np.arange(25)))
    write_pose_set(tmp_path / "b.csv", poses.subset(np.arange(25, 40)))
    run = run_calibration(
        [read_pose_set(tmp_path / "a.csv"), read_pose_set(tmp_path / "b.csv")], robot="ur5", preset="placements"
    )
    before, after = run.result.identification
    assert before.poses == after.poses == 40
    blocks = run.result.blocks
    rms = np.sqrt((blocks[0].after ** 2 * 25 + blocks[1].after ** 2 * 15) / 40)
    assert after.rms_translation == pytest.approx(rms, rel=1e-9)
    labels = run.labels()["identification"]
    assert len(labels) == 40 and labels[0] == f"a.csv:{poses.labels[0]}" and labels[25] == f"b.csv:{poses.labels[25]}"
