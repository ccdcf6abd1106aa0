"""The compiled kernel (pincal/_kernel.cpp) against the pure-Python path it replaces."""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_calibration_model import CASES, _noisy_poses

from pincal import kernel
from pincal.calibration_model import CalibrationModel
from pincal.presets import make_preset
from pincal.residuals import PoseBlock

needs_kernel = pytest.mark.skipif(not kernel.available(), reason="the compiled kernel was not built")


def test_kernel_is_built():
    """The install built the kernel (set PINCAL_ALLOW_NO_KERNEL=1 where no C++ compiler is expected)."""
    if os.environ.get("PINCAL_ALLOW_NO_KERNEL") == "1":
        pytest.skip("PINCAL_ALLOW_NO_KERNEL=1")
    assert kernel.available(), (
        f"pincal imported from {os.path.dirname(kernel.__file__)} has no compiled kernel: see the build log of "
        "`pip install -v .`; from a source checkout run `pytest` (the installed package), not `python -m pytest`"
    )


def _pair(robot, preset, position_only):
    ps = make_preset(preset, robot, position_only)
    with kernel.use(True):
        fast = CalibrationModel(robot, ps)
    with kernel.use(False):
        slow = CalibrationModel(robot, ps)
    assert fast.compiled and not slow.compiled
    return ps, fast, slow


def _direct_kernel(model, frame_joint, frame_placement):
    """The kernel of ``model`` with a 6-D correction chain (tx ty tz rz ry rx) on every joint.

    The parameters are the slot values themselves (``S = I``); at theta = 0 every chain is the
    identity, so the joint placements are ``model``'s own and the twist of parameter ``6 j + k``
    is the regressor's column block of joint ``j + 1`` times the chain's body Jacobian column
    ``k`` (:func:`pincal.chain.chain_jacobian`). Returns the kernel, the column maps and ``B``
    (``6 nj x 6 nj``: the twists are ``K @ B``).
    """
    from pincal.chain import chain_jacobian
    from pincal.parameters import Motion

    nj = model.njoints - 1
    motions = [Motion.TX, Motion.TY, Motion.TZ, Motion.RZ, Motion.RY, Motion.RX]
    k = kernel.Kernel.of(model)
    rows = np.array([kernel.placement_rows(M) for M in list(model.jointPlacements)[1:]])
    n = 6 * nj
    k.set_targets(
        kernel.Targets(
            kinds=np.zeros(nj, dtype=np.intc),
            joints=np.arange(1, nj + 1, dtype=np.intc),
            starts=np.arange(0, n + 1, 6, dtype=np.intc),
            motions=np.array([kernel.MOTIONS[m.value] for _ in range(nj) for m in motions], dtype=np.intc),
            N=rows.copy(),
            S_all=np.eye(n),
            joint_rows=rows,
            frame_joint=frame_joint,
            frame_row=kernel.placement_rows(frame_placement),
        )
    )
    maps = {"joint": (np.eye(n), np.arange(n, dtype=np.intc))}
    gamma = chain_jacobian(motions, np.zeros(6))
    B = np.kron(np.eye(nj), gamma)
    return k, maps, B


def _close(a, b, tol=1e-12):
    assert a.shape == b.shape
    scale = max(1.0, float(np.max(np.abs(b))) if b.size else 1.0)
    assert float(np.max(np.abs(a - b))) <= tol * scale if a.size else True


@needs_kernel
@pytest.mark.parametrize("robot_name,preset,position_only", CASES)
@pytest.mark.parametrize("kinematic", [False, True])
def test_pose_rows_agree(robot_name, preset, position_only, kinematic, request):
    """Residuals, per-pose errors and the Jacobian equal the Python path's to 1e-12."""
    robot = request.getfixturevalue(robot_name)
    ps, fast, slow = _pair(robot, preset, position_only)
    rng = np.random.default_rng(11)
    theta = ps.nominal + rng.normal(scale=0.02, size=len(ps))
    poses = _noisy_poses(slow, theta, rng, n=25, position_only=position_only)
    for cols in (np.arange(len(ps)), np.flatnonzero(ps.free_mask), np.arange(len(ps))[::3]):
        a = PoseBlock(fast, poses).evaluation(theta, cols, kinematic=kinematic)
        b = PoseBlock(slow, poses).evaluation(theta, cols, kinematic=kinematic)
        _close(a.residual, b.residual)
        _close(a.jacobian, b.jacobian)
        _close(a.position_error, b.position_error)
        if not position_only:
            _close(a.rotation_error, b.rotation_error)
        r = PoseBlock(fast, poses).evaluation(theta, cols, jacobian=False)
        assert r.jacobian is None
        _close(r.residual, b.residual)


