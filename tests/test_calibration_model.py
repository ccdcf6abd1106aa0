"""Residuals and the analytic identification Jacobian."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import assert_close
from hypothesis import example, given, settings
from hypothesis import strategies as st

from pincal.geometry.rigid import jlog3, log3, matrix_to_quat
from pincal.kinds.pose_block import evaluate_poses
from pincal.kinds.pose_set import PoseSet
from pincal.model import calibration_model
from pincal.model.calibration_model import CalibrationModel
from pincal.model.chain import chain_jacobian, chain_placement
from pincal.model.presets import make_preset
from pincal.simulation.synthetic import sample_configurations

CASES = [
    ("linkage", "paper", False),
    ("linkage", "offsets", False),
    ("linkage", "placements", False),
    ("linkage", "registration", True),
    ("ur5", "offsets", False),
    ("ur5", "offsets", True),
    ("ur5", "placements", False),
    ("ur5", "placements", True),
    ("panda", "placements", False),
    ("ur5", "compliance", False),
    ("panda", "compliance", True),
    ("linkage", "compliance", False),
]


def _noisy_poses(model, theta, rng, n=8, position_only=False):
    q = sample_configurations(model, n, rng)
    labels = tuple(f"p{i}" for i in range(n))
    dummy = PoseSet(model.robot.joint_names, labels, q, np.zeros((n, 3)), np.tile([0, 0, 0, 1.0], (n, 1)))
    R, p = model.predict(theta, dummy.q)
    p = p + rng.normal(scale=0.01, size=p.shape)
    R = R @ np.array([pin.exp3(v) for v in rng.normal(scale=0.05, size=(n, 3))])
    return PoseSet(model.robot.joint_names, labels, q, p, None if position_only else matrix_to_quat(R))


@pytest.mark.parametrize("robot_name,preset,position_only", CASES)
def test_jacobian_central_differences(robot_name, preset, position_only, request):
    """The analytic Jacobian equals central differences (1e-6 relative) for every kind."""
    robot = request.getfixturevalue(robot_name)
    ps = make_preset(preset, robot, position_only)
    model = CalibrationModel(robot, ps)
    rng = np.random.default_rng(5)
    theta = ps.nominal + rng.normal(scale=0.01, size=len(ps))
    poses = _noisy_poses(model, theta, rng, position_only=position_only)
    J = evaluate_poses(model, theta, poses).jacobian
    h = 1e-6
    Jn = np.empty_like(J)
    for k in range(len(ps)):
        tp, tm = theta.copy(), theta.copy()
        tp[k] += h
        tm[k] -= h
        Jn[:, k] = (
            evaluate_poses(model, tp, poses, False).residual - evaluate_poses(model, tm, poses, False).residual
        ) / (2 * h)
    scale = np.abs(Jn).max()
    assert np.all(np.isfinite(J))
    assert np.abs(J - Jn).max() <= 1e-6 * scale, f"max rel error {np.abs(J - Jn).max() / scale:.2e}"


def test_nominal_reproduces_urdf(linkage, ur5):
    """At nominal values the calibration model reproduces the URDF's FK exactly."""
    for robot, preset in ((linkage, "paper"), (ur5, "placements")):
        ps = make_preset(preset, robot)
        model = CalibrationModel(
            robot, ps.with_nominal({"X": 0, "Y": 0, "Z": 0, "Rx": 0, "Ry": 0, "Rz": 0}, recenter_bounds=True)
        )
        rng = np.random.default_rng(0)
        q = sample_configurations(model, 10, rng)
        poses = PoseSet(robot.joint_names, tuple(map(str, range(10))), q, np.zeros((10, 3)))
        R, p = model.predict(model.parameters.nominal, poses.q)
        for i in range(10):
            T = robot.fk(q[i])
            assert_close(p[i], T.translation, atol=1e-12)
            assert_close(R[i], T.rotation, atol=1e-12)


def test_apply_never_mutates_the_robot(linkage):
    """Applying values returns a new model; the robot's twin keeps its placements."""
    ps = make_preset("paper", linkage)
    model = CalibrationModel(linkage, ps)
    before = [pin.SE3(M) for M in linkage.twin.jointPlacements]
    theta = ps.values({"a2": 0.6, "dtheta4": 0.05})
    new = model.apply(theta)
    evaluate_poses(
        model, theta, PoseSet(linkage.joint_names, ("a",), np.zeros((1, 4)), np.ones((1, 3)), [[0, 0, 0, 1.0]])
    )
    for M0, M in zip(before, linkage.twin.jointPlacements, strict=True):
        assert M0.isApprox(M, 0.0)
    assert not pin.SE3(new.jointPlacements[3]).isApprox(before[3], 1e-6)


