"""The measurement kinds' residual blocks: exact Jacobians (robot and nuisance), on ur5, panda and the linkage."""

from __future__ import annotations

import numpy as np
import pytest
from kinds_support import check_jacobian, observations, setup_for

from pincal.kinds.nuisance import NuisanceChain, plane_parameters
from pincal.model.parameters import ParameterSet

CASES = [
    ("points", "to-hand"),
    ("plane", "to-hand"),
    ("sphere", "to-hand"),
    ("pixels", "to-hand"),
    ("pixels", "in-hand"),
]


@pytest.mark.parametrize("robot_name", ["ur5", "panda", "linkage"])
@pytest.mark.parametrize("kind,eye", CASES)
def test_jacobian_matches_central_differences(request, robot_name, kind, eye):
    """Each kind's rows have the exact Jacobian over robot and nuisance columns (any subset, any order).

    Checked away from the truth (every parameter moved by ~1e-3), so that no residual vanishes.
    """
    robot = request.getfixturevalue(robot_name)
    if robot_name == "linkage" and eye == "in-hand":
        pytest.skip("the linkage's platform keeps its z axis fixed: a flange camera never looks at a table board")
    _, _, obs, _ = observations(robot, kind, n=12, sigma=1e-4 if kind != "pixels" else 0.3, seed=5, eye=eye)
    setup = setup_for(robot, kind, obs)
    theta = setup.model.parameters.nominal + np.random.default_rng(1).normal(
        scale=1e-3, size=len(setup.model.parameters)
    )
    for block in setup.blocks:
        assert block.evaluate(theta, np.arange(len(theta)), True).residual.size == block.rows
        check_jacobian(block, theta)


@pytest.mark.parametrize("normal", [[0, 0, 1], [1, 0, 0], [0, -1, 0], [0.3, -0.9, 0.2], [-0.5, 0.5, -0.7]])
def test_plane_chain_reproduces_its_plane(normal):
    """A plane's chain r_i r_j t_k has the nominal normal and offset for any orientation (no sign flip)."""
    n = np.array(normal, float) / np.linalg.norm(normal)
    ps = ParameterSet(tuple(plane_parameters("plane.p", n, 0.37, "plane p")))
    chain = NuisanceChain.of(ps, "plane.p")
    P = chain.placement(ps.nominal)
    k = chain.motions[2].axis
    assert np.allclose(P.rotation[:, k], n, atol=1e-12)
    assert abs(float(n @ P.translation) - 0.37) < 1e-12
    assert abs(n[k]) == np.abs(n).max()
