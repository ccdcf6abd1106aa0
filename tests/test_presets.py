"""Parameter presets and TOML parameter files."""

from __future__ import annotations

from pathlib import Path

from pincal.model.calibration_model import CalibrationModel
from pincal.model.paper_data import PAPER_BASE
from pincal.model.parameters import base_pose
from pincal.model.presets import paper_preset

ROOT = Path(__file__).resolve().parents[1]


def test_base_nominal_is_eq13(linkage):
    """The paper preset's nominal base frame is eq. (13) (X Y Z Rx Ry Rz of Table 4)."""
    model = CalibrationModel(linkage, paper_preset(linkage))
    T = model.base_pose(model.parameters.nominal)
    assert T.isApprox(base_pose(PAPER_BASE), 1e-12)
