"""The calibrated URDF: exact for every robot and preset, ROS-ready, and its delta file."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yourdfpy
from lxml import etree

from pincal.calibration.pipeline import run_calibration
from pincal.exceptions import UsageError
from pincal.kinds.pose_set import simulate_pose_set
from pincal.measurement.mocap import read_mocap_csv, to_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.paper_data import PAPER_UPDATED
from pincal.model.presets import make_preset
from pincal.model.robot import load_robot
from pincal.outputs.delta import delta_yaml
from pincal.outputs.urdf import REFERENCE_LINK, TOOL_LINK, calibrated_urdf, export_urdf, exported_configuration
from pincal.simulation.synthetic import perturb_parameters, sample_configurations

TIAGO = Path(__file__).resolve().parents[2] / "shared" / "data" / "tiago"
needs_tiago = pytest.mark.skipif(not (TIAGO / "tiago_48_schunk.urdf").is_file(), reason=f"TIAGo data not in {TIAGO}")
TOL = 1e-9  # m and rad


def _simulated(robot, position_only=False, n=30, seed=2):
    """Noisy poses of a robot whose placements, base and tool differ from the nominal ones."""
    preset = "paper" if robot.name == "linkage" else "placements"
    model = CalibrationModel(robot, make_preset(preset, robot, position_only))
    ps = model.parameters
    rng = np.random.default_rng(seed)
    if preset == "paper":
        truth = ps.values(PAPER_UPDATED)
    else:
        truth = perturb_parameters(ps, rng, 1e-3, 2e-3)
        truth[ps.index("tool.z")] += 0.08  # a marker body 8 cm beyond the flange
        truth[ps.index("X")] += 0.7
    q = sample_configurations(model, n, rng)
    return simulate_pose_set(model, truth, q, rng, 1e-4, 1e-3, position_only=position_only)


def _pinocchio_frames(path: Path, exported, robot, q: np.ndarray) -> list[pin.SE3]:
    model = pin.buildModelFromUrdf(str(path), mimic=bool(robot.couplings))
    data = model.createData()
    meas, ref = model.getFrameId(exported.measured_frame), model.getFrameId(exported.reference_frame)
    out = []
    for qk in q:
        pin.framesForwardKinematics(model, data, exported_configuration(model, robot.joint_names, qk))
        out.append(data.oMf[ref].actInv(data.oMf[meas]))
    return out


def _yourdfpy_frames(path: Path, exported, robot, q: np.ndarray) -> list[np.ndarray]:
    urdf = yourdfpy.URDF.load(str(path), build_scene_graph=True, load_meshes=False)
    out = []
    for qk in q:
        urdf.update_cfg(dict(zip(robot.joint_names, (float(v) for v in qk), strict=True)))
        out.append(urdf.get_transform(exported.measured_frame, exported.reference_frame))
    return out


def _assert_exact(run, tmp_path: Path) -> None:
    """Pinocchio and yourdfpy FK of the exported file = CalibrationModel.predict at every pose."""
    result = run.result
    robot = result.model.robot
    exported = calibrated_urdf(result)
    path = tmp_path / "calibrated.urdf"
    path.write_text(exported.text)
    poses = run.poses
    R, p = result.model.predict(result.values, poses.q)
    for k, T in enumerate(_pinocchio_frames(path, exported, robot, poses.q)):
        assert np.linalg.norm(T.translation - p[k]) < TOL, f"pinocchio pose {k}"
        assert np.linalg.norm(pin.log3(R[k].T @ T.rotation)) < TOL, f"pinocchio pose {k}"
    for k, H in enumerate(_yourdfpy_frames(path, exported, robot, poses.q)):
        assert np.linalg.norm(H[:3, 3] - p[k]) < TOL, f"yourdfpy pose {k}"
        assert np.linalg.norm(pin.log3(R[k].T @ H[:3, :3])) < TOL, f"yourdfpy pose {k}"
    # not vacuous: the source URDF's own frame (no base, no tool, no correction) is far from it
    p_src = np.array([robot.fk(q).translation for q in poses.q])
    assert np.abs(p_src - p).max() > 1e-3


@pytest.mark.parametrize("preset", ["paper", "offsets", "placements", "registration"])
@pytest.mark.parametrize("base", ["auto", "paper"])
def test_linkage_every_preset(linkage, preset, base, tmp_path):
    """Linkage, every preset, base registered or the paper's: the exported file is the calibrated model."""
    poses = _simulated(linkage)
    run = run_calibration(poses, robot=linkage, preset=preset, base=base)
    _assert_exact(run, tmp_path)


