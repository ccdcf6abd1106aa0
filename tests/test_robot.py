"""The linkage URDF and the kinematics layer (issue: foundation)."""

from __future__ import annotations

import logging
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yourdfpy
from conftest import assert_close

from pincal.exceptions import (
    ConfigurationError,
    FrameNotFound,
    JointNotFound,
    RobotFileError,
    UnknownRobotError,
)
from pincal.model.paper_data import TABLE2, TABLE2_MISPRINT_PX
from pincal.model.robot import linkage_urdf_path, load_robot, load_urdf

ROOT = Path(__file__).resolve().parents[1]
D1 = 104.85e-3


def _planar(robot):
    """Twin with d1 = d3 = 0 (Table 2 was computed with a planar model)."""
    model = robot.twin.copy()
    for joint in ("j2", "j4"):
        jid = model.getJointId(joint)
        M = pin.SE3(model.jointPlacements[jid])
        M.translation = np.array([M.translation[0], M.translation[1], 0.0])
        model.jointPlacements[jid] = M
    return model


def _fk(model, q_twin, frame="ee"):
    data = model.createData()
    pin.framesForwardKinematics(model, data, q_twin)
    return data.oMf[model.getFrameId(frame)]


def test_table2_planar(linkage):
    """With d1 = d3 = 0 the nominal FK reproduces Table 2 to 0.05 mm / 0.001 rad."""
    model = _planar(linkage)
    for q, pitch, p in TABLE2:
        T = _fk(model, linkage.expand(q))
        assert_close(T.translation, p, atol=0.05e-3, what=f"Table 2 pose {q}")
        # the platform only turns about z0, by the published pitch
        assert_close(T.rotation, pin.rpy.rpyToMatrix(0, 0, pitch), atol=1e-3, what="pitch")
    # pose 7's printed p_x is a misprint (DESIGN): the model is 1.15 mm away from it
    T7 = _fk(model, linkage.expand(TABLE2[6][0]))
    assert abs(T7.translation[0] - TABLE2_MISPRINT_PX) > 1e-3


def test_table2_out_of_plane_shift(linkage):
    """With d1 and d3 of Table 1 the platform moves by (0, 104.85, 104.85) mm rotated by j1."""
    planar = _planar(linkage)
    for q, _, _ in TABLE2:
        shift = linkage.fk(q).translation - _fk(planar, linkage.expand(q)).translation
        expected = pin.rpy.rpyToMatrix(0, 0, q[0]) @ np.array([0, D1, 0]) + np.array([0, 0, D1])
        assert_close(shift, expected, atol=1e-9, what=f"shift at {q}")
        if q[0] == 0.0:
            assert_close(shift, [0, D1, D1], atol=1e-9)


def _rz(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _rx(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _ry(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1.0]])


def _tr(x=0.0, y=0.0, z=0.0):
    T = np.eye(4)
    T[:3, 3] = [x, y, z]
    return T


def _dh(theta, d, a, alpha):  # eq. (1)
    return _rz(theta) @ _tr(z=d) @ _tr(x=a) @ _rx(alpha)


def _hayati(theta, a, alpha, beta):  # eq. (2)
    return _rz(theta) @ _tr(x=a) @ _rx(alpha) @ _ry(beta)


def test_eq1_eq2_independent_product(linkage):
    """A plain numpy product of the DH/Hayati matrices of Table 1 equals the URDF's ee pose."""
    rng = np.random.default_rng(7)
    for _ in range(120):
        q1, q2, q4, q5 = rng.uniform(-1.0, 1.0, 4)
        T = (
            _dh(q1, D1, 0.0, math.pi / 2)
            @ _hayati(q2, 0.6079, 0.0, 0.0)
            @ _dh(-q2, -D1, 0.0, -math.pi / 2)
            @ _tr(z=0.0)  # dummy frame 3' -> 3, d3p = 0
            @ _hayati(q4, 0.48275, 0.0, 0.0)
            @ _hayati(q5, 0.1186, 0.0, 0.0)
        )
        M = linkage.fk([q1, q2, q4, q5])
        assert_close(M.translation, T[:3, 3], atol=1e-12, what="position")
        assert_close(M.rotation, T[:3, :3], atol=1e-12, what="rotation")


