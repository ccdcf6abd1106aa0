"""Results back to the robot: URScript and JointTrajectory programs, and the calibrated URDF from a bag."""

from __future__ import annotations

import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yaml
import yourdfpy

import pincal
import pincal.model.configurations
from pincal.cli import main
from pincal.compensation.compensate import compensate
from pincal.compensation.robot_programs import (
    UR_JOINTS,
    joint_trajectory_yaml,
    output_format,
    program_text,
    ur_order,
    urscript,
)
from pincal.exceptions import DataError, UsageError
from pincal.model.configurations import ConfigurationSet
from pincal.simulation.bag import simulate_bag_experiment, write_bag


@pytest.fixture(scope="module")
def calibrated(ur5, tmp_path_factory):
    """A UR5 calibrated from simulated poses, its result JSON and 8 commands to compensate."""
    model = pincal.CalibrationModel(ur5, pincal.placements_preset(ur5))
    rng = np.random.default_rng(4)
    truth = pincal.perturb_parameters(model.parameters, rng, 1e-3, 2e-3)
    poses = pincal.simulate_pose_set(model, truth, pincal.sample_configurations(model, 30, rng), rng, 5e-5, 5e-4)
    run = pincal.run_calibration(poses, robot=ur5, preset="placements")
    d = tmp_path_factory.mktemp("calibrated")
    pincal.write_result(run, d / "result.json")
    commands = ConfigurationSet.of(ur5.joint_names, pincal.sample_configurations(model, 8, rng, margin=0.2))
    pincal.model.configurations.write_configurations(d / "program.csv", commands)
    return run.result, commands, d


def _movej(script: str) -> list[tuple[list[float], str]]:
    """``(joints, label)`` of every movej line that is not commented out."""
    out = []
    for line in script.splitlines():
        s = line.strip()
        if s.startswith("movej(["):
            values = s[len("movej([") : s.index("]")]
            out.append(([float(v) for v in values.split(",")], s.rsplit("# ", 1)[1]))
    return out


def test_urscript_moves_through_the_corrected_configurations(calibrated):
    """One movej per reached configuration, in order, to 1e-8 rad; failed ones commented out."""
    result, commands, _ = calibrated
    comp = compensate(result, configurations=commands)
    status = list(comp.status)
    status[2] = "not_reached"  # as a failed target would be
    text = urscript(comp.configurations, status, comment="from a test")
    lines = text.splitlines()
    assert (
        lines[0] == "# from a test" and "def pincal_program():" in lines and lines[-2:] == ["end", "pincal_program()"]
    )
    moves = _movej(text)
    assert [label for _, label in moves] == [lab for lab, s in zip(comp.labels, status, strict=True) if s == "ok"]
    kept = np.array([q for q, _ in moves])
    assert np.abs(kept - np.delete(comp.q, 2, axis=0)).max() < 1e-8
    assert any(line.strip().startswith(f"# {comp.labels[2]} not_reached: movej([") for line in lines)
    assert "not reached, commented out: " + comp.labels[2] in text
    assert "e-" not in "".join(lines[3:])  # fixed notation only


def test_urscript_puts_ur_joints_in_movej_order_and_refuses_other_arms(linkage):
    """Joints go in movej's order (base ... wrist 3) whatever the columns' order; a 4-joint robot is refused."""
    names = ("ur_" + UR_JOINTS[3], *("ur_" + j for j in UR_JOINTS[:3]), *("ur_" + j for j in UR_JOINTS[4:]))
    q = np.arange(12, dtype=float).reshape(2, 6) / 10
    text = urscript(ConfigurationSet(names, ("a", "b"), q))
    first = _movej(text)[0][0]
    assert first == [0.1, 0.2, 0.3, 0.0, 0.4, 0.5]
    assert ur_order(("a", "b", "c", "d", "e", "f")) is None
    other = urscript(ConfigurationSet(tuple("abcdef"), ("x",), q[:1]))
    assert "not a UR arm's joint names" in other
    with pytest.raises(DataError, match="6 joints"):
        urscript(ConfigurationSet.of(linkage.joint_names, np.zeros((1, 4))))
    with pytest.raises(UsageError, match="letters"):
        urscript(ConfigurationSet(names, ("a", "b"), q), name="my program")


def test_trajectory_yaml_is_a_joint_trajectory_message(calibrated):
    """The YAML deserialises into trajectory_msgs/msg/JointTrajectory (rosbags' ROS 2 types) and round-trips CDR."""
    from rosbags.typesys import Stores, get_typestore

    result, commands, _ = calibrated
    comp = compensate(result, configurations=commands)
    status = list(comp.status)
    status[0] = "at_limit"
    doc = yaml.safe_load(joint_trajectory_yaml(comp.configurations, status, speed=0.5, min_segment=1.0, start=5.0))
    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    points = [
        T["trajectory_msgs/msg/JointTrajectoryPoint"](
            positions=np.array(p["positions"]),
            velocities=np.array(p["velocities"]),
            accelerations=np.array(p["accelerations"], dtype=float),
            effort=np.array(p["effort"], dtype=float),
            time_from_start=T["builtin_interfaces/msg/Duration"](**p["time_from_start"]),
        )
        for p in doc["points"]
    ]
    stamp = T["builtin_interfaces/msg/Time"](**doc["header"]["stamp"])
    msg = T["trajectory_msgs/msg/JointTrajectory"](
        header=T["std_msgs/msg/Header"](stamp=stamp, frame_id=doc["header"]["frame_id"]),
        joint_names=doc["joint_names"],
        points=points,
    )
    back = ts.deserialize_cdr(ts.serialize_cdr(msg, msg.__msgtype__), msg.__msgtype__)
    assert back.joint_names == list(comp.joint_names) and len(back.points) == len(comp) - 1
    q = np.array([p.positions for p in back.points])
    assert np.abs(q - comp.q[1:]).max() == 0.0
    t = np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in back.points])
    assert t[0] == 5.0 and np.all(np.diff(t) >= 1.0 - 1e-9)
    assert np.all(np.abs(np.diff(q, axis=0)).max(axis=1) / np.diff(t) <= 0.5 + 1e-6)
    assert all(np.all(p.velocities == 0) for p in back.points)


def test_format_by_extension_or_flag(calibrated, tmp_path, capsys):
    """The compensation is written as CSV, URScript or a trajectory by the extension of -o, or by --format."""
    assert output_format("a.csv") == "csv" and output_format("a.script") == "urscript"
    assert output_format("a.URSCRIPT") == "urscript" and output_format("a.yml") == "trajectory"
    assert output_format("a.txt") == "csv" and output_format("a.txt", "trajectory") == "trajectory"
    with pytest.raises(UsageError):
        output_format("a.csv", "pdf")
    _, _, d = calibrated
    base = ["compensate", str(d / "result.json"), "--joints", str(d / "program.csv"), "-q"]
    for name, expect in (("c.script", "def pincal_program():"), ("c.yaml", "joint_names:"), ("c.csv", "config,")):
        assert main([*base, "-o", str(tmp_path / name)]) == 0
        assert expect in (tmp_path / name).read_text()
    assert main([*base, "--format", "urscript", "-o", str(tmp_path / "program.txt")]) == 0
    assert (tmp_path / "program.txt").read_text().startswith("# pincal compensate result.json")
    with pytest.raises(UsageError):
        program_text(compensate(calibrated[0], configurations=calibrated[1]), "pdf")


def _urdfdom_check() -> str | None:
    """The ``check_urdf`` of urdfdom (the parser of ROS's urdf::Model, which robot_calibration loads)."""
    found = shutil.which("check_urdf")
    if found:
        return found
    # the venv's own wrapper (cmeel's, which sets the library path) when the venv is not on PATH;
    # the bare binary under cmeel.prefix does not find its libraries
    wrapper = Path(sys.executable).parent / "check_urdf"
    return str(wrapper) if wrapper.is_file() else None


def test_calibrated_urdf_from_a_bag_loads_everywhere(ur5, tmp_path, capsys):
    """From a bag (import-bag, calibrate --urdf), the URDF loads in yourdfpy, Pinocchio and urdfdom, plain URDF."""
    exp = simulate_bag_experiment(ur5, 14, np.random.default_rng(9))
    bag = write_bag(tmp_path / "ur5.bag", exp)
    poses, urdf = tmp_path / "poses.csv", tmp_path / "ur5_calibrated.urdf"
    argv = ["import-bag", str(bag), "--joints", "/joint_states", "--pose", "/tracker/pose", "--robot", "ur5"]
    assert main([*argv, "-o", str(poses), "-q"]) == 0
    assert main(["calibrate", str(poses), "--robot", "ur5", "--preset", "placements", "--urdf", str(urdf), "-q"]) == 0
    capsys.readouterr()
    loaded = yourdfpy.URDF.load(str(urdf), build_scene_graph=True, load_meshes=False)
    assert loaded.validate() and "pincal_tool" in loaded.link_map
    model = pin.buildModelFromUrdf(str(urdf))
    assert model.nq == 6 and model.existFrame("pincal_tool") and model.existFrame("pincal_reference")
    root = ET.parse(urdf).getroot()
    assert root.tag == "robot" and not any("xacro" in (el.tag + "".join(el.attrib)) for el in root.iter())
    for joint in root.iter("joint"):  # robot_calibration edits these origins: all numeric xyz and rpy
        origin = joint.find("origin")
        if origin is not None:
            for key in ("xyz", "rpy"):
                assert len([float(v) for v in origin.get(key, "0 0 0").split()]) == 3
    check = _urdfdom_check()
    if check is None:
        pytest.skip("urdfdom's check_urdf not found")
    out = subprocess.run([check, str(urdf)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "Successfully Parsed XML" in out.stdout, out.stdout + out.stderr


def test_urscript_of_another_arm_is_refused_before_the_solve(panda, tmp_path, capsys, monkeypatch):
    """``compensate -o X.script`` of a 7-joint result: status 2 naming the joints, no solve run, nothing written."""
    import pincal.compensation.compensate as comp_mod

    model = pincal.CalibrationModel(panda, pincal.offsets_preset(panda))
    rng = np.random.default_rng(5)
    truth = pincal.perturb_parameters(model.parameters, rng, 1e-3, 2e-3)
    poses = pincal.simulate_pose_set(model, truth, pincal.sample_configurations(model, 20, rng), rng, 5e-5, 5e-4)
    pincal.write_result(pincal.run_calibration(poses, robot=panda, preset="offsets"), tmp_path / "panda.json")
    commands = ConfigurationSet.of(panda.joint_names, pincal.sample_configurations(model, 4, rng, margin=0.2))
    pincal.model.configurations.write_configurations(tmp_path / "q.csv", commands)
    solved = []
    monkeypatch.setattr(comp_mod, "compensate", lambda *a, **k: solved.append(1))
    out = tmp_path / "panda.script"
    argv = ["compensate", str(tmp_path / "panda.json"), "--joints", str(tmp_path / "q.csv"), "-o", str(out)]
    assert main([*argv, "-q"]) == 2
    err = capsys.readouterr().err
    assert "URScript's movej takes the 6 joints" in err and "panda_joint7" in err and ".yaml" in err
    assert not solved and not out.exists()


@pytest.mark.parametrize("breaker", ["\n", "\r", "\r\n", "\x0b", "\x85", "\u2028", "\x00"])
def test_labels_and_comments_cannot_add_lines_to_a_program(calibrated, breaker):
    """A label or file name with a line break stays inside its comment: no command is added (URScript, YAML)."""
    result, commands, _ = calibrated
    evil = f"c0{breaker}  movej([0, 0, 0, 0, 0, 0], a=9, v=9)  #"
    labels = (evil, *commands.labels[1:])
    configs = ConfigurationSet(commands.joint_names, labels, commands.q)
    status = ["ok"] * len(configs)
    status[1] = "not_reached"
    script = urscript(configs, status, comment=f"pincal compensate r{breaker}movej([1, 1, 1, 1, 1, 1])")
    lines = script.split("\n")
    assert len(lines) == len(script.splitlines()) + 1  # no other line break than "\n" (and the last one)
    code = [ln.split("#", 1)[0].strip() for ln in lines]
    assert sum(c.startswith("movej(") for c in code) == len(configs) - 1  # one per reached configuration
    assert all("a=9" not in c and "[1, 1, 1" not in c for c in code)
    text = joint_trajectory_yaml(configs, status, comment=f"from{breaker}points: []")
    assert len(text.split("\n")) == len(text.splitlines()) + 1
    doc = yaml.safe_load(text)
    assert len(doc["points"]) == len(configs) - 1 and doc["joint_names"] == list(commands.joint_names)


def test_an_output_named_only_by_its_extension_has_its_format():
    """``-o .script`` is URScript (its name is its extension), ``dir/.yaml`` a trajectory; other names by suffix."""
    assert output_format(".script") == "urscript" and output_format("out/.yaml") == "trajectory"
    assert output_format(".hidden.script") == "urscript" and output_format("x.CSV") == "csv"
    assert output_format("-") == "csv" and output_format("plain") == "csv"


def test_a_program_with_nothing_reached_is_refused(calibrated):
    """No configuration reached: URScript refuses an empty program, as the trajectory refuses an empty one."""
    _, commands, _ = calibrated
    status = ["outside_limits"] * len(commands)
    with pytest.raises(DataError, match="nothing to put in a program"):
        urscript(commands, status)
    with pytest.raises(DataError, match="nothing to put in a trajectory"):
        joint_trajectory_yaml(commands, status)
