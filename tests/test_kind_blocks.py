"""The measurement kinds' residual blocks: exact Jacobians (robot and nuisance), on ur5, panda and the linkage."""

from __future__ import annotations

import numpy as np
import pytest

from pincal.kinds.nuisance import NuisanceChain, plane_parameters
from pincal.model.parameters import ParameterSet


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
