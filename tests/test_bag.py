"""ROS bags in (``pincal import-bag``): real bags written by rosbags, against the truth behind them."""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import pincal
from pincal.cli import bag as cli_bag
from pincal.cli import main
from pincal.exceptions import DataError
from pincal.kinds.pose_set import read_pose_set
from pincal.kinds.registry import read_measurement as read_observations
from pincal.measurement import bag_poses
from pincal.measurement.bag import list_topics, read_streams
from pincal.measurement.bag_poses import poses_from_streams
from pincal.measurement.robot_calibration import read_calibration_data
from pincal.simulation.bag import (
    CAMERA_FRAME,
    EXTRA_JOINTS,
    simulate_bag_experiment,
    write_bag,
    write_calibration_data_bag,
)

ROOT = Path(__file__).resolve().parents[1]
LAG = 0.37


@pytest.fixture(scope="module")
def experiment(ur5):
    """A UR5 holding 20 static poses, a tracker 0.37 s ahead on its own clock, dropped messages."""
    return simulate_bag_experiment(ur5, 20, np.random.default_rng(7), lag=LAG)


@pytest.fixture(scope="module")
def bags(experiment, tmp_path_factory):
    """The experiment as a ROS 1 bag and as ROS 2 bags (sqlite3, MCAP), each topic type once."""
    d = tmp_path_factory.mktemp("bags")
    return {
        "ros1-pose": write_bag(d / "ur5.bag", experiment, 1, extra_joints=EXTRA_JOINTS),
        "ros2-sqlite3-transform": write_bag(d / "ur5_sqlite3", experiment, 2, "sqlite3", as_="transform"),
        "ros2-mcap-tf": write_bag(d / "ur5_mcap", experiment, 2, "mcap", as_="tf"),
        "ros1-point": write_bag(d / "ur5_point.bag", experiment, 1, as_="point"),
    }


TARGETS = {
    "ros1-pose": "/tracker/pose",
    "ros2-sqlite3-transform": "/tracker/transform",
    "ros2-mcap-tf": "/tf:tracker/tool",
    "ros1-point": "/tracker/point",
}


def _match(poses, truth):
    """Index of the true pose whose joints are nearest each imported pose."""
    d = np.abs(poses.q[:, None, :] - truth.q[None, :, :]).max(axis=2)
    return d.argmin(axis=1), d.min(axis=1)


@pytest.mark.parametrize("which", ["ros1-pose", "ros2-sqlite3-transform", "ros2-mcap-tf"])
def test_bag_pose_set_matches_the_truth(which, bags, experiment, ur5):
    """Every dwell becomes a pose: joints within 1e-3 rad, positions within 0.5 mm, the offset found."""
    joints, target = read_streams(bags[which], "/joint_states", TARGETS[which], "pose", ur5.joint_names)
    result = poses_from_streams(joints, target)
    truth = experiment.truth
    assert len(result.poses) == len(truth)
    k, dq = _match(result.poses, truth)
    assert sorted(k) == list(range(len(truth)))
    assert dq.max() < 1e-3
    assert np.linalg.norm(result.poses.position - truth.position[k], axis=1).max() < 5e-4
    angle = 2 * np.arccos(np.minimum(1.0, np.abs(np.sum(result.poses.quaternion * truth.quaternion[k], axis=1))))
    assert angle.max() < 2e-3
    assert abs(result.lag - LAG) < 0.02
    assert result.poses.joint_names == ur5.joint_names
    assert joints.dropped == (EXTRA_JOINTS if which == "ros1-pose" else ())
    text = result.summary()
    assert "lag (tracker - DAQ clock) +0.37" in text and "gaps (dropped messages" in text


def test_point_topic_gives_a_position_only_set(bags, experiment, ur5):
    """A PointStamped topic gives a position-only pose set (pincal's point kind)."""
    joints, target = read_streams(bags["ros1-point"], "/joint_states", "/tracker/point", "point", ur5.joint_names)
    result = poses_from_streams(joints, target)
    assert result.poses.position_only and len(result.poses) == len(experiment.truth)
    k, _ = _match(result.poses, experiment.truth)
    assert np.linalg.norm(result.poses.position - experiment.truth.position[k], axis=1).max() < 5e-4


