"""``pincal import-bag``: ROS 1 / ROS 2 bags -> a pose set, a point set or robot_calibration's points."""

from __future__ import annotations

import argparse
import logging
import re
import sys
from pathlib import Path

from pincal.cli.common import add_common, finite, formatter, positive
from pincal.exceptions import UsageError

log = logging.getLogger("pincal")

#: ``pincal.measurement.bag_poses``' defaults, written here so that ``pincal --help`` does not
#: import numpy (``tests/test_bag.py`` checks they agree).
MAX_LAG_S = 5.0
JOINT_RESOLUTION = 1e-4

HELP = "ROS 1 / ROS 2 bags (joint states + tracker, or robot_calibration's capture) -> pose or point set"
DESCRIPTION = """Read a ROS 1 .bag or a ROS 2 bag (its folder, or its .db3 / .mcap file) with the pure-Python
rosbags library (no ROS installation needed; docs/ros-bags.md).

--joints + --pose/--point: the static poses of the robot, synchronised as 'pincal prepare' does:
header stamps (not record time), the clock offset between the two topics estimated from the motion
both record and checked on the static windows of both, the measurements averaged over each window.
--robot-calibration: robot_calibration_msgs/CalibrationData messages, one measurement file of the
points kind (config,<joints>,marker,x,y,z) per sensor."""

EPILOG = """examples:
  pincal import-bag capture.bag --list
  pincal import-bag capture.bag --joints /joint_states --pose /tracker/pose --robot ur5 -o poses.csv
  pincal import-bag capture_ros2/ --joints /joint_states --pose /tf:tracker/tool --robot ur5 -o poses.csv
  pincal import-bag capture.mcap --joints /joint_states --point /laser_tracker/point -o points.csv
  pincal import-bag calibration_data.bag --robot-calibration --robot ur5 -o capture.csv"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the command."""
    p = sub.add_parser("import-bag", help=HELP, description=DESCRIPTION, formatter_class=formatter, epilog=EPILOG)
    p.add_argument("bag", type=Path, help="a ROS 1 .bag, a ROS 2 bag folder, or its .db3 / .mcap file")
    p.add_argument("--list", action="store_true", help="list the topics: types, counts, rates, TF frames")
    p.add_argument("--joints", metavar="TOPIC", help="sensor_msgs/JointState topic (e.g. /joint_states)")
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--pose",
        metavar="TOPIC",
        help="geometry_msgs PoseStamped or TransformStamped topic, or TOPIC:CHILD for a TF child frame "
        "(e.g. /tf:tracker/tool): a pose set",
    )
    g.add_argument(
        "--point",
        metavar="TOPIC",
        help="geometry_msgs PointStamped topic (or a pose topic, its position): a position-only pose set",
    )
    g.add_argument(
        "--robot-calibration",
        nargs="?",
        const="",
        metavar="TOPIC",
        help="robot_calibration_msgs/CalibrationData (default: the bag's only topic of that type): "
        "one points file per sensor",
    )
    p.add_argument("--sensor", help="--robot-calibration: import this sensor only (default: every sensor)")
    p.add_argument(
        "--robot",
        default=None,
        help="linkage, ur5, panda or a .urdf or .urdf.xacro file: keep its joints (others are named and dropped; "
        "default: keep all)",
    )
    p.add_argument(
        "--lag", type=finite, default=None, help="known clock offset t_pose - t_joints [s] (default: estimated)"
    )
    p.add_argument(
        "--max-lag",
        type=positive,
        default=MAX_LAG_S,
        metavar="S",
        help=f"largest clock offset searched between the topics [s] (default {MAX_LAG_S:g})",
    )
    p.add_argument(
        "--joint-resolution",
        type=positive,
        default=JOINT_RESOLUTION,
        metavar="RAD",
        help=f"joint readings closer than this count as still [rad or m] (default {JOINT_RESOLUTION:g})",
    )
    p.add_argument(
        "-o",
        "--output",
        type=Path,
        help="pose-set CSV to write; --robot-calibration with several sensors: OUT_<sensor>.csv each",
    )
    add_common(p)


def _check(args: argparse.Namespace) -> str:
    """Which job the flags ask for: ``list``, ``poses`` or ``robot_calibration`` (UsageError otherwise)."""
    measure = args.pose or args.point
    if args.list:
        if args.joints or measure or args.robot_calibration is not None or args.output:
            raise UsageError("import-bag: --list takes no other flag than the bag")
        return "list"
    if args.output is None:
        raise UsageError("import-bag: -o OUT.csv is required (or --list to see the topics)")
    if args.robot_calibration is not None:
        if args.joints or args.lag is not None:
            raise UsageError(
                "import-bag: --robot-calibration reads the joint states of its own messages; drop --joints and --lag"
            )
        return "robot_calibration"
    if args.sensor:
        raise UsageError("import-bag: --sensor goes with --robot-calibration")
    if not args.joints or not measure:
        raise UsageError("import-bag: give --joints TOPIC and --pose TOPIC or --point TOPIC (or --robot-calibration)")
    return "poses"