@needs_kernel
@pytest.mark.parametrize("robot_name,preset", [("linkage", "paper"), ("ur5", "placements"), ("panda", "offsets")])
def test_frames_and_twists_agree(robot_name, preset, request):
    """predict_frames (what the points, planes, spheres and pixels blocks read) and forward agree."""
    robot = request.getfixturevalue(robot_name)
    ps, fast, slow = _pair(robot, preset, False)
    rng = np.random.default_rng(3)
    theta = ps.nominal + rng.normal(scale=0.02, size=len(ps))
    q = np.array([robot.random_configuration(rng) for _ in range(17)])
    cols = np.flatnonzero(ps.free_mask)
    a = fast.predict_frames(theta, q, cols, twists=True)
    b = slow.predict_frames(theta, q, cols, twists=True)
    _close(a.rotation, b.rotation)
    _close(a.position, b.position)
    _close(a.twists, b.twists)
    Ra, pa, _ = fast.forward(theta, q)
    Rb, pb, _ = slow.forward(theta, q)
    _close(Ra, Rb)
    _close(pa, pb)


@needs_kernel
@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), scale=st.sampled_from([1e-4, 1e-2, 0.3, 2.0]))
def test_agreement_fuzz(seed, scale):
    """Random parameter values, large ones too, and random configurations: still 1e-12."""
    from pincal.robot import load_robot

    robot = _fuzz_robot(load_robot)
    ps, fast, slow = _pair(robot, "placements", False)
    rng = np.random.default_rng(seed)
    theta = ps.nominal + rng.normal(scale=scale, size=len(ps))
    poses = _noisy_poses(slow, theta, rng, n=5)
    a = PoseBlock(fast, poses).evaluation(theta)
    b = PoseBlock(slow, poses).evaluation(theta)
    _close(a.residual, b.residual, 1e-11)
    _close(a.jacobian, b.jacobian, 1e-11)


_ROBOTS: dict[str, object] = {}


def _fuzz_robot(load_robot):
    if "ur5" not in _ROBOTS:
        _ROBOTS["ur5"] = load_robot("ur5")
    return _ROBOTS["ur5"]


@needs_kernel
def test_threads_give_the_same_bits(linkage, monkeypatch):
    """Splitting a large evaluation across threads changes no bit of the result."""
    ps = make_preset("paper", linkage)
    model = CalibrationModel(linkage, ps)
    rng = np.random.default_rng(0)
    poses = _noisy_poses(model, ps.nominal, rng, n=4000)
    results = []
    for n in ("1", "2", "3"):
        monkeypatch.setenv("PINCAL_THREADS", n)
        ev = PoseBlock(model, poses).evaluation(ps.nominal, np.flatnonzero(ps.free_mask))
        results.append(ev)
    for ev in results[1:]:
        assert np.array_equal(ev.residual, results[0].residual)
        assert np.array_equal(ev.jacobian, results[0].jacobian)


@needs_kernel
def test_unknown_joint_stays_on_python():
    """A tree with a joint the kernel does not know (spherical) gets no kernel, and no error."""
    model = pin.Model()
    model.addJoint(0, pin.JointModelSpherical(), pin.SE3.Identity(), "ball")
    assert kernel.Kernel.of(model) is None
    model = pin.Model()
    j = model.addJoint(0, pin.JointModelRevoluteUnaligned(np.array([0.0, 0.6, 0.8])), pin.SE3.Random(), "a")
    model.addJoint(j, pin.JointModelPZ(), pin.SE3.Random(), "b")
    k = kernel.Kernel.of(model)
    assert k is not None and k.nq == 2


