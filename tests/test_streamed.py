"""Streamed problems (their Jacobian reduced part by part) against the same problems held whole.

The threshold (``pincal.estimation.problem.STREAM_ROWS``) and the part size
(``pincal.kinds.pose_block.PART_POSES``) are forced low, so that small problems take the large
problems' path: the triangular factor, rank, identifiable set, LM steps, covariance and errors
must be those of the whole Jacobian.
"""

from __future__ import annotations

import numpy as np
import pytest

from pincal.calibration.identify import calibrate
from pincal.estimation import problem as problem_module
from pincal.estimation.identifiability import analyse, analysis_scale
from pincal.estimation.problem import Problem
from pincal.estimation.uncertainty import estimate
from pincal.geometry.linalg import NeedsRows, Normal, gram, triangular_factor, update_factor
from pincal.kinds import pose_block
from pincal.kinds.pose_block import PoseBlock
from pincal.kinds.pose_set import simulate_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.presets import make_preset
from pincal.model.robot import load_robot
from pincal.simulation.synthetic import perturb_parameters, sample_configurations


def _same_factor(R: np.ndarray, B: np.ndarray, rank: int, tol: float) -> None:
    """``R`` is a triangular factor of ``B``: ``R^T R = B^T B`` and ``B``'s leading singular values.

    (A rank-deficient ``B``'s factor is unique up to signs only in its leading rows.)
    """
    G = B.T @ B
    assert np.abs(R.T @ R - G).max() <= tol * np.abs(G).max()
    s, s_ref = np.linalg.svd(R, compute_uv=False), np.linalg.svd(B, compute_uv=False)
    assert np.allclose(s[:rank], s_ref[:rank], rtol=1e-10)


def test_normal_streams_the_factor_and_sums_of_the_whole_matrix():
    """Chunk by chunk: J^T J, J^T r to rounding; the factor bit for bit when chunks are multiples of the QR's."""
    rng = np.random.default_rng(3)
    J = rng.normal(size=(3 * 256, 7))
    J[:, 6] = J[:, 0] - 2 * J[:, 1]  # rank deficient: the factor is the chunked QR's
    r = rng.normal(size=J.shape[0])
    scale = np.exp(rng.normal(size=7))
    normal = Normal(7, scale)
    for a in range(0, J.shape[0], 256):
        normal.add(J[a : a + 256], r[a : a + 256])
    assert normal.shape == J.shape
    A, g = gram(J, r, scale)
    A_s, g_s = gram(normal, r, scale)
    assert np.abs(A_s - A).max() <= 1e-12 * np.abs(A).max()
    assert np.abs(g_s - g).max() <= 1e-12 * np.abs(g).max()
    whole = triangular_factor(J, scale, rows=256)
    assert np.array_equal(triangular_factor(normal, scale), whole)
    assert np.array_equal(normal.R, update_factor(None, J, scale, rows=256))
    with pytest.raises(NeedsRows):  # no factor of another scale: the rows are needed again
        triangular_factor(normal, None)
    sub = normal.columns(np.array([0, 2, 3]))  # a subset's sums: a block of the whole's
    assert np.array_equal(sub.gram, normal.gram[np.ix_([0, 2, 3], [0, 2, 3])])
    well = Normal(3)
    well.add(J[:, :3], r)
    assert np.allclose(triangular_factor(well).T @ triangular_factor(well), J[:, :3].T @ J[:, :3], rtol=1e-12)


@pytest.fixture()
def small_streams(monkeypatch):
    """Streaming from 600 rows, parts of 64 poses."""
    monkeypatch.setattr(problem_module, "STREAM_ROWS", 600)
    monkeypatch.setattr(pose_block, "PART_POSES", 64)


def _ur5_problem(n: int, seed: int = 0, position_only: bool = False):
    robot = load_robot("ur5")
    model = CalibrationModel(robot, make_preset("placements", robot, position_only))
    rng = np.random.default_rng(seed)
    truth = perturb_parameters(model.parameters, rng, 1e-3, 2e-3)
    q = sample_configurations(model, n, rng)
    return model, simulate_pose_set(model, truth, q, rng, 1e-4, 1e-3, position_only)