@pytest.mark.parametrize("robot_name", ["ur5", "panda"])
@pytest.mark.parametrize("preset", ["offsets", "placements"])
@pytest.mark.parametrize("position_only", [False, True])
def test_serial_robots(robot_name, preset, position_only, request, tmp_path):
    """ur5 and panda, offsets and placements, full poses and points: the file is the calibrated model."""
    robot = request.getfixturevalue(robot_name)
    run = run_calibration(_simulated(robot, position_only), robot=robot, preset=preset)
    _assert_exact(run, tmp_path)
    exported = calibrated_urdf(run.result)
    assert exported.measured_frame == TOOL_LINK and exported.reference_frame == REFERENCE_LINK
    # the robot's own frames keep their meaning: the flange frame's fixed joint is untouched
    roles = {c.joint: c.role for c in exported.changes}
    assert set(roles.values()) <= {"joint", "tool", "reference"}


@needs_tiago
@pytest.mark.parametrize("points,preset", [((1,), "offsets"), ((1, 2, 3, 4), "placements")])
def test_tiago(points, preset, tmp_path):
    """TIAGo measured at arm_7_link (child of a revolute joint), torso held: exact, points and full poses."""
    poses = to_pose_set(read_mocap_csv(TIAGO / "qualisys_2021-11-30_static_postures.csv"), points)
    run = run_calibration(poses, robot=TIAGO / "tiago_48_schunk.urdf", frame="arm_7_link", preset=preset)
    _assert_exact(run, tmp_path)


def test_source_kept_as_it_was(ur5, tmp_path, caplog):
    """Names, limits, transmissions, Gazebo tags and mesh references verbatim; only origins change."""
    run = run_calibration(_simulated(ur5), robot=ur5, preset="offsets")
    out = export_urdf(run.result, tmp_path / "ur5.urdf")
    src = etree.parse(str(ur5.urdf_path)).getroot()
    new = etree.parse(str(out)).getroot()
    meshes = [m.get("filename") for m in src.iter("mesh")]
    assert meshes and [m.get("filename") for m in new.iter("mesh")] == meshes
    assert all(m.startswith("package://") for m in meshes)
    for tag in ("transmission", "gazebo", "link"):
        assert len(new.findall(tag)) == len(src.findall(tag)) + (2 if tag == "link" else 0)

    def without_origin(joint):
        joint = etree.fromstring(etree.tostring(joint))
        for o in joint.findall("origin"):
            joint.remove(o)
        return etree.tostring(joint, method="c14n")

    for a, b in zip(src.findall("joint"), new.findall("joint"), strict=False):
        assert without_origin(a) == without_origin(b)  # type, axis, limits, dynamics, mimic, parent, child
    with pytest.raises(UsageError, match="refusing to overwrite input"):
        export_urdf(run.result, ur5.urdf_path)


def test_linkage_mimic_and_relative_meshes(linkage, tmp_path, caplog):
    """The mimic tag survives; relative mesh references stay relative, with a note when written elsewhere."""
    run = run_calibration(_simulated(linkage), robot=linkage)
    with caplog.at_level(logging.INFO, logger="pincal"):
        out = export_urdf(run.result, tmp_path / "c.urdf")
    assert pin.buildModelFromUrdf(str(out), mimic=True).nq == 4
    assert "<mimic" in out.read_text() and 'filename="meshes/' in out.read_text()
    assert any("kept relative to" in r.getMessage() for r in caplog.records)