def test_parallelogram(linkage):
    """The dependent joint equals -theta2 and the coupler keeps its orientation."""
    assert linkage.joint_names == ("j1", "j2", "j4", "j5")
    assert linkage.model.nq == 4
    for q2 in np.linspace(-0.7, 0.7, 9):
        qt = linkage.expand([0.2, q2, -0.3, 0.4])
        assert qt[linkage.twin.joints[linkage.twin.getJointId("j3")].idx_q] == pytest.approx(-q2)
        R = _fk(linkage.twin, qt, "frame3").rotation
        R0 = _fk(linkage.twin, linkage.expand([0.2, 0.0, -0.3, 0.4]), "frame3").rotation
        assert_close(R, R0, atol=1e-12, what=f"coupler orientation at theta2={q2}")


def test_mimic_model_matches_twin(linkage):
    """Pinocchio's mimic model and the expanded twin give the same FK."""
    rng = np.random.default_rng(3)
    data = linkage.model.createData()
    fid = linkage.model.getFrameId("ee")
    for _ in range(20):
        q = linkage.random_configuration(rng)
        pin.framesForwardKinematics(linkage.model, data, q)
        assert_close(data.oMf[fid].homogeneous, linkage.fk(q).homogeneous, atol=1e-12)


@pytest.mark.parametrize("name", ["linkage", "ur5", "panda"])
@pytest.mark.parametrize("reference", [pin.LOCAL, pin.WORLD, pin.LOCAL_WORLD_ALIGNED])
def test_frame_jacobian_finite_differences(name, reference, request):
    """The frame Jacobian (mimic handled) matches central differences of the FK."""
    robot = request.getfixturevalue(name)
    rng = np.random.default_rng(11)
    h = 1e-6
    for _ in range(5):
        q = robot.random_configuration(rng)
        J = robot.frame_jacobian(q, reference=reference)
        T0 = robot.fk(q)
        Jn = np.zeros_like(J)
        for k in range(robot.nq):
            dq = np.zeros(robot.nq)
            dq[k] = h
            tp, tm = robot.fk(q + dq), robot.fk(q - dq)
            if reference == pin.LOCAL:
                Jn[:, k] = (pin.log6(T0.actInv(tp)).vector - pin.log6(T0.actInv(tm)).vector) / (2 * h)
            else:
                v = (tp.translation - tm.translation) / (2 * h)
                w = pin.log3(tp.rotation @ tm.rotation.T) / (2 * h)
                if reference == pin.WORLD:
                    v = v - np.cross(w, T0.translation)
                Jn[:, k] = np.concatenate([v, w])
        assert_close(J, Jn, atol=1e-7, what=f"{name} Jacobian")


def test_urdf_loads_everywhere():
    """The URDF loads in Pinocchio (nq 4 with mimic) and yourdfpy; every mesh exists."""
    path = linkage_urdf_path()
    model = pin.buildModelFromUrdf(str(path), mimic=True)
    assert model.nq == 4
    assert [model.names[i] for i in range(1, model.njoints) if model.joints[i].nq] == ["j1", "j2", "j4", "j5"]
    urdf = yourdfpy.URDF.load(str(path), build_scene_graph=False, load_meshes=False)
    assert urdf.actuated_joint_names == ["j1", "j2", "j4", "j5"]
    assert urdf.joint_map["j3"].mimic.joint == "j2" and urdf.joint_map["j3"].mimic.multiplier == -1
    names = [v.geometry.mesh.filename for link in urdf.robot.links for v in link.visuals]
    assert len(names) >= 6
    for name in names:
        assert (path.parent / name).is_file(), name
        assert (path.parent / name).stat().st_size < 20_000
    frames = {f.name for f in model.frames}
    assert {
        "base_link",
        "frame1",
        "frame2",
        "frame3p",
        "frame3",
        "frame4",
        "ee",
        "marker_a",
        "marker_b",
        "marker_c",
    } <= frames