@needs_kernel
def test_kernel_matches_pinocchio_directly():
    """Unaligned and prismatic joints: the kernel's frames and regressor-chained twists vs Pinocchio."""
    model = pin.Model()
    j1 = model.addJoint(0, pin.JointModelRevoluteUnaligned(np.array([0.0, 0.6, 0.8])), pin.SE3.Random(), "a")
    j2 = model.addJoint(j1, pin.JointModelPrismaticUnaligned(np.array([0.6, 0.0, 0.8])), pin.SE3.Random(), "b")
    j3 = model.addJoint(j2, pin.JointModelRUBY(), pin.SE3.Random(), "c")
    fp = pin.SE3.Random()
    model.addFrame(pin.Frame("tool", j3, fp, pin.FrameType.OP_FRAME))
    fid = model.getFrameId("tool")
    k, maps, B = _direct_kernel(model, j3, fp)
    data = model.createData()
    Q = np.array([pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq)) for _ in range(6)])
    out = k.evaluate_theta(np.zeros(B.shape[1]), Q, maps, B.shape[1])
    for i, q in enumerate(Q):
        pin.forwardKinematics(model, data, q)
        K = pin.computeFrameKinematicRegressor(model, data, fid, pin.LOCAL)
        oMf = data.oMf[fid]
        np.testing.assert_allclose(out["R"][i], oMf.rotation, atol=1e-13)
        np.testing.assert_allclose(out["p"][i], oMf.translation, atol=1e-13)
        np.testing.assert_allclose(out["G"][i], K @ B, atol=1e-12)


@needs_kernel
def test_bad_shapes_are_refused():
    """Wrong array shapes are a clear error, never a read past an array."""
    model = pin.Model()
    model.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "a")
    k, maps, B = _direct_kernel(model, 1, pin.SE3.Identity())
    theta = np.zeros(6)
    with pytest.raises(ValueError, match="targets: joint_rows must be"):
        k.set_targets(dataclasses.replace(k._targets, joint_rows=np.zeros((2, 12))))
    with pytest.raises(ValueError, match="configurations must have shape"):
        k.evaluate_theta(theta, np.zeros((3, 2)), maps, 6)
    with pytest.raises(ValueError, match="theta must have shape"):
        k.evaluate_theta(np.zeros(5), np.zeros((3, 1)), maps, 6)
    with pytest.raises(ValueError, match="column positions outside 0..5"):  # position 7 of 6
        k.evaluate_theta(theta, np.zeros((3, 1)), {"joint": (maps["joint"][0], np.arange(2, 8, dtype=np.intc))}, 6)
    with pytest.raises(ValueError, match="joint map must be"):
        k.evaluate_theta(theta, np.zeros((3, 1)), {"joint": (np.eye(5), np.arange(5, dtype=np.intc))}, 6)
    with pytest.raises(ValueError, match="configurations must be real"):
        k.evaluate_theta(theta, np.zeros((3, 1), dtype=complex), maps, 6)


@needs_kernel
def test_copies_and_pickles_rebuild_the_kernel(linkage):
    """copy, deepcopy and pickle of a kernel or a model give a new C++ kernel (no shared handle)."""
    import copy
    import gc
    import pickle

    ps = make_preset("paper", linkage)
    model = CalibrationModel(linkage, ps)
    rng = np.random.default_rng(4)
    poses = _noisy_poses(model, ps.nominal, rng, n=10)
    ref = PoseBlock(model, poses).evaluation(ps.nominal)
    k2 = copy.copy(model.kernel)
    assert k2 is not None and k2._handle != model.kernel._handle
    del k2
    gc.collect()  # freeing the copy must not free the model's kernel
    for other in (copy.deepcopy(model), pickle.loads(pickle.dumps(model))):
        assert other.compiled and other.kernel._handle != model.kernel._handle
        ev = PoseBlock(other, poses).evaluation(ps.nominal)
        assert np.array_equal(ev.residual, ref.residual) and np.array_equal(ev.jacobian, ref.jacobian)
    again = PoseBlock(model, poses).evaluation(ps.nominal)
    assert np.array_equal(again.jacobian, ref.jacobian)
    with kernel.use(False):  # unpickled where the kernel is switched off: the Python path
        assert not pickle.loads(pickle.dumps(model)).compiled