def _bag_inputs(bag: Path) -> tuple[Path, ...]:
    """The bag's files (a ROS 2 bag is a folder): outputs may not overwrite any of them."""
    return (bag, *sorted(p for p in bag.iterdir() if p.is_file())) if bag.is_dir() else (bag,)


def run(args: argparse.Namespace) -> int:
    """Run the command."""
    job = _check(args)
    if job == "list":
        return _list(args.bag)
    from pincal.io.transaction import Outputs
    from pincal.model.robot import load_robot, robot_file

    outputs = Outputs((*_bag_inputs(args.bag), robot_file(args.robot) if args.robot else None))
    outputs.file(args.output)  # checked before any work
    robot = load_robot(args.robot) if args.robot else None
    if job == "robot_calibration":
        return _robot_calibration(args, robot, outputs)
    return _poses(args, robot, outputs)


def _list(bag: Path) -> int:
    from pincal.measurement.bag import list_topics

    topics = list_topics(bag)
    print(f"{bag}: {len(topics)} topics (rates from record times)")
    for t in topics:
        print("  " + t.describe())
    return 0


def _explain_joints(robot, found: tuple[str, ...], dropped: tuple[str, ...]) -> None:
    """Name the joints dropped (and why) and the robot's joints the bag lacks."""
    if robot is None:
        return
    held = set(robot.twin_joint_names) | set(robot.locked)
    other = [j for j in dropped if j in held]
    foreign = [j for j in dropped if j not in held]
    if foreign:
        log.warning("dropped joints %s: not in %s's URDF", ", ".join(foreign), robot.name)
    if other:
        log.warning("dropped joints %s: not independent joints of %s (mimic or held)", ", ".join(other), robot.name)
    lacking = [j for j in robot.joint_names if j not in found]
    if lacking:
        log.warning(
            "the bag has no readings of %s: pincal calibrate holds them at their neutral value", ", ".join(lacking)
        )


def _poses(args: argparse.Namespace, robot, outputs) -> int:
    from dataclasses import replace

    from pincal.kinds.pose_set import pose_set_csv
    from pincal.measurement.bag import read_streams
    from pincal.measurement.bag_poses import BAG_SETTINGS, poses_from_streams

    kind = "pose" if args.pose else "point"
    keep = robot.joint_names if robot is not None else None
    joints, target = read_streams(args.bag, args.joints, args.pose or args.point, kind, keep)
    _explain_joints(robot, joints.names, joints.dropped)
    settings = replace(BAG_SETTINGS, max_lag_s=args.max_lag)
    result = poses_from_streams(joints, target, settings, args.lag, args.joint_resolution)
    with outputs.transaction():
        outputs.write_text(args.output, pose_set_csv(result.poses))
    print(result.summary(), file=sys.stderr if outputs.stdout_taken else sys.stdout)
    log.info("wrote %d %s to %s", len(result.poses), "points" if kind == "point" else "poses", args.output)
    return 0


def _sensor_file(output: Path, sensor: str) -> Path:
    """``OUT_<sensor>.csv`` beside ``OUT.csv`` (the sensor's name made safe for a file name)."""
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", sensor).strip("._") or "sensor"
    return output.with_name(f"{output.stem}_{safe}{output.suffix or '.csv'}")


def _robot_calibration(args: argparse.Namespace, robot, outputs) -> int:
    from pincal.exceptions import DataError
    from pincal.kinds.observations import observations_csv
    from pincal.measurement.robot_calibration import read_calibration_data

    keep = robot.joint_names if robot is not None else None
    capture = read_calibration_data(args.bag, args.robot_calibration or None, keep)
    sensors = capture.sensors
    if args.sensor is not None:
        if args.sensor not in sensors:
            raise DataError(
                f"--sensor {args.sensor}: not in the capture; its sensors: {', '.join(sensors)}", str(args.bag)
            )
        sensors = {args.sensor: sensors[args.sensor]}
    some = next(iter(sensors.values()))
    _explain_joints(robot, some.joint_names, capture.dropped)
    if len(sensors) > 1 and str(args.output) == "-":
        raise UsageError(
            f"-o -: the capture has {len(sensors)} sensors ({', '.join(sensors)}); give a file or --sensor"
        )
    files = {name: args.output if len(sensors) == 1 else _sensor_file(args.output, name) for name in sensors}
    if len(sensors) > 1:
        for path in files.values():
            outputs.file(path)
    with outputs.transaction():
        for name, path in files.items():
            outputs.write_text(path, observations_csv(sensors[name]))
    print(capture.summary(), file=sys.stderr if outputs.stdout_taken else sys.stdout)
    for name, path in files.items():
        log.info("wrote sensor %s (%d features) to %s", name, len(sensors[name]), path)
    return 0