def test_mimic_coupling_between_true_angles(linkage):
    """dtheta2 turns the crank but the coupler stays parallel: theta3 = -(theta2 + dtheta2)."""
    ps = make_preset("paper", linkage)
    model = CalibrationModel(linkage, ps)
    new = model.apply(ps.values({"dtheta2": 0.05}))
    data = new.createData()
    pin.framesForwardKinematics(new, data, linkage.expand([0.1, 0.3, 0.0, 0.0]))
    R3 = data.oMf[new.getFrameId("link4")].rotation
    assert_close(R3, pin.rpy.rpyToMatrix(0, 0, 0.1), atol=1e-12, what="coupler orientation")


angles = st.floats(-3.0, 3.0)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["tx", "ty", "tz", "rx", "ry", "rz"]), angles), min_size=1, max_size=7))
def test_chain_jacobian_property(chain):
    """Chain body Jacobians match central differences for arbitrary elementary chains."""
    kinds = [k for k, _ in chain]
    v = np.array([x for _, x in chain])
    G = chain_jacobian(kinds, v)
    P = chain_placement(kinds, v)
    h = 1e-6
    for k in range(len(kinds)):
        dv = np.zeros(len(kinds))
        dv[k] = h
        fd = (
            pin.log6(P.actInv(chain_placement(kinds, v + dv))).vector
            - pin.log6(P.actInv(chain_placement(kinds, v - dv))).vector
        ) / (2 * h)
        assert_close(G[:, k], fd, atol=1e-8)


@settings(max_examples=80, deadline=None)
@given(
    st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)),
    st.sampled_from([1e-9, 1e-7, 1e-3, 0.5, 2.0, np.pi - 1e-3, np.pi - 1e-7]),
)
@example(axis=(0.0, 5.960464477539063e-08, 0.8984375), angle=np.pi - 1e-3)  # arccos lost 1e-9 here
def test_batched_log3_matches_pinocchio(axis, angle):
    """Batched log3 / Jlog3 equal Pinocchio's, near identity and near pi included."""
    a = np.array(axis)
    if np.linalg.norm(a) < 1e-3:
        a = np.array([1.0, 0, 0])
    R = pin.exp3(a / np.linalg.norm(a) * angle)[None]
    w = log3(R)[0]
    assert_close(pin.exp3(w), R[0], atol=1e-9, what="exp(log(R)) = R")
    if angle < np.pi - 1e-6:
        assert_close(w, pin.log3(R[0]), atol=1e-9)
        assert_close(jlog3(R)[0], pin.Jlog3(R[0]), atol=1e-6)


def test_with_parameters_shares_the_structure_only_when_it_is_the_same(linkage):
    """A new nominal (and bounds) reuses the compiled model; another structure is compiled anew.

    Either way the model evaluates exactly as one built from scratch with the new set.
    """
    from pincal.kinds.pose_block import PoseBlock
    from pincal.model.presets import make_preset

    ps = make_preset("paper", linkage)
    model = CalibrationModel(linkage, ps)
    rng = np.random.default_rng(5)
    poses = _noisy_poses(model, ps.nominal, rng, n=12)
    moved = ps.with_nominal({"X": ps["X"].nominal + 0.01, "d1": ps["d1"].nominal - 0.002}, recenter_bounds=True)
    other = make_preset("placements", linkage)
    for new in (moved, other):
        reused, fresh = model.with_parameters(new), CalibrationModel(linkage, new)
        assert reused.parameters is new
        assert (reused._placements is model._placements) == (new is moved)
        theta = new.nominal + rng.normal(scale=1e-3, size=len(new))
        cols = np.flatnonzero(new.free_mask)
        a = PoseBlock(reused, poses).evaluation(theta, cols)
        b = PoseBlock(fresh, poses).evaluation(theta, cols)
        assert np.array_equal(a.residual, b.residual) and np.array_equal(a.jacobian, b.jacobian)
    assert model.parameters is ps  # the original is untouched


def _frames_by_pinocchio(model, theta, q):
    """``T_ref_ee`` by Pinocchio alone: a fresh twin with theta's placements, FK and the frame per configuration."""
    twin = model.apply(theta)
    data = twin.createData()
    T_ref_base = model.base_pose(theta).inverse()
    Q = model.robot.expand_many(q)
    out = []
    for x in Q:
        pin.framesForwardKinematics(twin, data, x)
        out.append((T_ref_base * data.oMf[model._fid]).homogeneous)
    return np.array(out)