def test_marker_frames(linkage):
    """The marker frames sit at the paper's coordinates in the ee frame."""
    T_ee = linkage.fk([0.1, 0.2, 0.3, 0.4])
    T_a = linkage.fk([0.1, 0.2, 0.3, 0.4], "marker_c")
    assert_close(T_ee.actInv(T_a).translation, [-0.118570, -0.0245, 0.118569], atol=1e-12)


def test_generator_is_current():
    """robot/ is what scripts/make_linkage.py generates."""
    out = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "make_linkage.py"), "--check"], capture_output=True, text=True
    )
    assert out.returncode == 0, out.stdout + out.stderr


def test_error_missing_file(tmp_path):
    """A missing URDF raises RobotFileError naming the file."""
    with pytest.raises(RobotFileError, match="file not found") as exc:
        load_urdf(tmp_path / "nope.urdf")
    assert "nope.urdf" in str(exc.value)


def test_error_malformed_urdf(tmp_path):
    """Malformed XML and a non-robot document raise RobotFileError, not a raw parser error."""
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'></robot>")
    with pytest.raises(RobotFileError, match="malformed XML"):
        load_urdf(bad)
    bad.write_text("<html/>")
    with pytest.raises(RobotFileError, match="needs <robot>"):
        load_urdf(bad)
    bad.write_text(
        "<robot name='x'><joint name='j' type='revolute'><parent link='nope'/><child link='b'/></joint></robot>"
    )
    with pytest.raises(RobotFileError, match="not a valid URDF"):
        load_urdf(bad)


def test_error_unknown_frame(linkage):
    """An unknown frame lists the valid frames."""
    with pytest.raises(FrameNotFound, match="frame 'tool0' does not exist") as exc:
        linkage.fk([0, 0, 0, 0], "tool0")
    assert "ee" in exc.value.frames and "ee" in str(exc.value)


def test_unknown_frame_and_joint_suggest_the_closest(ur5):
    """A typo of a frame or joint says "did you mean" with the closest names (difflib)."""
    with pytest.raises(FrameNotFound, match=r"frame 'wrist_3_lnk' does not exist; did you mean wrist_3_link "):
        ur5.frame_id("wrist_3_lnk")
    with pytest.raises(JointNotFound, match=r"did you mean elbow_joint"):
        ur5.with_locked(("elbow_jiont",))
    with pytest.raises(FrameNotFound) as exc:
        ur5.frame_id("zzzz")
    assert "did you mean" not in str(exc.value) and "--frame" in str(exc.value)


CHAIN = """<robot name="chain">
  <link name="base"/><link name="a"/><link name="b"/><link name="c"/><link name="tip"/>
  <link name="laser"><visual><geometry><mesh filename="package://mypkg/meshes/laser.stl"/></geometry></visual></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="a"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="a"/><child link="b"/><origin xyz="0 0 0.3"/><axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="j3" type="revolute"><parent link="b"/><child link="c"/><origin xyz="0.3 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="t" type="fixed"><parent link="c"/><child link="tip"/><origin xyz="0.1 0 0"/></joint>
  <joint name="l" type="fixed"><parent link="base"/><child link="laser"/><origin xyz="0.2 0 0.1"/></joint>
</robot>
"""


def test_default_frame_is_the_link_the_data_move(tmp_path, caplog):
    """Without --frame a URDF's measured frame is the link of the last joint the data move, not its last frame."""
    from pincal.calibration.pipeline import frame_for_data
    from pincal.model.robot import default_frame

    path = tmp_path / "chain.urdf"
    path.write_text(CHAIN)
    robot = load_urdf(path)
    assert robot.frame == "laser"  # the tree's last frame: fixed to the base, no joint moves it
    assert default_frame(robot) == ("c", "j3")
    assert default_frame(robot, ["j1", "j2"]) == ("b", "j2")
    with caplog.at_level(logging.INFO, logger="pincal"):
        moved = frame_for_data(robot, ["j2", "j1"])
    assert moved.frame == "b" and "measured frame b: the link of j2" in caplog.text


