"""The calibrated URDF export."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from pincal.calibrate import calibrate
from pincal.calibration_model import CalibrationModel
from pincal.exceptions import UsageError
from pincal.paper_data import PAPER_UPDATED
from pincal.presets import make_preset
from pincal.synthetic import sample_configurations, simulate_pose_set
from pincal.urdf_export import export_urdf

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    "robot_name,preset", [("linkage", "paper"), ("linkage", "placements"), ("ur5", "placements"), ("ur5", "offsets")]
)
def test_urdf_round_trip(robot_name, preset, request, tmp_path):
    """Pinocchio loading the exported URDF reproduces the calibrated FK to 1e-9 m."""
    robot = request.getfixturevalue(robot_name)
    model = CalibrationModel(robot, make_preset(preset, robot))
    ps = model.parameters
    rng = np.random.default_rng(2)
    truth = ps.values(PAPER_UPDATED) if preset == "paper" else ps.nominal + rng.normal(scale=0.01, size=len(ps))
    res = calibrate(model, simulate_pose_set(model, truth, sample_configurations(model, 30, rng)))
    out = export_urdf(res, tmp_path / "sub" / "calibrated.urdf")
    exported = pin.buildModelFromUrdf(str(out), mimic=bool(robot.couplings))
    assert exported.nq == robot.nq
    data = exported.createData()
    fid = exported.getFrameId(robot.frame)
    calibrated = res.calibrated_model()
    dc = calibrated.createData()
    for q in sample_configurations(model, 25, rng):
        pin.framesForwardKinematics(exported, data, q)
        pin.framesForwardKinematics(calibrated, dc, robot.expand(q))
        assert np.linalg.norm(data.oMf[fid].translation - dc.oMf[fid].translation) < 1e-9
        assert np.abs(data.oMf[fid].rotation - dc.oMf[fid].rotation).max() < 1e-9
    # names, limits and mesh files survive; the input is never overwritten
    import yourdfpy

    u = yourdfpy.URDF.load(str(out), build_scene_graph=False, load_meshes=False)
    src = yourdfpy.URDF.load(str(robot.urdf_path), build_scene_graph=False, load_meshes=False)
    assert [j.name for j in u.robot.joints] == [j.name for j in src.robot.joints]
    for link in u.robot.links:
        for v in link.visuals:
            if v.geometry.mesh is not None and not v.geometry.mesh.filename.startswith("package://"):
                assert (out.parent / v.geometry.mesh.filename).is_file()
    with pytest.raises(UsageError, match="refusing to overwrite input"):
        export_urdf(res, robot.urdf_path)