@pytest.mark.parametrize("compiled", [True, False])
def test_one_model_from_several_threads(linkage, compiled):
    """Evaluations of one model from several Python threads equal the serial ones."""
    from concurrent.futures import ThreadPoolExecutor

    if compiled and not kernel.available():
        pytest.skip("the compiled kernel was not built")
    ps = make_preset("paper", linkage)
    with kernel.use(compiled):
        model = CalibrationModel(linkage, ps)
    rng = np.random.default_rng(6)
    poses = _noisy_poses(model, ps.nominal, rng, n=1500)
    thetas = [ps.nominal + rng.normal(scale=0.01, size=len(ps)) for _ in range(6)]
    cols = np.flatnonzero(ps.free_mask)
    serial = [PoseBlock(model, poses).evaluation(t, cols) for t in thetas]
    with ThreadPoolExecutor(4) as pool:
        parallel = list(pool.map(lambda t: PoseBlock(model, poses).evaluation(t, cols), thetas * 2))
    for a, b in zip(parallel, serial * 2, strict=True):
        assert np.array_equal(a.residual, b.residual) and np.array_equal(a.jacobian, b.jacobian)


@needs_kernel
def test_arguments_that_would_narrow_are_refused():
    """Frame joints that are not an int in range, boolean or float column positions, complex Q."""
    model = pin.Model()
    model.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "a")
    k, maps, _ = _direct_kernel(model, 1, pin.SE3.Identity())
    for bad in (2**32 + 1, 2**64, 1.7, -1, 2):
        with pytest.raises(ValueError, match="frame_joint must be"):
            k.set_targets(dataclasses.replace(k._targets, frame_joint=bad))
    S = maps["joint"][0]
    for where in (np.ones(6, dtype=bool), np.arange(6.0)):
        with pytest.raises(ValueError, match="joint map must be"):
            k.evaluate_theta(np.zeros(6), np.zeros((3, 1)), {"joint": (S, where)}, 6)
    with pytest.raises(ValueError, match="real numbers"):
        k.evaluate_theta(np.zeros(6), np.zeros((3, 1), dtype=complex), maps, 6)


@needs_kernel
def test_bad_thread_counts_fall_back_with_a_warning(monkeypatch, caplog):
    """PINCAL_THREADS that is not a whole number >= 1 uses every core and says so."""
    for value in ("abc", "0", "-3"):
        kernel._warn_threads.cache_clear()
        monkeypatch.setenv("PINCAL_THREADS", value)
        with caplog.at_level("WARNING", logger="pincal"):
            assert kernel.threads() == (os.cpu_count() or 1)
        assert f"PINCAL_THREADS={value!r}" in caplog.text
    monkeypatch.setenv("PINCAL_THREADS", "3")
    assert kernel.threads() == 3


@needs_kernel
def test_frame_on_the_universe_has_no_joint_twists():
    """A frame on joint 0 (the universe): zero joint twists, as on the Python path, not an error."""
    model = pin.Model()
    model.addJoint(0, pin.JointModelRZ(), pin.SE3.Random(), "a")
    fp = pin.SE3.Random()
    k, maps, _ = _direct_kernel(model, 0, fp)
    out = k.evaluate_theta(np.zeros(6), np.array([[0.3], [1.0], [-2.0]]), maps, 6)
    assert np.array_equal(out["G"], np.zeros((3, 6, 6)))
    for i in range(3):  # the universe does not move: every configuration sees the frame's own placement
        np.testing.assert_allclose(out["p"][i], fp.translation, atol=1e-15)
        np.testing.assert_allclose(out["R"][i], fp.rotation, atol=1e-15)