def test_package_meshes_found_on_the_package_path(tmp_path, caplog):
    """package:// meshes are found in --package-path folders and ROS_PACKAGE_PATH; the warning names the search."""
    from pincal.model.robot import mesh_search_path, resolve_mesh

    path = tmp_path / "chain.urdf"
    path.write_text(CHAIN)
    with caplog.at_level(logging.WARNING, logger="pincal"):
        load_urdf(path, package_path=[tmp_path / "nowhere"])
    assert "1 of 1 mesh files not read (packages mypkg)" in caplog.text and str(tmp_path / "nowhere") in caplog.text
    mesh = tmp_path / "ws" / "mypkg" / "meshes" / "laser.stl"
    mesh.parent.mkdir(parents=True)
    mesh.write_bytes(b"solid x\nendsolid x\n")
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="pincal"):
        robot = load_urdf(path, package_path=[tmp_path / "ws"])
    assert caplog.text == "" and robot.package_path[0] == tmp_path / "ws"
    search = mesh_search_path(environ={"ROS_PACKAGE_PATH": f"{tmp_path / 'ws'}:/opt/none"})
    assert resolve_mesh("package://mypkg/meshes/laser.stl", path, search) == mesh
    assert resolve_mesh("package://mypkg/meshes/laser.stl", path, ()) is None
    assert resolve_mesh("package://mypkg/meshes/laser.stl", path, [tmp_path / "ws" / "mypkg"]) == mesh


def test_error_unknown_joint(linkage):
    """An unknown joint lists the valid joints."""
    with pytest.raises(JointNotFound, match="j1, j2, j4, j5"):
        linkage.with_locked(("j9",))


@pytest.mark.parametrize("q", [[0, 0, 0], [0, 0, 0, 0, 0], [[0, 0, 0, 0]]])
def test_error_configuration_length(linkage, q):
    """A configuration of the wrong length names the expected length and joints."""
    with pytest.raises(ConfigurationError, match=r"expected \(4,\) for joints j1, j2, j4, j5"):
        linkage.fk(q)


def test_error_configuration_nan(linkage):
    """NaN or inf in a configuration names the joints concerned."""
    with pytest.raises(ConfigurationError, match="non-finite values at joints j2, j5"):
        linkage.fk([0, math.nan, 0, math.inf])
    with pytest.raises(ConfigurationError, match="not a vector of numbers"):
        linkage.fk(["a", "b", "c", "d"])


def test_error_unknown_robot():
    """An unknown robot name lists the known robots."""
    with pytest.raises(UnknownRobotError, match="linkage, ur5, panda"):
        load_robot("kuka")


def test_example_robots(ur5, panda):
    """ur5 and panda (fingers locked) load with their joints and measured frames."""
    assert ur5.nq == 6 and ur5.frame == "tool0"
    assert panda.nq == 7 and all("finger" not in j for j in panda.joint_names)


def test_public_names_resolve():
    """Every name of the stub resolves lazily to its module's object, once each; ``__all__`` is sorted and complete."""
    import ast

    import pincal

    assert pincal.__all__ == sorted(pincal.__all__)
    assert set(pincal.__all__) - {"__version__"} == set(pincal._MODULE_OF)
    assert pincal.__version__ and isinstance(pincal.__version__, str)
    for name in pincal._MODULE_OF:
        module = __import__(pincal._MODULE_OF[name], fromlist=[name])
        assert getattr(pincal, name) is getattr(module, name)
    stub = Path(pincal.__file__).with_suffix(".pyi")
    tree = ast.parse(stub.read_text())
    typed = [a.name for node in tree.body if isinstance(node, ast.ImportFrom) for a in node.names]
    assert len(typed) == len(set(typed)), "a name is exported twice"
    assert all(a.asname == a.name for node in tree.body if isinstance(node, ast.ImportFrom) for a in node.names)
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        pincal.nope  # noqa: B018


def test_import_pincal_is_light():
    """Importing pincal and building its command-line parser (``pincal --help``) stay light.

    Neither scipy, matplotlib, meshcat, yourdfpy nor Pinocchio is loaded.
    """
    heavy = "('scipy', 'matplotlib', 'meshcat', 'pinocchio', 'yourdfpy')"
    code = (
        "import sys, pincal, pincal.cli; pincal.cli.build_parser(); "
        f"print(sorted(m for m in {heavy} if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout
