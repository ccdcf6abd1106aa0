"""Base and tool frames from data: registration and the base frame of eq. (12)."""

from __future__ import annotations

import numpy as np

from pincal.calibration_model import CalibrationModel
from pincal.frames import eq13_rpy, estimate_base_frame
from pincal.paper_data import TABLE2
from pincal.parameters import base_pose
from pincal.presets import paper_preset
from pincal.synthetic import simulate_pose_set


def test_eq13_rpy():
    """The RPY of the paper's matrix (13) is -1.564, 0.950, 1.596 (Table 4's nominal)."""
    v = eq13_rpy()
    assert (round(v["Rx"], 3), round(v["Ry"], 3), round(v["Rz"], 3)) == (-1.564, 0.950, 1.596)


def test_base_frame_exact_without_noise(linkage):
    """Both base-frame estimates are exact on noise-free Table 2 poses."""
    model = CalibrationModel(linkage, paper_preset(linkage))
    truth = model.parameters.values({"X": 1.1, "Y": 0.2, "Z": -0.3, "Rx": -1.5, "Ry": 0.9, "Rz": 1.6})
    q = np.array([c for c, _, _ in TABLE2])
    est = estimate_base_frame(model, simulate_pose_set(model, truth, q))
    T = base_pose({"X": 1.1, "Y": 0.2, "Z": -0.3, "Rx": -1.5, "Ry": 0.9, "Rz": 1.6})
    assert est.mean.isApprox(T, 1e-10) and est.fit.isApprox(T, 1e-10)
    assert est.rms_translation_m < 1e-10