def _xacro_of(source_text: str, delta_name: str, changes) -> str:
    """The source URDF as a xacro whose calibrated origins come from the delta YAML (docs/ros.md)."""
    root = etree.fromstring(source_text.encode())
    root.set("name", root.get("name", "robot"))
    joints = {j.get("name"): j for j in root.findall("joint")}
    for c in changes:
        if c.added:
            continue
        origin = joints[c.joint].find("origin")
        if origin is None:
            origin = etree.SubElement(joints[c.joint], "origin")
        origin.set("xyz", f"${{cal['joints']['{c.joint}']['xyz']}}")
        origin.set("rpy", f"${{cal['joints']['{c.joint}']['rpy']}}")
    text = etree.tostring(root).decode()
    head = text.index(">") + 1
    extra = f'<xacro:property name="cal" value="${{xacro.load_yaml(\'{delta_name}\')}}"/>'
    for role in ("tool", "reference"):
        extra += (
            f"<joint name=\"${{cal['{role}']['joint']}}\" type=\"fixed\">"
            f"<parent link=\"${{cal['{role}']['parent']}}\"/><child link=\"${{cal['{role}']['child']}}\"/>"
            f"<origin xyz=\"${{cal['{role}']['xyz']}}\" rpy=\"${{cal['{role}']['rpy']}}\"/></joint>"
            f"<link name=\"${{cal['{role}']['child']}}\"/>"
        )
    if "xmlns:xacro" not in text[:head]:
        text = text.replace("<robot", '<robot xmlns:xacro="http://www.ros.org/wiki/xacro"', 1)
        head = text.index(">") + 1
    return text[:head] + extra + text[head:]


def test_delta_applied_in_a_xacro_is_the_calibrated_urdf(ur5, tmp_path):
    """The delta YAML, loaded by a xacro of the source, reproduces the calibrated model (to 1e-9)."""
    import yaml

    run = run_calibration(_simulated(ur5), robot=ur5, preset="placements")
    exported = calibrated_urdf(run.result)
    (tmp_path / "delta.yaml").write_text(delta_yaml(exported, "ur5", "test"))
    doc = yaml.safe_load((tmp_path / "delta.yaml").read_text())
    assert doc["measured_frame"] == TOOL_LINK
    assert set(doc["joints"]) == {c.joint for c in exported.changes if not c.added}
    xacro_file = tmp_path / "ur5.urdf.xacro"
    xacro_file.write_text(_xacro_of(ur5.urdf_path.read_text(), str(tmp_path / "delta.yaml"), exported.changes))
    # a .urdf.xacro is a robot wherever a URDF is: load_robot expands it
    from_xacro = load_robot(xacro_file, TOOL_LINK)
    q = run.poses.q
    R, p = run.result.model.predict(run.result.values, q)
    data = from_xacro.twin.createData()
    fid, ref = from_xacro.frame_id(TOOL_LINK), from_xacro.frame_id(REFERENCE_LINK)
    for k in range(len(q)):
        pin.framesForwardKinematics(from_xacro.twin, data, from_xacro.expand(q[k]))
        T = data.oMf[ref].actInv(data.oMf[fid])
        assert np.linalg.norm(T.translation - p[k]) < TOL and np.linalg.norm(pin.log3(R[k].T @ T.rotation)) < TOL
    assert from_xacro.nq == ur5.nq


def test_xacro_robot_through_the_command_line(ur5, tmp_path):
    """A .urdf.xacro robot works wherever a URDF does: calibrate (--urdf, --json) and view."""
    from pincal.cli import main
    from pincal.kinds.pose_set import write_pose_set

    text = ur5.urdf_path.read_text()
    if "xmlns:xacro" not in text[: text.index(">", text.index("<robot")) + 1]:
        text = text.replace("<robot", '<robot xmlns:xacro="http://www.ros.org/wiki/xacro"', 1)
    text = text.replace('xyz="0.0 0.0 0.089159"', 'xyz="0.0 0.0 ${shoulder_height}"', 1)
    assert "${shoulder_height}" in text
    head = text.index(">", text.index("<robot")) + 1
    text = text[:head] + '<xacro:property name="shoulder_height" value="0.089159"/>' + text[head:]
    xacro_file = tmp_path / "ur5.urdf.xacro"
    xacro_file.write_text(text)
    write_pose_set(tmp_path / "p.csv", _simulated(ur5, n=20))
    args = ["calibrate", str(tmp_path / "p.csv"), "--robot", str(xacro_file), "--frame", "tool0", "--preset", "offsets"]
    assert main([*args, "--urdf", str(tmp_path / "c.urdf"), "--json", str(tmp_path / "r.json"), "-q"]) == 0
    assert "${" not in (tmp_path / "c.urdf").read_text()
    assert main(["view", str(tmp_path / "r.json"), "--html", str(tmp_path / "v.html"), "-q"]) == 0