@needs_kernel
def test_results_deep_copy_and_pickle(linkage):
    """A calibration result survives deepcopy and pickle with a working kernel behind it."""
    import copy
    import pickle

    from pincal.calibrate import calibrate

    ps = make_preset("paper", linkage)
    model = CalibrationModel(linkage, ps)
    poses = _noisy_poses(model, ps.nominal, np.random.default_rng(8), n=30)
    result = calibrate(model, poses)
    for other in (copy.deepcopy(result), pickle.loads(pickle.dumps(result))):
        assert other.model.compiled and other.model.kernel._handle != model.kernel._handle
        again = PoseBlock(other.model, poses).evaluation(result.values)
        assert np.array_equal(again.residual, PoseBlock(model, poses).evaluation(result.values).residual)
    shallow = copy.copy(model)
    assert shallow.kernel is model.kernel and shallow._lock is model._lock


def test_kernel_of_another_interface_is_not_loaded():
    """The wrapper's interface number is the library's (a stale build would be refused)."""
    import re
    from pathlib import Path

    source = (Path(kernel.__file__).parent / "_kernel.cpp").read_text()
    assert int(re.search(r"#define PINCAL_KERNEL_ABI (\d+)", source).group(1)) == kernel._ABI
    if kernel.available():
        assert kernel._library().pincal_kernel_abi() == kernel._ABI


@needs_kernel
@pytest.mark.parametrize("angle", [0.0, 1e-7, 5e-5, 2e-4, 1.0, np.pi - 1e-2, np.pi - 5e-4, np.pi - 1e-7])
def test_log_branches_agree(linkage, angle):
    """Rotation errors at zero, in the small-angle series, near pi (Pinocchio's branch) and between."""
    from pincal.poses import PoseSet
    from pincal.rigid import matrix_to_quat

    ps = make_preset("paper", linkage)
    _, fast, slow = _pair(linkage, "paper", False)
    rng = np.random.default_rng(9)
    theta = ps.nominal + rng.normal(scale=0.01, size=len(ps))
    q = np.array([linkage.random_configuration(rng) for _ in range(12)])
    R, p = slow.predict(theta, q)
    axes = rng.normal(size=(12, 3))
    axes /= np.linalg.norm(axes, axis=1)[:, None]
    R_meas = R @ np.array([pin.exp3(angle * a) for a in axes])
    poses = PoseSet(linkage.joint_names, tuple(f"p{i}" for i in range(12)), q, p, matrix_to_quat(R_meas))
    a = PoseBlock(fast, poses).evaluation(theta)
    b = PoseBlock(slow, poses).evaluation(theta)
    _close(a.rotation_error, b.rotation_error)
    _close(a.residual, b.residual)
    _close(a.jacobian, b.jacobian)


@needs_kernel
def test_remembered_addresses_follow_the_arrays(linkage):
    """A remembered address is never used for another array (a new array of a dead one's id)."""
    ps = make_preset("paper", linkage)
    model = CalibrationModel(linkage, ps)
    rng = np.random.default_rng(3)
    cols = np.flatnonzero(ps.free_mask)
    for _ in range(80):  # more arrays than the cache holds; ids of dead arrays are reused
        poses = _noisy_poses(model, ps.nominal, rng, n=int(rng.integers(1, 8)))
        fast = PoseBlock(model, poses).evaluation(ps.nominal, cols)
        with kernel.use(False):
            slow = PoseBlock(CalibrationModel(linkage, ps), poses).evaluation(ps.nominal, cols)
        _close(fast.residual, slow.residual)
        _close(fast.jacobian, slow.jacobian)
        if rng.random() < 0.1:
            kernel._addresses.clear()


@needs_kernel
def test_the_jacobian_has_its_own_buffer(linkage):
    """Dropping the Jacobian frees it: the small outputs do not share its memory."""
    ps = make_preset("paper", linkage)
    model = CalibrationModel(linkage, ps)
    poses = _noisy_poses(model, ps.nominal, np.random.default_rng(4), n=50)
    ev = PoseBlock(model, poses).evaluation(ps.nominal, np.flatnonzero(ps.free_mask))
    for small in (ev.residual, ev.position_error, ev.rotation_error):
        assert not np.shares_memory(small, ev.jacobian)
    assert ev.jacobian.base is None or ev.jacobian.base.size == ev.jacobian.size


@needs_kernel
@settings(max_examples=200, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    m=st.integers(1, 40),
    n=st.integers(1, 25),
    duplicates=st.integers(0, 4),
    spread=st.sampled_from([0.0, 1.0, 6.0]),
)
def test_pivoted_columns_agree(seed, m, n, duplicates, spread):
    """The compiled pivoting picks the columns the Python one picks (ties, rank deficiency, scales)."""
    from pincal.identifiability import _pivoted_columns_python, pivoted_columns

    rng = np.random.default_rng(seed)
    A = rng.standard_normal((m, n)) * 10.0 ** rng.uniform(-spread, spread, n)
    for _ in range(min(duplicates, n - 1)):  # exact copies (a tie) and combinations (a deficiency)
        i, j = rng.choice(n, 2, replace=False)
        A[:, j] = A[:, i] if rng.random() < 0.5 else A[:, i] + rng.standard_normal() * A[:, (i + 1) % n]
    s = np.linalg.svd(A, compute_uv=False)
    rank = int(np.sum(s > 1e-9 * s[0])) if s[0] > 0 else 0
    expected = _pivoted_columns_python(A, rank, 1e-2)
    got = pivoted_columns(A, rank)
    assert got.dtype == expected.dtype and np.array_equal(got, expected)
    with kernel.use(False):
        assert np.array_equal(pivoted_columns(A, rank), expected)


@needs_kernel
def test_pivoted_columns_leave_nan_to_python():
    """A NaN (or an all-zero step) is not decided in C++: the Python version runs and says what it says."""
    assert kernel.pivoted_columns(np.array([[np.nan, 1.0], [0.0, 1.0]]), 2, 1e-2) is None
    assert kernel.pivoted_columns(np.zeros((3, 2)), 1, 1e-2) is None
    assert np.array_equal(kernel.pivoted_columns(np.eye(3)[:, ::-1], 3, 1e-2), [0, 1, 2])


@needs_kernel
def test_evaluate_theta_refuses_what_it_cannot_read(linkage):
    """Bad chain arguments are clear ValueErrors, never other columns or another joint.

    Strided column positions, unknown kinds, bad column counts, complex theta, a frame joint
    that would wrap.
    """
    import dataclasses

    ps = make_preset("paper", linkage)
    model = CalibrationModel(linkage, ps)
    k = model.kernel
    cols = np.flatnonzero(ps.free_mask)
    maps = model._twist_plan(cols).kernel_maps
    Q = linkage.expand_many(np.zeros((3, linkage.nq)))
    S, w = maps["joint"]
    bad = [
        ({**maps, "joint": (S, np.repeat(w, 2)[::2])}, cols.size, ps.nominal),  # equal values, strided
        ({**maps, "joints": (S, w)}, cols.size, ps.nominal),
        ({**maps, "joint": (S.tolist(), w)}, cols.size, ps.nominal),
        (maps, -1, ps.nominal),
        (maps, 2.5, ps.nominal),
        (maps, cols.size, ps.nominal + 0j),
    ]
    for m, n, theta in bad:
        with pytest.raises(ValueError):
            k.evaluate_theta(theta, Q, m, n)
    for frame_joint in (2**32 + 1, -(2**32) + 1, 1.5, k.njoints + 1, -1):
        with pytest.raises(ValueError):
            k.set_targets(dataclasses.replace(k._targets, frame_joint=frame_joint))
    good = k.evaluate_theta(ps.nominal, Q, maps, cols.size)  # the kernel is intact after the refusals
    with kernel.use(False):
        slow = CalibrationModel(linkage, ps).predict_frames(ps.nominal, np.zeros((3, linkage.nq)), cols, twists=True)
    _close(good["G"], slow.twists)