def test_calibration_from_the_bag_is_as_good_as_from_the_truth(bags, experiment, ur5):
    """Calibrating the imported set verifies within 10 % of calibrating the true pose set."""
    joints, target = read_streams(bags["ros1-pose"], "/joint_states", "/tracker/pose", "pose", ur5.joint_names)
    imported = poses_from_streams(joints, target).poses
    rng = np.random.default_rng(11)
    q = pincal.sample_configurations(experiment.model, 30, rng)
    verify = pincal.simulate_pose_set(experiment.model, experiment.theta, q, rng, 1e-4, 1e-3)
    runs = [pincal.run_calibration(s, verify, robot=ur5, preset="placements") for s in (experiment.truth, imported)]
    (before, truth_after), (_, bag_after) = (r.result.verification for r in runs)
    assert bag_after.rms_translation < 0.1 * before.rms_translation
    assert abs(bag_after.rms_translation - truth_after.rms_translation) <= 0.1 * truth_after.rms_translation
    assert abs(bag_after.rms_rotation - truth_after.rms_rotation) <= 0.1 * truth_after.rms_rotation


def test_list_shows_topics_types_counts_rates_and_tf_frames(bags, experiment, capsys):
    """--list names every topic with its type, count and rate, and the child frames of /tf."""
    topics = {t.name: t for t in list_topics(bags["ros2-mcap-tf"])}
    assert topics["/joint_states"].count == len(experiment.joint_time)
    assert topics["/tf"].msgtype == "tf2_msgs/msg/TFMessage"
    assert 100 < topics["/joint_states"].rate_hz < 130
    assert any("tracker -> tracker/tool" in f for f in topics["/tf"].frames)
    assert main(["import-bag", str(bags["ros1-pose"]), "--list"]) == 0
    out = capsys.readouterr().out
    assert "/tracker/pose" in out and "geometry_msgs/PoseStamped" in out and "Hz" in out


def test_command_writes_the_pose_set_and_names_dropped_joints(bags, tmp_path, capsys, ur5):
    """The command writes the DESIGN pose-set CSV; joints the URDF lacks are named and dropped."""
    out = tmp_path / "poses.csv"
    argv = ["import-bag", str(bags["ros1-pose"]), "--joints", "/joint_states", "--pose", "/tracker/pose"]
    assert main([*argv, "--robot", "ur5", "-o", str(out)]) == 0
    captured = capsys.readouterr()
    assert "dropped joints gripper_finger_joint: not in ur5's URDF" in captured.err
    assert "lag (tracker - DAQ clock)" in captured.out
    poses = read_pose_set(out, ur5.joint_names)
    assert len(poses) == 20 and not poses.position_only
    header = out.read_text().splitlines()[0]
    assert header == "pose," + ",".join(ur5.joint_names) + ",x,y,z,qx,qy,qz,qw"
    assert main([*argv, "-o", str(out)]) == 0  # without --robot every joint is kept
    assert "gripper_finger_joint" in out.read_text().splitlines()[0]


def test_command_line_defaults_are_the_library_s():
    """The command's defaults (written there to keep --help light) are the library's."""
    assert cli_bag.MAX_LAG_S == bag_poses.MAX_LAG_S
    assert cli_bag.JOINT_RESOLUTION == bag_poses.JOINT_RESOLUTION


# -- bad bags: one line naming the bag and topic, exit 1 ---------------------------------------


def _error(capsys, argv) -> str:
    assert main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def _truncate(path: Path, tmp_path: Path) -> Path:
    """A copy of a bag with its storage file cut to 60 %."""
    dst = tmp_path / path.name
    if path.is_dir():
        shutil.copytree(path, dst)
        files = [p for p in dst.iterdir() if p.suffix in (".db3", ".mcap")]
    else:
        shutil.copy(path, dst)
        files = [dst]
    for f in files:
        os.truncate(f, int(f.stat().st_size * 0.6))
    return dst


@pytest.mark.parametrize("which", ["ros1-pose", "ros2-sqlite3-transform", "ros2-mcap-tf"])
def test_truncated_bag_is_one_line(which, bags, tmp_path, capsys):
    """A truncated bag (each format) is refused in one line naming it."""
    bad = _truncate(bags[which], tmp_path)
    line = _error(capsys, ["import-bag", str(bad), "--list"])
    assert str(bad) in line and "cannot read the bag" in line and "truncated or damaged" in line


def test_not_a_bag_is_one_line(bags, tmp_path, capsys):
    """A file that is no bag is one line; a ROS 2 bag may be named by its metadata.yaml."""
    (tmp_path / "notes.txt").write_text("not a bag")
    line = _error(capsys, ["import-bag", str(tmp_path / "notes.txt"), "--list"])
    assert "not a bag (a ROS 1 .bag file, a ROS 2 bag folder, or its .db3 / .mcap file)" in line
    line = _error(capsys, ["import-bag", str(tmp_path / "missing.bag"), "--list"])
    assert "missing.bag: bag not found" in line
    assert {t.name for t in list_topics(bags["ros2-mcap-tf"] / "metadata.yaml")} == {"/joint_states", "/tf"}


