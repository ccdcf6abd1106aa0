"""Properties every measurement kind has: one decorator runs them over every kind of the registry.

A new kind (a module of :mod:`pincal.kinds` with a ``KINDS`` tuple) gets these tests without an
edit here: its rows' exact Jacobian against central differences, whitening by its noise, its
files read back to the bit, its simulation inside the joint limits, noise-free consistency and
noise-free recovery of the robot's identifiable offsets.
"""

from __future__ import annotations

import numpy as np
import pytest
from kinds_support import check_jacobian, identification_preset, observations, setup_for

from pincal.calibration.identify import calibrate
from pincal.kinds import registry
from pincal.model.configurations import within_limits
from pincal.model.parameters import Kind

#: Every kind of the registry, with the camera's second mount: what ``every_kind`` runs over.
KINDS = [(k.name, "to-hand") for k in registry.kinds()] + [("pixels", "in-hand")]


def every_kind(test=None, robots=("ur5", "panda")):
    """Run ``test(request, robot_name, kind, eye)`` over every registered kind, on ``robots``."""

    def wrap(test):
        test = pytest.mark.parametrize("kind,eye", KINDS, ids=[f"{k}-{e}" for k, e in KINDS])(test)
        return pytest.mark.parametrize("robot_name", list(robots))(test)

    return wrap(test) if test is not None else wrap


def _noise(kind):
    return 0.3 if registry.kind(kind).unit == "px" else 1e-4


@every_kind(robots=("ur5", "panda", "linkage"))
def test_jacobian_against_central_differences(request, robot_name, kind, eye):
    """The rows' Jacobian over every robot and nuisance column (any subset, any order) is central differences'.

    Checked away from the truth (every parameter moved by ~1e-3), so that no residual vanishes.
    """
    robot = request.getfixturevalue(robot_name)
    if robot_name == "linkage" and eye == "in-hand":
        pytest.skip("the linkage's platform keeps its z axis fixed: a flange camera never looks at a table board")
    _, _, data, _ = observations(robot, kind, n=12, sigma=_noise(kind), seed=5, eye=eye)
    setup = setup_for(robot, kind, data)
    ps = setup.model.parameters
    theta = ps.nominal + np.random.default_rng(1).normal(scale=1e-3, size=len(ps))
    for block in setup.blocks:
        assert block.evaluate(theta, np.arange(len(theta)), True).residual.size == block.rows
        check_jacobian(block, theta)


@every_kind
def test_rows_are_whitened_by_the_noise(request, robot_name, kind, eye):
    """Twice the noise halves the rows and their Jacobian; the unweighted errors do not change."""
    robot = request.getfixturevalue(robot_name)
    _, _, data, _ = observations(robot, kind, n=12, sigma=_noise(kind), seed=2, eye=eye)
    setup = setup_for(robot, kind, data)
    model, k = setup.model, registry.kind(kind)
    theta = model.parameters.nominal
    cols = np.arange(len(theta))
    one, two = k.block(model, data, "a", 1e-3), k.block(model, data, "b", 2e-3)
    r1, r2 = one.evaluate(theta, cols), two.evaluate(theta, cols)
    np.testing.assert_allclose(r2.residual, r1.residual / 2, rtol=1e-12, atol=0)
    np.testing.assert_allclose(r2.jacobian, r1.jacobian / 2, rtol=1e-12, atol=0)
    np.testing.assert_array_equal(one.errors(theta), two.errors(theta))


@every_kind
def test_files_read_back_to_the_bit(request, robot_name, kind, eye, tmp_path):
    """What a kind writes (CSV, and TOML when it has settings) reads back as the same data."""
    robot = request.getfixturevalue(robot_name)
    _, _, data, _ = observations(robot, kind, n=12, sigma=_noise(kind), seed=3, eye=eye)
    k = registry.kind(kind)
    path = tmp_path / f"{kind}.csv"
    for suffix, text in k.files(data).items():
        path.with_suffix(suffix).write_text(text)
    back = registry.read_measurement(path)
    assert registry.detect(path.read_text().splitlines()[0].split(",")) is k
    assert back.kind == kind and back.labels == data.labels and back.joint_names == data.joint_names
    np.testing.assert_array_equal(back.q, data.q)
    again = k.files(back)
    assert again == k.files(data)


@every_kind
def test_simulated_configurations_are_inside_the_limits(request, robot_name, kind, eye):
    """A kind's simulation measures at configurations inside the joint limits, labelled in order."""
    robot = request.getfixturevalue(robot_name)
    _, _, data, _ = observations(robot, kind, n=10, sigma=_noise(kind), seed=4, eye=eye)
    assert within_limits(robot, data.q).all()
    assert data.configurations >= 1 and len(data) >= data.configurations
    assert list(data.labels) == sorted(data.labels)


@pytest.mark.slow
@every_kind
def test_noise_free_data_recover_the_identifiable_offsets(request, robot_name, kind, eye):
    """From noise-free data the robot's identifiable joint offsets come back to 1e-8 rad, at full rank."""
    robot = request.getfixturevalue(robot_name)
    truth, theta, data, _ = observations(robot, kind, n=40, sigma=1e-14, eye=eye)
    setup = setup_for(robot, kind, data)
    res = calibrate(setup.model, list(setup.blocks))
    assert res.solver.converged and not res.identifiability.fixed, res.warnings
    offsets = [n for n in res.identifiability.identifiable if res.parameters[n].kind == Kind.OFFSET]
    assert offsets
    worst = max(abs(res.value(n) - theta[truth.parameters.index(n)]) for n in offsets)
    assert worst < 1e-8, worst
    assert identification_preset(robot, kind).name == "offsets"