@needs_kernel
@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(1, 25),
    bounds=st.sampled_from(["none", "wide", "tight", "active"]),
    mu=st.sampled_from([1e-12, 1e-6, 1.0, 1e3]),
)
def test_lm_step_agrees_with_python(seed, n, bounds, mu):
    """LM's damped step in C++ is the Python step (active set, stops on bounds, clipping, prediction)."""
    from pincal import solvers

    rng = np.random.default_rng(seed)
    B = rng.standard_normal((n + 3, n))
    A = B.T @ B
    g = rng.standard_normal(n)
    z = rng.standard_normal(n)
    if bounds == "none":
        lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
    else:
        half = {"wide": 10.0, "tight": 0.05, "active": 0.3}[bounds]
        lo, hi = z - half * rng.uniform(0.1, 1.0, n), z + half * rng.uniform(0.1, 1.0, n)
        if bounds == "active":  # some variables on a bound
            on = rng.random(n) < 0.4
            z = np.where(on & (rng.random(n) < 0.5), lo, np.where(on, hi, z))
    here = solvers._Linear(z, z, 1.0, A, g)
    bounded = bounds != "none"
    compiled = kernel.lm_step(A, g, mu, z, lo, hi, bounded)
    assert compiled is not None
    with kernel.use(False):
        assert kernel.lm_step(A, g, mu, z, lo, hi, bounded) is None
        z_py, pred_py = solvers._trial_step(here, mu, lo, hi, bounded)
    z_c, pred_c = compiled
    scale = max(1.0, float(np.max(np.abs(z_py))))
    assert np.max(np.abs(z_c - z_py)) <= 1e-8 * scale
    assert abs(pred_c - pred_py) <= 1e-8 * max(1.0, abs(pred_py))
    assert np.all(z_c >= lo) and np.all(z_c <= hi)


@needs_kernel
def test_register_loop_agrees_with_python(linkage, monkeypatch):
    """The registration's alternation in C++ gives the Python loop's base and tool (ur5 and the linkage)."""
    from pincal.frames import register_frames
    from pincal.robot import load_robot
    from pincal.synthetic import sample_configurations, simulate_pose_set

    results = []
    original = kernel.register_loop

    def counted(*args):  # noqa: ANN002, ANN202
        results.append(original(*args))
        return results[-1]

    monkeypatch.setattr(kernel, "register_loop", counted)
    for robot, preset in ((load_robot("ur5"), "offsets"), (linkage, "registration")):
        for position_only in (True, False):
            model = CalibrationModel(robot, make_preset(preset, robot, position_only))
            rng = np.random.default_rng(7)
            truth = model.parameters.nominal + rng.normal(scale=1e-2, size=len(model.parameters))
            q = sample_configurations(model, 25, rng)
            poses = simulate_pose_set(model, truth, q, rng, 1e-4, 1e-3, position_only)
            fast = register_frames(model, poses)
            with kernel.use(False):
                slow = register_frames(CalibrationModel(robot, model.parameters), poses)
            assert fast.keys() == slow.keys()
            for name in fast:
                assert abs(fast[name] - slow[name]) <= 1e-10 * max(1.0, abs(slow[name])), name
    assert results and all(r is not None for r in results[::2])  # the C++ loop ran (the Python one: None)


def test_kernel_switch_values(caplog):
    """PINCAL_KERNEL: the off values switch it off, the on values keep it on, anything else warns."""
    for value in ("python", "0", "OFF", " no ", "false"):
        assert not kernel._kernel_switch(value)
    for value in ("", "1", "on", "Yes", "true", "kernel"):
        assert kernel._kernel_switch(value)
    assert not caplog.records
    with caplog.at_level("WARNING", logger="pincal"):
        assert kernel._kernel_switch("pyhton")
    assert "PINCAL_KERNEL='pyhton'" in caplog.text and "stays on" in caplog.text


def _paper_pass_inputs(linkage, seed, m):
    """What the tests of a prepared pass need: the paper preset's kernel on the linkage and more.

    Its free columns and their maps, ``m`` random configurations and measured poses.
    """
    ps = make_preset("paper", linkage)
    model = CalibrationModel(linkage, ps)
    cols = np.flatnonzero(ps.free_mask)
    rng = np.random.default_rng(seed)
    Q = linkage.expand_many(rng.uniform(-0.5, 0.5, (m, linkage.nq)))
    measured = (rng.normal(size=(m, 3)), np.array([pin.exp3(rng.normal(size=3)) for _ in range(m)]))
    return ps, model.kernel, cols, model._twist_plan(cols).kernel_maps, rng, Q, measured


@needs_kernel
def test_a_prepared_pass_is_evaluate_theta(linkage):
    """A pass prepared once and called again gives a fresh pass's numbers at every theta, in arrays of its own."""
    ps, k, cols, maps, rng, Q, measured = _paper_pass_inputs(linkage, seed=5, m=7)
    run = k.prepare(Q, maps, cols.size, measured=measured, length=0.3)
    first = run(ps.nominal)
    kept = {name: a.copy() for name, a in first.items()}
    for theta in (ps.nominal, ps.nominal + rng.normal(scale=1e-2, size=ps.nominal.size)):
        got = run(theta)
        want = k.evaluate_theta(theta, Q, maps, cols.size, measured=measured, length=0.3)
        assert set(got) == set(want) == {"R", "p", "G", "residual", "J", "e_p", "e_r"}
        for name in want:
            np.testing.assert_array_equal(got[name], want[name])
    for name, a in first.items():  # later calls wrote into arrays of their own
        np.testing.assert_array_equal(a, kept[name])
    with pytest.raises(ValueError, match="theta must have shape"):
        run(ps.nominal[:-1])
    with pytest.raises(ValueError, match="theta must be real"):
        run(ps.nominal + 0j)
    with pytest.raises(ValueError, match="measured positions"):
        k.prepare(Q, maps, cols.size, measured=(measured[0][:3], None))


@needs_kernel
@pytest.mark.parametrize("kinematic", [False, True])
def test_both_jacobians_of_one_pass_are_those_of_two(linkage, kinematic):
    """``both``: the other Jacobian of the same pass is, to the bit, the one of a pass of its own."""
    ps, k, cols, maps, rng, Q, measured = _paper_pass_inputs(linkage, seed=6, m=9)
    args = (ps.nominal, Q, maps, cols.size)
    both = k.evaluate_theta(*args, measured=measured, length=0.3, kinematic=kinematic, both=True)
    this = k.evaluate_theta(*args, measured=measured, length=0.3, kinematic=kinematic)
    other = k.evaluate_theta(*args, measured=measured, length=0.3, kinematic=not kinematic)
    np.testing.assert_array_equal(both["J"], this["J"])
    np.testing.assert_array_equal(both["J_other"], other["J"])
    assert not np.array_equal(this["J"], other["J"])  # (the two differ: the rotation rows)


@needs_kernel
def test_the_loop_runs_only_on_a_pass_of_measured_rows(linkage):
    """A pass with frames, the kinematic Jacobian or both Jacobians is not one the loop can solve: None."""
    ps, k, cols, maps, rng, Q, measured = _paper_pass_inputs(linkage, seed=7, m=9)
    n = cols.size
    args = (ps.nominal, cols, np.zeros(n), np.ones(n), np.full(n, -np.inf), np.full(n, np.inf), False)
    options = (10, 1e-12, 1e-12, 1e-10, 1e-13, 0.0, 1e-9, 10)
    for flags in ({"frames": True}, {"frames": False, "kinematic": True}, {"frames": False, "both": True}):
        run = k.prepare(Q, maps, n, measured=measured, length=0.3, **flags)
        assert run.levenberg_marquardt(*args, options, ps.nominal[cols]) is None, flags
    run = k.prepare(Q, maps, n, measured=measured, length=0.3, frames=False)
    out = run.levenberg_marquardt(*args, options, ps.nominal[cols])
    assert out is not None and "R" not in out and "p" not in out
