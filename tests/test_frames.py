"""Base and tool frames from data: registration and the base frame of eq. (12)."""

from __future__ import annotations

import numpy as np

from pincal.calibration.base_frame import eq13_rpy, estimate_base_frame
from pincal.kinds.pose_set import simulate_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.paper_data import TABLE2
from pincal.model.parameters import base_pose
from pincal.model.presets import paper_preset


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


def test_registration_starts_from_a_given_nominal_base(tmp_path, ur5, caplog):
    """A preset's [nominal] base is the registration's start, not replaced: the log says what moved."""
    import logging

    from pincal.calibration.pipeline import build_model
    from pincal.model.parameters import BASE_NAMES
    from pincal.model.presets import make_preset
    from pincal.simulation.synthetic import sample_configurations

    ps = make_preset("offsets", ur5, True)
    model = CalibrationModel(ur5, ps)
    truth = ps.values({"X": 0.5, "Y": -0.2, "Z": 0.1, "Rz": 0.3, "tool.z": 0.1})
    poses = simulate_pose_set(
        model, truth, sample_configurations(model, 30, np.random.default_rng(0)), position_only=True
    )
    toml = tmp_path / "set.toml"
    toml.write_text('preset = "offsets"\n[nominal]\nX = 0.49\nY = -0.21\nZ = 0.1\nRx = 0.0\nRy = 0.0\nRz = 0.29\n')
    with caplog.at_level(logging.INFO, logger="pincal"):
        fitted, mode, nominal = build_model(ur5, str(toml), poses)
    assert mode == "auto" and set(BASE_NAMES) <= set(nominal)
    assert "started from the given nominal values and moved X 0.49 -> 0.5" in caplog.text
    for name in ("X", "Y", "Rz"):
        assert abs(nominal[name] - truth[ps.index(name)]) < 1e-9  # the data decide, from the given start
