"""The closed-form registration of base and tool: the large-set solver gives the small-set one's answer."""

from __future__ import annotations

import numpy as np

from pincal.kinds import registration
from pincal.kinds.pose_set import PoseSet
from pincal.model.calibration_model import CalibrationModel
from pincal.model.presets import make_preset


def test_tool_point_normal_equations_equal_the_pseudo_inverse(ur5, monkeypatch):
    """Above NORMAL_EQUATIONS_POSES the 6 x 6 normal equations give the pseudo-inverse's tool point to 1e-12 m."""
    model = CalibrationModel(ur5, make_preset("placements", ur5))
    rng = np.random.default_rng(3)
    q = ur5.random_configuration(rng, 0.05, size=400)
    R, p = model.predict(model.parameters.nominal, q)
    t_true = np.array([0.01, -0.02, 0.08])
    P = p + np.einsum("nij,j->ni", R, t_true) + rng.normal(scale=1e-4, size=p.shape)
    poses = PoseSet(ur5.joint_names, tuple(f"p{i}" for i in range(len(q))), q, P)
    small = registration._tool_point(P, p, R, 8, model, poses)
    monkeypatch.setattr(registration, "NORMAL_EQUATIONS_POSES", 10)
    large = registration._tool_point(P, p, R, 8, model, poses)
    assert registration._normal_solver(R) is not None
    assert np.abs(large - small).max() < 1e-12
    assert np.abs(small - t_true).max() < 1e-3


def test_ill_conditioned_normal_equations_fall_back_to_the_pseudo_inverse(ur5):
    """One orientation for every pose (tool and base translation cannot be told apart): no normal solver."""
    R = np.repeat(np.eye(3)[None], 50, axis=0)
    assert registration._normal_solver(R) is None
