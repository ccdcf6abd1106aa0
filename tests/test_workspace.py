"""Workspace prior (empirical Bayes).

The marginal-likelihood scale, the prior rows, the linear posterior, extrapolation from poses
that cover a small part of the workspace, the evidence, bad input.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json

import numpy as np
import pytest
import scipy.linalg
from conftest import assert_close

from pincal.calibration.identify import calibrate, errors
from pincal.calibration.result_file import result_to_dict
from pincal.calibration.workspace_prior import type2_kappa, workspace_poses, workspace_prior
from pincal.cli import main
from pincal.estimation.identifiability import scale_columns
from pincal.estimation.options import AnalysisOptions, WorkspaceOptions
from pincal.exceptions import DataError, UsageError
from pincal.kinds.pose_block import PoseBlock, evaluate_poses
from pincal.kinds.pose_set import simulate_pose_set, write_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.presets import make_preset
from pincal.simulation.synthetic import perturb_parameters


def test_type2_kappa_recovers_the_prior_scale():
    """c_j ~ N(0, sigma^2 + kappa / lambda_j): the marginal-likelihood kappa is the true one."""
    rng = np.random.default_rng(4)
    lam = np.logspace(-2, 3, 4000)
    sigma2 = 1e-6
    for kappa in (1e-7, 1e-6, 1e-5):
        c = rng.normal(size=lam.size) * np.sqrt(sigma2 + kappa / lam)
        est = type2_kappa(c, lam, sigma2)
        assert abs(est / kappa - 1.0) < 0.15, (kappa, est)
    # pure noise: the estimated prior variance is negligible against the noise in every direction
    c = rng.normal(size=lam.size) * np.sqrt(sigma2)
    assert type2_kappa(c, lam, sigma2) / lam.min() < 0.05 * sigma2


def _ur5_problem(ur5, seed, narrow=True):
    ps = make_preset("placements", ur5, True)
    start = ps.nominal.copy()
    for n, v in zip(("tool.x", "tool.y", "tool.z"), (0.02, -0.01, 0.08), strict=True):
        start[ps.index(n)] = v
    ps = ps.with_nominal(dict(zip(ps.names, start, strict=True)))
    model = CalibrationModel(ur5, ps)
    rng = np.random.default_rng(seed)
    if narrow:  # 30 poses within +-0.35 rad of one configuration
        q = ur5.random_configuration(rng, 0.3) + rng.uniform(-0.35, 0.35, (30, ur5.nq))
    else:
        q = ur5.random_configuration(rng, 0.05, size=30)
    truth = perturb_parameters(ps, rng, 1e-3, 2e-3)
    train = simulate_pose_set(model, truth, q, rng, sigma_t=0.5e-3, position_only=True)
    q_test = ur5.random_configuration(rng, 0.05, size=300)
    test = simulate_pose_set(model, truth, q_test, position_only=True, prefix="t")
    return model, train, test


def _prior_and_pieces(model, train, samples, seed):
    """The workspace prior at the plain fit, and its pieces computed independently: A, B, dz."""
    res = calibrate(model, train)
    ps = model.parameters
    cols = np.array([ps.index(n) for n in res.identifiability.identifiable])
    scale = scale_columns(ps, res.identifiability.identifiable, model.length)
    wp = workspace_prior(
        model, res.values, ps.nominal, cols, scale, [PoseBlock(model, train)], samples=samples, seed=seed
    )
    J = evaluate_poses(model, res.values, train, kinematic=True, columns=cols).jacobian * scale
    work = workspace_poses(model, train.position_only, samples, seed)
    Jw = evaluate_poses(model, res.values, work, kinematic=True, columns=cols).jacobian * scale
    dz = (res.values[cols] - ps.nominal[cols]) / scale
    return res, wp, J.T @ J, Jw.T @ Jw / samples, dz


def test_prior_rows_excitation_and_linear_posterior(ur5):
    """Prior rows, excitation ratios and the linear posterior against independent formulas.

    R^T R = sigma^2/kappa B; excitation = generalised eigenvalues x n; the linear posterior
    solves the ridge normal equations (A + R^T R) dz = A dz_hat.
    """
    model, train, _ = _ur5_problem(ur5, 0)
    res, wp, A, B, dz = _prior_and_pieces(model, train, 500, 3)
    assert wp.names == res.identifiability.identifiable  # no base parameters in this preset; tool included
    assert_close(wp.rows.T @ wp.rows, wp.sigma**2 / wp.kappa * B, atol=1e-9 * np.abs(B).max() * wp.sigma**2 / wp.kappa)
    lam = scipy.linalg.eigh(B, A, eigvals_only=True)
    assert_close(wp.excitation, np.sort(lam)[::-1] * len(train), rtol=1e-6, what="excitation")
    ps, cols = model.parameters, np.array([model.parameters.index(n) for n in wp.names])
    post = np.linalg.solve(A + wp.rows.T @ wp.rows, A @ dz)
    got = (wp.linear_estimate - ps.nominal[cols]) / wp.scale
    assert_close(got, post, atol=1e-8 * np.abs(post).max(), what="posterior")
    assert 0 < wp.effective_parameters < len(cols)
    assert wp.prior_rms == pytest.approx(np.sqrt(wp.kappa * len(cols)))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_workspace_prior_tames_extrapolation(ur5, seed):
    """Poses in a small region: the workspace prior beats both plain least squares and nominal.

    Unregularised placements (without the nominal-tolerance prior either) extrapolate worse than
    the nominal model there; by default the data are said to be undetermined and the tolerance
    prior keeps the fit no worse than the nominal model.
    """
    model, train, test = _ur5_problem(ur5, seed)
    plain = calibrate(model, train, analysis=AnalysisOptions(tolerance=None))
    default = calibrate(model, train)
    assert default.excitation.undetermined and default.excitation.tolerance is not None
    e_default = errors(model, default.values, test).rms_translation
    assert e_default < errors(model, model.parameters.nominal, test).rms_translation
    reg = calibrate(model, train, workspace=WorkspaceOptions())
    e_nom = errors(model, model.parameters.nominal, test).rms_translation
    e_plain = errors(model, plain.values, test).rms_translation
    e_reg = errors(model, reg.values, test).rms_translation
    assert e_plain > e_nom  # the failure the prior addresses
    assert e_reg < 0.8 * e_nom and e_reg < 0.5 * e_plain
    assert reg.workspace_prior is not None and reg.workspace_prior.excitation[0] > 100
    assert reg.solver.converged
    # both solves are counted (the first is the plain one): iterations and evaluations alike
    assert reg.solver.iterations > plain.solver.iterations
    assert reg.solver.evaluations > plain.solver.evaluations


def test_workspace_prior_costs_little_when_poses_cover_the_workspace(ur5):
    """Poses spread over the joint limits: the prior hardly shrinks and the error stays close."""
    model, train, test = _ur5_problem(ur5, 0, narrow=False)
    plain = calibrate(model, train)
    reg = calibrate(model, train, workspace=WorkspaceOptions())
    e_plain = errors(model, plain.values, test).rms_translation
    e_reg = errors(model, reg.values, test).rms_translation
    assert e_reg < 1.1 * e_plain
    assert reg.workspace_prior.effective_parameters > 0.8 * len(reg.workspace_prior.names)


def test_result_json_and_bad_regularization(ur5):
    """The JSON states the workspace prior; bad workspace options are usage errors."""
    model, train, _ = _ur5_problem(ur5, 1)
    doc = result_to_dict(calibrate(model, train, workspace=WorkspaceOptions()), "ur5", "placements", True)
    assert result_to_dict(calibrate(model, train), "ur5", "placements", True)["regularization"] == {"kind": "none"}
    reg = doc["regularization"]
    assert reg["kind"] == "workspace" and reg["samples"] == 1000 and reg["kappa_m2"] > 0
    assert reg["prior_rms_m"] == pytest.approx(np.sqrt(reg["kappa_m2"] * len(reg["parameters"])))
    assert len(reg["excitation_ratio"]) == len(reg["parameters"])
    with pytest.raises(UsageError, match="number of workspace samples must be a whole number > 0, got 0"):
        WorkspaceOptions(samples=0)
    with pytest.raises(UsageError, match="workspace seed must be a whole number >= 0, got -1"):
        WorkspaceOptions(seed=-1)


def test_log_evidence_is_the_gaussian_marginal_and_kappa_maximises_it(ur5):
    """The evidence is the Gaussian marginal of dz, and the marginal-likelihood kappa maximises it.

    scipy's multivariate normal log-density of dz under sigma^2 A^-1 + kappa B^-1.
    """
    from scipy.stats import multivariate_normal

    from pincal.calibration.workspace_prior import log_evidence

    model, train, _ = _ur5_problem(ur5, 2)
    _, wp, A, B, dz = _prior_and_pieces(model, train, 400, 1)
    cov = wp.sigma**2 * np.linalg.inv(A) + wp.kappa * np.linalg.inv(B)
    expected = multivariate_normal(mean=np.zeros(dz.size), cov=cov).logpdf(dz)
    assert wp.log_evidence == pytest.approx(expected, abs=1e-6 * abs(expected))
    assert log_evidence(dz, wp.sigma**2, A, wp.kappa * np.linalg.inv(B)) == pytest.approx(expected, rel=1e-9)
    for f in (0.8, 1.25):
        assert log_evidence(dz, wp.sigma**2, A, f * wp.kappa * np.linalg.inv(B)) < wp.log_evidence


def test_report_states_the_prior(ur5, tmp_path):
    """The report says the fit was regularised, with the prior's figures."""
    from pincal.outputs.report import report_markdown, write_report

    model, train, _ = _ur5_problem(ur5, 1)
    reg = calibrate(model, train, workspace=WorkspaceOptions())
    plain = calibrate(model, train)
    md = report_markdown(reg, {}, paper=False)
    assert "## Regularisation" in md and f"{reg.workspace_prior.prior_rms * 1e3:.2f} mm RMS" in md
    assert "## Regularisation" not in report_markdown(plain, {}, paper=False)
    paths = write_report(reg, tmp_path / "rep")
    assert paths["excitation"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "plots/excitation.png" in paths["markdown"].read_text()
    assert "excitation" not in write_report(plain, tmp_path / "plain")
    # the shrink factors follow the excitation: the more a direction extrapolates, the more it shrinks
    w = reg.workspace_prior
    assert np.all(np.diff(w.shrink) >= -1e-12) and w.effective_parameters == pytest.approx(w.shrink.sum())


def test_perturb_parameters_moves_only_free_ones(ur5):
    """The simulated true robot differs from nominal on free parameters only, at the given std."""
    ps = make_preset("offsets", ur5, True)
    truth = perturb_parameters(ps, np.random.default_rng(0), 1e-3, 2e-3)
    d = truth - ps.nominal
    free = ps.free_mask
    assert np.all(d[~free] == 0) and np.all(d[free] != 0)
    rad = np.array([p.unit == "rad" for p in ps]) & free
    assert 0.5e-3 < np.sqrt(np.mean(d[rad] ** 2)) < 4e-3


def test_given_workspace_equal_to_the_poses_has_unit_excitation(ur5):
    """With the identification configurations as the workspace, B = A / n: every ratio is 1."""
    model, train, _ = _ur5_problem(ur5, 0)
    res = calibrate(model, train, workspace=WorkspaceOptions(configurations=train.q))
    wp = res.workspace_prior
    assert wp.source == "given configurations" and wp.samples == len(train)
    assert_close(wp.excitation, np.ones(len(wp.names)), rtol=1e-6, what="excitation")
    with pytest.raises(DataError, match=r"shape \(n > 0, 6\)"):
        calibrate(model, train, workspace=WorkspaceOptions(configurations=train.q[:, :3]))
    bad = train.q.copy()
    bad[4, 2] = np.nan
    with pytest.raises(DataError, match="workspace configuration 4 is not finite"):
        calibrate(model, train, workspace=WorkspaceOptions(configurations=bad))


def test_workspace_file_on_the_command_line(ur5, tmp_path, capsys):
    """`--workspace CSV` reads one column per joint (a pose set works); errors name what is wrong."""
    model, train, _ = _ur5_problem(ur5, 1)
    poses = tmp_path / "train.csv"
    write_pose_set(poses, train)
    out = tmp_path / "r.json"
    args = ["calibrate", str(poses), "--robot", "ur5", "--preset", "placements", "--base", "auto", "-q"]
    assert main([*args, "--regularize", "workspace", "--workspace", str(poses), "--json", str(out)]) == 0
    reg = json.loads(out.read_text())["regularization"]
    assert reg["source"] == "given configurations" and reg["samples"] == len(train) and reg["seed"] is None
    assert main([*args, "--workspace", str(poses)]) == 2
    assert "--workspace needs --regularize workspace" in capsys.readouterr().err
    bad = tmp_path / "bad.csv"
    joints = ",".join(ur5.joint_names)
    bad.write_text(f"{joints}\n" + ",".join(["0.1"] * 5) + ",oops\n")
    assert main([*args, "--regularize", "workspace", "--workspace", str(bad)]) == 1
    err = capsys.readouterr().err
    assert "row 2, column " + ur5.joint_names[-1] in err and "oops" in err and "bad.csv" in err
    bad.write_text("a,b\n1,2\n")
    assert main([*args, "--regularize", "workspace", "--workspace", str(bad)]) == 1
    err = capsys.readouterr().err
    assert "missing joint columns " + ur5.joint_names[0] in err and "the file has a, b" in err


def test_fold_fits_without_the_excitation_check_are_the_same_fits(ur5):
    """With the workspace prior, calibrate(excitation_notes=False) gives the fit of the full check, bit for bit."""
    model, train, _ = _ur5_problem(ur5, 0)
    full = calibrate(model, train, workspace=WorkspaceOptions(samples=300))
    fold = calibrate(model, train, workspace=WorkspaceOptions(samples=300), excitation_notes=False)
    assert full.excitation is not None and full.excitation.undetermined  # the narrow set: the check had a say
    assert fold.excitation is None
    assert np.array_equal(full.values, fold.values)
    assert full.solver.iterations == fold.solver.iterations


def test_preset_choice_is_the_same_with_every_excitation_check(ur5, monkeypatch):
    """choose_preset, whose folds with the prior skip the excitation check, gives the comparison of full fits."""
    from pincal.calibration import selection
    from pincal.calibration.pipeline import build_setup

    model, train, _ = _ur5_problem(ur5, 2, narrow=False)

    def build(name, data):
        return build_setup(ur5, name, data)[0]

    skipped = selection.choose_preset(build, train)
    calls = []
    real = selection.calibrate

    def checked(*args, **kwargs):  # the folds as before: every excitation check run
        calls.append(kwargs.pop("excitation_notes"))
        return real(*args, **kwargs)

    monkeypatch.setattr(selection, "calibrate", checked)
    alone = selection.choose_preset(build, train)
    assert calls and not any(calls)
    assert skipped.to_dict() == alone.to_dict()


def test_shared_registrations_are_the_registrations_and_hit_across_candidates(ur5, monkeypatch):
    """Within shared_registrations, a registration is computed once per kinematics and poses, bit for bit the same.

    The candidate presets (offsets, placements) register the same base and tool onto the same
    training poses: one computation; a changed tool nominal, a changed pose or another
    covariance is a new registration. choose_preset gives the comparison it gives without sharing.
    """
    from pincal.calibration import selection
    from pincal.calibration.pipeline import build_setup
    from pincal.kinds import registration

    model, train, _ = _ur5_problem(ur5, 2, narrow=False)
    offsets = CalibrationModel(ur5, make_preset("offsets", ur5, True).with_nominal({"tool.z": 0.08}))
    placements = CalibrationModel(ur5, make_preset("placements", ur5, True).with_nominal({"tool.z": 0.08}))
    fresh = registration.register(offsets, train)
    computed = []
    real = registration._register
    monkeypatch.setattr(registration, "_register", lambda m, p: computed.append(1) or real(m, p))
    with registration.shared_registrations():
        a = registration.register(offsets, train)
        b = registration.register(placements, train)
        assert len(computed) == 1 and a == b == fresh  # bit for bit: the floats compare equal
        moved = CalibrationModel(ur5, make_preset("offsets", ur5, True).with_nominal({"tool.z": 0.09}))
        registration.register(moved, train)
        shifted = dataclasses.replace(train, position=train.position + 1e-9)
        registration.register(offsets, shifted)
        registration.register(offsets, train.with_covariance(np.broadcast_to(1e-8 * np.eye(3), (len(train), 3, 3))))
        assert len(computed) == 4
    registration.register(offsets, train)  # not shared outside
    assert len(computed) == 5

    def build(name, data):
        return build_setup(ur5, name, data)[0]

    shared = selection.choose_preset(build, train)
    monkeypatch.setattr(selection, "shared_registrations", contextlib.nullcontext)
    alone = selection.choose_preset(build, train)
    assert shared.to_dict() == alone.to_dict()


def test_shared_registrations_of_robots_made_and_dropped_are_their_own(ur5):
    """Robots made one after another (each freed, whose id Python may give the next) get their own registration.

    The registration preset has no joint parameter: only the twin's joint placements tell the
    robots apart, and each must be registered as without sharing.
    """
    import gc

    from pincal.kinds import registration
    from pincal.model.presets import registration_preset

    model, train, _ = _ur5_problem(ur5, 2, narrow=False)
    ps, rng = model.parameters, np.random.default_rng(3)
    thetas = [perturb_parameters(ps, rng, 2e-3, 4e-3) for _ in range(8)]

    def one(theta):
        robot = dataclasses.replace(ur5, twin=model.apply(theta))
        return registration.register(CalibrationModel(robot, registration_preset(robot, True)), train)

    alone = [one(t) for t in thetas]
    with registration.shared_registrations():
        shared = []
        for t in thetas:
            gc.collect()
            shared.append(one(t))
    assert shared == alone and len({tuple(v.values()) for v in alone}) == len(thetas)