def test_missing_or_mistyped_topics_name_the_types_found(bags, tmp_path, capsys):
    """A missing topic, or one of the wrong type, names the topic and the types the bag has."""
    bag, out = str(bags["ros1-pose"]), str(tmp_path / "p.csv")
    line = _error(capsys, ["import-bag", bag, "--joints", "/joints", "--pose", "/tracker/pose", "-o", out])
    assert "--joints /joints: no such topic" in line and "/joint_states (sensor_msgs/JointState)" in line
    line = _error(capsys, ["import-bag", bag, "--joints", "/tracker/pose", "--pose", "/tracker/pose", "-o", out])
    assert "the topic is geometry_msgs/PoseStamped; --joints reads sensor_msgs/JointState" in line
    line = _error(capsys, ["import-bag", bag, "--joints", "/joint_states", "--pose", "/joint_states", "-o", out])
    assert "--pose /joint_states: the topic is sensor_msgs/JointState" in line and "PoseStamped" in line
    tf = str(bags["ros2-mcap-tf"])
    line = _error(capsys, ["import-bag", tf, "--joints", "/joint_states", "--pose", "/tf:camera", "-o", out])
    assert "no transform to child frame 'camera'" in line and "tracker/tool (parent tracker)" in line
    line = _error(capsys, ["import-bag", tf, "--joints", "/joint_states", "--pose", "/tf", "-o", out])
    assert "needs TOPIC:CHILD" in line
    assert not Path(out).exists()


def test_no_static_window_is_one_line(experiment, ur5, tmp_path, capsys):
    """A robot that never rests for a second has no static window: said in one line, exit 1."""
    moving = simulate_bag_experiment(ur5, 30, np.random.default_rng(3), dwell=(0.2, 0.4), move=(0.8, 1.2))
    bag = write_bag(tmp_path / "moving.bag", moving)
    line = _error(
        capsys,
        ["import-bag", str(bag), "--joints", "/joint_states", "--pose", "/tracker/pose", "-o", str(tmp_path / "p.csv")],
    )
    assert "moving.bag:/joint_states: no static window: the joints never rest" in line


def test_clocks_that_do_not_overlap_are_one_line(experiment, tmp_path, capsys):
    """Stamps 1000 s apart do not overlap within --max-lag (one line); a larger --max-lag finds them."""
    far = dataclasses.replace(experiment, meas_time=experiment.meas_time + 1000.0, lag=experiment.lag + 1000.0)
    bag = write_bag(tmp_path / "far.bag", far)
    argv = ["import-bag", str(bag), "--joints", "/joint_states", "--pose", "/tracker/pose"]
    line = _error(capsys, [*argv, "-o", str(tmp_path / "p.csv")])
    assert "far.bag: the header stamps of /joint_states" in line and "/tracker/pose (1000." in line
    assert "do not overlap, even allowing a clock offset of +-5 s" in line and "--max-lag" in line
    assert main([*argv, "--max-lag", "2000", "-o", str(tmp_path / "p.csv")]) == 0
    assert "lag (tracker - DAQ clock) +1000.3" in capsys.readouterr().out


def test_usage_errors_exit_2(bags, capsys):
    """Flags that do not make a job are usage errors (status 2)."""
    bag = str(bags["ros1-pose"])
    assert main(["import-bag", bag]) == 2
    assert main(["import-bag", bag, "--joints", "/joint_states", "-o", "x.csv"]) == 2
    assert main(["import-bag", bag, "--list", "--joints", "/joint_states"]) == 2
    assert "--pose" in capsys.readouterr().err


def test_zero_header_stamps_are_refused(experiment, tmp_path):
    """Messages without header stamps are refused: pincal never falls back to the record time."""
    unstamped = dataclasses.replace(experiment, joint_time=experiment.joint_time * 0.0)
    bag = write_bag(tmp_path / "unstamped.bag", unstamped)
    with pytest.raises(DataError, match="zero header stamp"):
        read_streams(bag, "/joint_states", "/tracker/pose")


# -- robot_calibration ---------------------------------------------------------------------------