def test_a_streamed_block_reduces_the_rows_of_the_whole_one(small_streams):
    model, poses = _ur5_problem(300)
    block = PoseBlock(model, poses)
    assert block.streamed and len(block.parts()) == 5 and not block.parts()[0].streamed
    ps = model.parameters
    free = np.flatnonzero(ps.free_mask)
    theta = ps.nominal + 1e-4
    whole = PoseBlock(model, poses).evaluate(theta, free, kinematic=True)  # (the Jacobian held: evaluate)
    names = tuple(ps.names[i] for i in free)
    scale = analysis_scale(ps, names, model.length)
    ev, rows = block.normal(theta, free, True, scale, both=True)
    # (a part's frames are read off its regressors: the same poses to ~1e-16, not the same bits)
    assert np.abs(rows.residual - whole.residual).max() <= 1e-13
    assert np.array_equal(ev.residual, rows.residual)
    J = whole.jacobian
    normal = rows.jacobian
    assert isinstance(normal, Normal) and normal.shape == J.shape
    assert np.abs(normal.gram - J.T @ J).max() <= 1e-12 * np.abs(J.T @ J).max()
    # the analysis on the reductions: the same rank, sets, groups and singular values
    a, b = analyse(normal, ps, model.length, len(poses)), analyse(J, ps, model.length, len(poses))
    _same_factor(normal.R, J * scale, b.rank, 1e-12)
    assert (a.rank, a.identifiable, a.fixed, a.groups) == (b.rank, b.identifiable, b.fixed, b.groups)
    assert np.allclose(a.singular_values[: a.rank], b.singular_values[: b.rank], rtol=1e-10)
    # the other flag's, made in the same pass, is kept (and a subset of its columns sliced)
    plain = PoseBlock(model, poses).evaluate(theta, free, kinematic=False).jacobian
    kept = block.normal(theta, free[:10])[1].jacobian
    assert np.abs(kept.gram - plain[:, :10].T @ plain[:, :10]).max() <= 1e-12 * np.abs(plain.T @ plain).max()
    assert model is block.model and block.parts()[0].kinematics()._K is None  # (no regressors kept)


def test_the_covariance_from_the_reductions_is_the_whole_jacobians(small_streams):
    model, poses = _ur5_problem(200, seed=1)
    ps = model.parameters
    cols = np.array([ps.index(n) for n in ps.names if n.startswith(("elbow", "X", "Y", "Z"))])
    problem = Problem(ps, [PoseBlock(model, poses)], model.length)
    assert problem.streamed
    rows = problem.normal(ps.nominal, cols)
    J = PoseBlock(model, poses).evaluate(ps.nominal, cols).jacobian
    names = tuple(ps.names[i] for i in cols)
    try:
        a = estimate(rows.jacobian, rows.residual, names)
    except NeedsRows:  # ill-conditioned: the factor made by QR
        rows = problem.normal(ps.nominal, cols, factor_scale=np.ones(cols.size))
        a = estimate(rows.jacobian, rows.residual, names)
    b = estimate(J, rows.residual, names)
    assert a.dof == b.dof and a.sigma == b.sigma
    assert np.allclose(a.std, b.std, rtol=1e-9)
    assert np.allclose(a.covariance, b.covariance, rtol=1e-8, atol=1e-9 * np.abs(b.covariance).max())


@pytest.mark.parametrize("position_only", [False, True])
def test_a_streamed_calibration_is_the_whole_ones(monkeypatch, position_only):
    """calibrate() streamed and held whole: the same rank, steps, values, std and errors."""
    model, poses = _ur5_problem(240, seed=2, position_only=position_only)
    whole = calibrate(model, poses)
    monkeypatch.setattr(problem_module, "STREAM_ROWS", 300)
    monkeypatch.setattr(pose_block, "PART_POSES", 50)
    passes = []
    reduce = PoseBlock.normal

    def counted(self, *args, **kwargs):
        passes.append(self._kept(np.asarray(args[0], dtype=float), np.asarray(args[1]), *args[2:4]) is None)
        return reduce(self, *args, **kwargs)

    monkeypatch.setattr(PoseBlock, "normal", counted)
    streamed = calibrate(model, poses)
    # the analysis's pass serves the excitation check and the solve's start; then one per LM trial
    assert sum(passes) == 1 + streamed.solver.evaluations - 1 and len(passes) > sum(passes)
    a, b = streamed, whole
    assert a.identifiability.identifiable == b.identifiability.identifiable
    assert a.identifiability.groups == b.identifiability.groups
    assert np.isclose(a.identifiability.condition_number, b.identifiability.condition_number, rtol=1e-9)
    assert (a.solver.iterations, a.solver.evaluations, a.solver.status) == (
        b.solver.iterations,
        b.solver.evaluations,
        b.solver.status,
    )
    assert np.allclose(a.values, b.values, rtol=1e-9, atol=1e-12)
    assert a.std.keys() == b.std.keys()
    assert np.allclose([a.std[k] for k in a.std], [b.std[k] for k in b.std], rtol=1e-8)
    assert np.isclose(a.identification[1].rms_translation, b.identification[1].rms_translation, rtol=1e-10)
    assert np.isclose(a.identification[0].rms_translation, b.identification[0].rms_translation, rtol=1e-12)
    assert np.isclose(a.excitation.ratio, b.excitation.ratio, rtol=1e-8)
    assert a.noise.dof == b.noise.dof and np.isclose(a.noise.chi2, b.noise.chi2, rtol=1e-9)