@pytest.mark.parametrize("robot_name", ["ur5", "linkage"])
def test_kept_passes_give_pinocchios_frames_and_run_no_loop(robot_name, request):
    """A workspace reuses a pass whose joint placements are the same (tool or base moved): same frames, no loop."""
    robot = request.getfixturevalue(robot_name)
    model = CalibrationModel(robot, make_preset("placements", robot))
    ps = model.parameters
    q = sample_configurations(model, 20, np.random.default_rng(0))
    kin = model.kinematics(q)
    ws = model.workspace(q, twists=True, kinematics=kin)  # with the regressor
    ws0 = model.workspace(q, kinematics=kin)  # frames only
    rng = np.random.default_rng(1)
    theta = ps.nominal + rng.normal(scale=1e-2, size=len(ps))
    tool = np.array([p.kind.value in ("tool", "base") for p in ps])
    moved = theta + np.where(tool, rng.normal(scale=1e-2, size=len(ps)), 0.0)
    bent = theta + np.where(tool, 0.0, 1e-3)
    # (workspace, theta, Pinocchio loops run so far): the regressor belongs to the frame's
    # placement (a moved tool needs it again), the frames to the joints' (kept: the last two)
    steps = [(ws, theta, 1), (ws, theta, 1), (ws0, theta, 1), (ws0, moved, 1), (ws, moved, 2), (ws0, bent, 3)]
    steps += [(ws0, theta, 3), (ws0, moved, 3)]
    for w, th, passes in steps:
        pred = w(th)
        assert kin.passes == passes
        H = np.zeros((len(q), 4, 4))
        H[:, :3, :3], H[:, :3, 3], H[:, 3, 3] = pred.rotation, pred.position, 1.0
        np.testing.assert_allclose(H, _frames_by_pinocchio(model, th, q), rtol=0, atol=1e-14)


def test_left_products_are_those_of_the_twists_and_stale_twists_are_refused(ur5, monkeypatch):
    """``left(Mv, Mw)`` is ``[Mv G_v; Mw G_w]``, with the column groups apart or summed, in chunks; old twists raise."""
    model = CalibrationModel(ur5, make_preset("placements", ur5))
    n = len(model.parameters)
    q = sample_configurations(model, 15, np.random.default_rng(2))
    rng = np.random.default_rng(3)
    theta = model.parameters.nominal + rng.normal(scale=1e-2, size=n)
    Mv, Mw = rng.normal(size=(15, 2, 3)), rng.normal(size=(15, 4, 3))
    for cols in (np.arange(n), rng.permutation(n)[:20]):
        ws = model.workspace(q, cols, twists=True)
        pred = ws(theta)
        G = pred.twists
        expected = np.concatenate([Mv @ G[:, :3], Mw @ G[:, 3:]], axis=1)
        np.testing.assert_allclose(pred.left(Mv, Mw), expected, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(pred.left(Mv, None), Mv @ G[:, :3], rtol=1e-12, atol=1e-15)
        ws._set_groups(apart=False)  # the groups summed into zeros (columns moving two kinds of targets)
        np.testing.assert_allclose(ws(theta).left(Mv, Mw), expected, rtol=1e-12, atol=1e-15)
        with monkeypatch.context() as m:  # chunks of 4 configurations (the last one short)
            m.setattr(calibration_model, "TWIST_CHUNK", 4)
            np.testing.assert_allclose(ws(theta).left(Mv, Mw), expected, rtol=1e-12, atol=1e-15)
            np.testing.assert_allclose(ws(theta).twists, G, rtol=1e-12, atol=1e-15)
        # G against central differences of the predicted frames: T(theta + h e_c) = T exp6(G_c h)
        h = 1e-6
        for j, c in enumerate(cols[:6]):
            up, down = theta.copy(), theta.copy()
            up[c] += h
            down[c] -= h
            Tu = pin.SE3(ws(up).rotation[4], ws(up).position[4])
            Td = pin.SE3(ws(down).rotation[4], ws(down).position[4])
            xi = pin.log6(Td.inverse() * Tu).vector / (2 * h)
            np.testing.assert_allclose(G[4, :, j], xi, atol=1e-6)
    stale = model.workspace(q, twists=True)
    first = stale(theta)
    stale(theta + 1e-3)
    with pytest.raises(RuntimeError, match="earlier evaluation"):
        first.left(Mv, Mw)