@pytest.mark.parametrize("ros,storage", [(1, "sqlite3"), (2, "sqlite3"), (2, "mcap")])
def test_robot_calibration_capture_becomes_points_files(ros, storage, ur5, tmp_path, capsys):
    """Each sensor becomes a points file: one configuration per message, corners as markers."""
    path = tmp_path / ("capture.bag" if ros == 1 else "capture")
    cap = write_calibration_data_bag(path, ur5, 8, np.random.default_rng(5), ros, storage)
    out = tmp_path / "capture.csv"
    assert main(["import-bag", str(path), "--robot-calibration", "--robot", "ur5", "-o", str(out)]) == 0
    captured = capsys.readouterr()
    camera = read_observations(tmp_path / "capture_camera.csv")
    assert camera.kind == "points" and len(camera.labels) == 8 and len(camera.objects("marker")) == 12
    assert camera.joint_names == ur5.joint_names
    assert np.abs(np.array(camera.q) - cap.q).max() < 1e-12
    expected = cap.points[np.asarray(camera.config), [int(m) for m in camera.column("marker")]]
    assert np.abs(np.array(camera.values) - expected).max() < 1e-12
    assert (tmp_path / "capture_arm.csv").is_file()
    assert "dropped joints gripper_finger_joint: not in ur5's URDF" in captured.err
    for note in ("point clouds", "camera_info", "the same features in every message"):
        assert sum(note in line for line in captured.out.splitlines()) == 1, note
    assert f"frame {CAMERA_FRAME}" in captured.out


def test_robot_calibration_sensor_choice_and_errors(ur5, bags, tmp_path, capsys):
    """--sensor writes one sensor to OUT; a bag without CalibrationData is one line naming its types."""
    path = tmp_path / "c.bag"
    write_calibration_data_bag(path, ur5, 4, np.random.default_rng(2))
    out = tmp_path / "camera.csv"
    assert main(["import-bag", str(path), "--robot-calibration", "--sensor", "camera", "-o", str(out)]) == 0
    obs = read_observations(out)
    assert "gripper_finger_joint" in obs.joint_names  # without --robot every joint is kept
    capture = read_calibration_data(path, keep=ur5.joint_names)
    assert list(capture.sensors) == ["camera", "arm"] and capture.dropped == EXTRA_JOINTS
    capsys.readouterr()
    line = _error(capsys, ["import-bag", str(bags["ros1-pose"]), "--robot-calibration", "-o", str(out)])
    assert "no topic of type robot_calibration_msgs/CalibrationData" in line and "/tracker/pose" in line


def test_make_bag_script_writes_the_walkthrough_bag(tmp_path):
    """scripts/make_bag.py writes the bag of docs/ros-bags.md with its truth and verification sets."""
    out = subprocess.run(
        [
            sys.executable,
            str(ROOT / "scripts" / "make_bag.py"),
            "--out",
            str(tmp_path / "ur5.bag"),
            "--poses",
            "6",
            "--truth",
            str(tmp_path / "truth.csv"),
            "--verify",
            str(tmp_path / "verify.csv"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    assert len(read_pose_set(tmp_path / "truth.csv")) == 6 and len(read_pose_set(tmp_path / "verify.csv")) == 30
    assert {t.name for t in list_topics(tmp_path / "ur5.bag")} == {"/joint_states", "/tracker/pose"}


def test_a_known_offset_is_checked_and_reported_as_given(bags, ur5):
    """--lag S is not searched: checked on the static windows and reported as given."""
    joints, target = read_streams(bags["ros1-pose"], "/joint_states", "/tracker/pose", "pose", ur5.joint_names)
    result = poses_from_streams(joints, target, lag=LAG)
    assert result.prepared.lag_given and result.lag == LAG and len(result.poses) == 20
    assert f"lag (tracker - DAQ clock) +{LAG:.4f} s (given" in result.summary()


def test_ros2_capture_without_embedded_types_reads_with_the_msg_definitions(ur5, tmp_path):
    """A ROS 2 bag that embeds no message types (before Iron) reads with robot_calibration_msgs' .msg files."""
    import sqlite3

    from pincal.measurement.bag import default_typestore

    path = tmp_path / "humble"
    cap = write_calibration_data_bag(path, ur5, 3, np.random.default_rng(8), 2, "sqlite3")
    with sqlite3.connect(next(path.glob("*.db3"))) as db:
        db.execute("DELETE FROM message_definitions")
    assert "robot_calibration_msgs/msg/CalibrationData" not in default_typestore().types
    capture = read_calibration_data(path, keep=ur5.joint_names)
    camera = capture.sensors["camera"]
    assert np.abs(np.array(camera.q) - cap.q).max() < 1e-12 and len(camera) == 3 * 12