def test_a_block_with_rows_of_its_own_is_never_streamed(small_streams):
    """A subclass's own rows (a finite-difference Jacobian, say) are asked of it whole."""
    model, poses = _ur5_problem(200)

    class Own(PoseBlock):
        def evaluate(self, theta, columns, jacobian=True, kinematic=False):
            return super().evaluate(theta, columns, jacobian, kinematic)

    assert PoseBlock(model, poses).streamed and not Own(model, poses).streamed


@pytest.mark.parametrize("name", ["ur5", "panda", "linkage"])
def test_frames_read_off_the_regressors_are_those_of_the_kinematics(name):
    """A streamed part's regressor pass takes the frames from the first support joint's block: the same poses."""
    from pincal.model.calibration_model import Kinematics

    robot = load_robot(name)
    model = CalibrationModel(robot, make_preset("paper" if name == "linkage" else "placements", robot))
    q = sample_configurations(model, 300, np.random.default_rng(1))
    theta = model.parameters.nominal + 1e-3
    free = np.flatnonzero(model.parameters.free_mask)
    preds = []
    for derive in (False, True):
        kinematics = Kinematics(robot, q)
        kinematics.frames_from_regressor = derive
        pred = model.workspace(q, free, True, kinematics)(theta)
        preds.append((pred.rotation.copy(), pred.position.copy(), pred.twists.copy()))
        model.workspace(q, kinematics=kinematics).forward(theta)  # from the frames kept by that pass
        assert kinematics.passes == 1
    for a, b in zip(*preds, strict=True):
        assert np.abs(a - b).max() <= 1e-14 * max(1.0, np.abs(b).max())


def test_the_levenberg_marquardt_step_from_the_reductions_is_the_whole_jacobians(small_streams):
    """The solver's linearisation (cost, J^T J, J^T r) and its damped step, streamed and whole."""
    from pincal.estimation.solvers import _Linear, _trial_step

    model, poses = _ur5_problem(150, seed=4)
    ps = model.parameters
    cols = np.array([ps.index(n) for n in ps.names if n.startswith(("elbow", "wrist_1", "tool", "X", "Rz"))])
    problem = Problem(ps, [PoseBlock(model, poses)], model.length)
    scale = np.where(ps.metres[cols], 1.0, model.length)
    z = ps.nominal[cols] / scale
    assert isinstance(problem.function(cols, ps.nominal, streamed=True)(ps.nominal[cols], True)[1], Normal)
    whole = _Linear.at(problem.function(cols, ps.nominal, streamed=False), z, scale)
    streamed = _Linear.at(problem.function(cols, ps.nominal, streamed=True), z, scale)
    assert np.isclose(streamed.F, whole.F, rtol=1e-13)
    assert np.abs(streamed.A - whole.A).max() <= 1e-12 * np.abs(whole.A).max()
    assert np.abs(streamed.g - whole.g).max() <= 1e-12 * np.abs(whole.g).max()
    inf = np.full(cols.size, np.inf)
    mu = 1e-9 * float(np.max(np.diag(whole.A)))
    step_w, pred_w = _trial_step(whole, mu, -inf, inf, False)
    step_s, pred_s = _trial_step(streamed, mu, -inf, inf, False)
    assert np.allclose(step_s, step_w, rtol=1e-9, atol=1e-12) and np.isclose(pred_s, pred_w, rtol=1e-8)
