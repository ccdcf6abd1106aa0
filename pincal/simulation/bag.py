"""Simulated ROS bags: a robot holding static poses, watched by a tracker on its own clock.

A virtual testbed for :mod:`pincal.measurement.bag` and ``pincal import-bag``, written by
``rosbags`` itself in the real formats (ROS 1 ``.bag``; ROS 2 sqlite3 or MCAP):

* :func:`simulate_bag_experiment`: a "true" robot (placements perturbed by
  :func:`pincal.simulation.synthetic.perturb_parameters`) visits ``n_poses`` configurations
  (:func:`pincal.simulation.synthetic.sample_configurations`), dwelling at each (random 1.8-3 s) and
  moving between them (random 1.2-2.4 s, smooth profile). Joint states are stamped on the
  robot's clock; the tracker's measurements of the tool (:func:`pincal.simulation.synthetic.simulate_pose_set`
  with per-frame noise) on the tracker's clock, ``lag`` seconds ahead; messages are dropped at
  random and in bursts (a joint burst during a move, a tracker burst during a dwell).
* :func:`write_bag`: the joint states on ``/joint_states`` and the tracker as a
  ``PoseStamped``, ``PointStamped``, ``TransformStamped`` or a TF child frame
  (``/tf``, with a distractor transform in every message).
* :func:`write_calibration_data_bag`: robot_calibration's capture: one ``CalibrationData``
  message per configuration with a camera sensor (checkerboard corners in the camera frame,
  3-D) and the chain sensor (the corners in the gripper frame, the same every time).

SI units; stamps in seconds since the epoch (the robot's clock starts at :data:`EPOCH`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pincal.kinds.pose_set import PoseSet, simulate_pose_set
from pincal.measurement.robot_calibration import DEFAULT_TOPIC, register_types
from pincal.model.calibration_model import CalibrationModel
from pincal.model.presets import placements_preset
from pincal.model.robot import Robot, load_robot
from pincal.simulation.synthetic import perturb_parameters, sample_configurations

#: The robot clock's reading at the start of a simulated recording [s].
EPOCH = 1_700_000_000.0
#: Record-time latency of every message after its header stamp (true time) [s].
LATENCY_S = 0.004


@dataclass(frozen=True, eq=False)
class BagExperiment:
    """What a simulated bag holds, and the truth behind it.

    Attributes:
        model: Calibration model of the robot (nominal parameters).
        theta: True parameter values.
        truth: Noise-free pose set at the dwell configurations (labels ``s001`` ...).
        joint_time: Joint-state stamps on the robot clock [s].
        joint_q: Joint readings [rad], shape ``(n, nq)``.
        meas_time: Measurement stamps on the tracker clock [s].
        meas_position: Measured tool positions ``p_ref_tool`` [m], shape ``(m, 3)``.
        meas_quaternion: Measured orientations ``(qx, qy, qz, qw)``, shape ``(m, 4)``.
        lag: Tracker clock minus robot clock [s].
    """

    model: CalibrationModel
    theta: np.ndarray
    truth: PoseSet
    joint_time: np.ndarray
    joint_q: np.ndarray
    meas_time: np.ndarray
    meas_position: np.ndarray
    meas_quaternion: np.ndarray
    lag: float


def _schedule(
    n: int, rng: np.random.Generator, dwell: tuple[float, float], move: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """Start and end of each dwell [s from the start]."""
    starts, ends, t = [], [], 0.0
    for _ in range(n):
        starts.append(t)
        t += rng.uniform(*dwell)
        ends.append(t)
        t += rng.uniform(*move)
    return np.array(starts), np.array(ends)


def _trajectory(t: np.ndarray, q: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Joint values at times ``t``: dwell at ``q[i]`` in window i, smooth moves between."""
    out = np.empty((len(t), q.shape[1]))
    i = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(q) - 1)
    for k, (tk, ik) in enumerate(zip(t, i, strict=True)):
        if tk <= ends[ik] or ik == len(q) - 1:
            out[k] = q[ik]
        else:
            s = (tk - ends[ik]) / (starts[ik + 1] - ends[ik])
            out[k] = q[ik] + (q[ik + 1] - q[ik]) * 0.5 * (1.0 - np.cos(np.pi * s))  # zero speed at both ends
    return out


def _drop(t: np.ndarray, rng: np.random.Generator, fraction: float, burst: tuple[float, float]) -> np.ndarray:
    """Which samples survive: a random ``fraction`` and the ``burst`` interval [s] are dropped."""
    keep = rng.random(len(t)) >= fraction
    return keep & ~((t >= burst[0]) & (t < burst[1]))


def simulate_bag_experiment(
    robot: str | Robot = "ur5",
    n_poses: int = 20,
    rng: np.random.Generator | None = None,
    *,
    lag: float = 0.37,
    joint_rate: float = 125.0,
    tracker_rate: float = 60.0,
    sigma_t: float = 2e-4,
    sigma_r: float = 2e-3,
    joint_sigma: float = 1e-5,
    drop: float = 0.03,
    dwell: tuple[float, float] = (1.8, 3.0),
    move: tuple[float, float] = (1.2, 2.4),
) -> BagExperiment:
    """A robot holding static poses and a tracker on its own clock (see the module docstring).

    Args:
        robot: Robot name or loaded robot.
        n_poses: Static poses (dwells).
        rng: Random generator (default seeded 0).
        lag: Tracker clock minus robot clock [s].
        joint_rate: Joint-state rate [Hz].
        tracker_rate: Tracker rate [Hz].
        sigma_t: Tracker position noise per frame and axis [m].
        sigma_r: Tracker rotation noise per frame and axis [rad].
        joint_sigma: Joint reading noise [rad].
        drop: Fraction of the messages of each stream dropped at random.
        dwell: Range of the dwell durations [s].
        move: Range of the move durations [s].
    """
    rng = np.random.default_rng(0) if rng is None else rng
    robot = load_robot(robot) if isinstance(robot, str) else robot
    model = CalibrationModel(robot, placements_preset(robot))
    theta = perturb_parameters(model.parameters, rng, 1e-3, 2e-3)
    q = sample_configurations(model, n_poses, rng)
    starts, ends = _schedule(n_poses, rng, dwell, move)
    truth = simulate_pose_set(model, theta, q, prefix="s")
    tj = np.arange(0.0, ends[-1], 1.0 / joint_rate)
    tj = tj[_drop(tj, rng, drop, (ends[1] + 0.2, ends[1] + 0.6))]  # a burst in the second move
    qj = _trajectory(tj, q, starts, ends) + rng.normal(0.0, joint_sigma, (len(tj), robot.nq))
    tm = np.arange(0.5, ends[-1], 1.0 / tracker_rate)  # the tracker's node starts later
    tm = tm[_drop(tm, rng, drop, (starts[2] + 0.5, starts[2] + 0.9))]  # a burst in the third dwell
    meas = simulate_pose_set(model, theta, _trajectory(tm, q, starts, ends), rng, sigma_t, sigma_r)
    assert meas.quaternion is not None
    return BagExperiment(
        model, theta, truth, EPOCH + tj, qj, EPOCH + tm + lag, np.array(meas.position), np.array(meas.quaternion), lag
    )


# -- writing -----------------------------------------------------------------------------------


def typestore(ros: int) -> Any:
    """ROS 1 Noetic's or ROS 2 Humble's types, with robot_calibration_msgs registered."""
    from rosbags.typesys import Stores, get_typestore

    if ros not in (1, 2):
        raise ValueError(f"ros must be 1 or 2, got {ros!r}")
    return register_types(get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE))


_NUMPY = {"float64": np.float64, "float32": np.float32, "uint8": np.uint8, "int8": np.int8, "uint16": np.uint16}
_NUMPY |= {"int16": np.int16, "uint32": np.uint32, "int32": np.int32, "uint64": np.uint64, "int64": np.int64}


def _default(ts: Any, desc: tuple) -> Any:
    """The zero value of a field description of a ``rosbags`` typestore."""
    from rosbags.interfaces import Nodetype

    kind, rest = desc
    if kind == Nodetype.BASE:
        base = rest[0]
        return "" if base == "string" else False if base == "bool" else 0.0 if base.startswith("float") else 0
    if kind == Nodetype.NAME:
        return message(ts, rest)
    inner, size = rest
    if inner[0] == Nodetype.BASE and inner[1][0] in _NUMPY:
        return np.zeros(size if kind == Nodetype.ARRAY else 0, dtype=_NUMPY[inner[1][0]])
    return [_default(ts, inner) for _ in range(size if kind == Nodetype.ARRAY else 0)]


def message(ts: Any, msgtype: str, **fields: Any) -> Any:
    """A message of ``msgtype`` with ``fields`` set and every other field zero (empty)."""
    _, defs = ts.fielddefs[msgtype]
    values = {name: fields[name] if name in fields else _default(ts, desc) for name, desc in defs}
    unknown = set(fields) - set(values)
    if unknown:
        raise ValueError(f"{msgtype} has no fields {sorted(unknown)}")
    return ts.types[msgtype](**values)


def header(ts: Any, stamp: float, frame: str) -> Any:
    """A ``std_msgs/Header`` stamped ``stamp`` [s] in ``frame``."""
    sec = int(np.floor(stamp))
    nsec = min(int(round((stamp - sec) * 1e9)), 999_999_999)
    time = message(ts, "builtin_interfaces/msg/Time", sec=sec, nanosec=nsec)
    return message(ts, "std_msgs/msg/Header", stamp=time, frame_id=frame)


def _pose_message(ts: Any, as_: str, stamp: float, p: np.ndarray, quat: np.ndarray) -> tuple[str, Any]:
    """``(type, message)`` of one tracker measurement, written as ``as_``."""
    h = header(ts, stamp, "tracker")
    point = message(ts, "geometry_msgs/msg/Point", x=p[0], y=p[1], z=p[2])
    if as_ == "point":
        return "geometry_msgs/msg/PointStamped", message(ts, "geometry_msgs/msg/PointStamped", header=h, point=point)
    q = message(ts, "geometry_msgs/msg/Quaternion", x=quat[0], y=quat[1], z=quat[2], w=quat[3])
    if as_ == "pose":
        pose = message(ts, "geometry_msgs/msg/Pose", position=point, orientation=q)
        return "geometry_msgs/msg/PoseStamped", message(ts, "geometry_msgs/msg/PoseStamped", header=h, pose=pose)
    v = message(ts, "geometry_msgs/msg/Vector3", x=p[0], y=p[1], z=p[2])
    tf = message(
        ts,
        "geometry_msgs/msg/TransformStamped",
        header=h,
        child_frame_id="tracker/tool",
        transform=message(ts, "geometry_msgs/msg/Transform", translation=v, rotation=q),
    )
    if as_ == "transform":
        return "geometry_msgs/msg/TransformStamped", tf
    other = message(ts, "geometry_msgs/msg/TransformStamped", header=header(ts, stamp, "world"), child_frame_id="base")
    return "tf2_msgs/msg/TFMessage", message(ts, "tf2_msgs/msg/TFMessage", transforms=[other, tf])


class _BagWriter:
    """One ``rosbags`` writer (ROS 1, or ROS 2 with a storage plugin) behind a common interface."""

    def __init__(self, path: Path, ros: int, storage: str):
        from rosbags.rosbag1 import Writer as Writer1
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        self.ts = typestore(ros)
        self.ros = ros
        if ros == 1:
            self.writer: Any = Writer1(path)
        else:
            plugin = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}[storage]
            self.writer = Writer2(path, version=9, storage_plugin=plugin)
        self.connections: dict[str, Any] = {}

    def __enter__(self) -> _BagWriter:
        self.writer.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.writer.close()

    def write(self, topic: str, msgtype: str, msg: Any, record_time: float) -> None:
        """Serialise ``msg`` onto ``topic`` at ``record_time`` [s]."""
        if topic not in self.connections:
            self.connections[topic] = self.writer.add_connection(topic, msgtype, typestore=self.ts)
        data = self.ts.serialize_ros1(msg, msgtype) if self.ros == 1 else self.ts.serialize_cdr(msg, msgtype)
        self.writer.write(self.connections[topic], int(round(record_time * 1e9)), data)


def write_bag(
    path: str | Path,
    exp: BagExperiment,
    ros: int = 1,
    storage: str = "sqlite3",
    *,
    as_: str = "pose",
    joints_topic: str = "/joint_states",
    pose_topic: str | None = None,
    extra_joints: tuple[str, ...] = (),
) -> Path:
    """Write the experiment's streams as a bag (in record-time order).

    Args:
        path: A new ``.bag`` file (ROS 1) or a new folder (ROS 2).
        exp: The experiment.
        ros: 1 or 2.
        storage: ROS 2 storage plugin, ``sqlite3`` or ``mcap``.
        as_: The tracker as ``pose`` (PoseStamped), ``point`` (PointStamped), ``transform``
            (TransformStamped) or ``tf`` (child ``tracker/tool`` of a TFMessage).
        joints_topic: Topic of the joint states.
        pose_topic: Topic of the tracker (default ``/tracker/pose``, ``/tracker/point``,
            ``/tracker/transform`` or ``/tf``).
        extra_joints: Joints the joint states carry besides the robot's (read 0), e.g. a gripper's.

    Returns:
        ``path``.
    """
    path = Path(path)
    topic = pose_topic or ("/tf" if as_ == "tf" else f"/tracker/{as_}")
    names = [*exp.model.robot.joint_names, *extra_joints]
    extra = np.zeros(len(extra_joints))
    events = [(t + LATENCY_S, 0, i) for i, t in enumerate(exp.joint_time)]
    events += [(t - exp.lag + LATENCY_S, 1, i) for i, t in enumerate(exp.meas_time)]
    with _BagWriter(path, ros, storage) as w:
        ts = w.ts
        for record, which, i in sorted(events):
            if which == 0:
                msg = message(
                    ts,
                    "sensor_msgs/msg/JointState",
                    header=header(ts, exp.joint_time[i], ""),
                    name=names,
                    position=np.concatenate([exp.joint_q[i], extra]),
                )
                w.write(joints_topic, "sensor_msgs/msg/JointState", msg, record)
            else:
                msgtype, msg = _pose_message(ts, as_, exp.meas_time[i], exp.meas_position[i], exp.meas_quaternion[i])
                w.write(topic, msgtype, msg, record)
    return path


@dataclass(frozen=True, eq=False)
class CaptureExperiment:
    """What a simulated robot_calibration capture holds, and the truth behind it.

    Attributes:
        model: Calibration model of the robot (nominal parameters).
        theta: True parameter values.
        q: Joint configurations, one per ``CalibrationData`` message [rad], shape ``(n, nq)``.
        corners: Checkerboard corners in the measured (tool) frame [m], shape ``(k, 3)``.
        points: The corners in the camera frame, as measured (with noise) [m], shape ``(n, k, 3)``.
    """

    model: CalibrationModel
    theta: np.ndarray
    q: np.ndarray
    corners: np.ndarray
    points: np.ndarray


#: The sensors of a simulated capture (robot_calibration's checkerboard finder's names).
CAMERA_SENSOR, CHAIN_SENSOR = "camera", "arm"
CAMERA_FRAME, TOOL_FRAME = "camera_rgb_optical_frame", "gripper_link"
#: Joints that a robot's joint states carry besides the arm's (not in the UR5's URDF).
EXTRA_JOINTS = ("gripper_finger_joint",)


def _observation(ts: Any, sensor: str, frame: str, points: np.ndarray, stamp: float, camera: bool) -> Any:
    """One ``robot_calibration_msgs/Observation``: features in ``frame``, camera info and cloud if ``camera``."""
    features = [
        message(
            ts,
            "geometry_msgs/msg/PointStamped",
            header=header(ts, stamp, frame),
            point=message(ts, "geometry_msgs/msg/Point", x=p[0], y=p[1], z=p[2]),
        )
        for p in points
    ]
    fields: dict[str, Any] = {"sensor_name": sensor, "features": features}
    if camera:
        info = message(ts, "sensor_msgs/msg/CameraInfo", header=header(ts, stamp, frame), width=640, height=480)
        param = message(ts, "robot_calibration_msgs/msg/CameraParameter", name="z_scaling", value=1.0)
        fields["ext_camera_info"] = message(
            ts, "robot_calibration_msgs/msg/ExtendedCameraInfo", camera_info=info, parameters=[param]
        )
        cloud = np.asarray(points, dtype=np.float32).tobytes()
        fields["cloud"] = message(
            ts,
            "sensor_msgs/msg/PointCloud2",
            header=header(ts, stamp, frame),
            height=1,
            width=len(points),
            point_step=12,
            row_step=12 * len(points),
            data=np.frombuffer(cloud, dtype=np.uint8).copy(),
        )
    return message(ts, "robot_calibration_msgs/msg/Observation", **fields)


def write_calibration_data_bag(
    path: str | Path,
    robot: str | Robot = "ur5",
    n: int = 16,
    rng: np.random.Generator | None = None,
    ros: int = 1,
    storage: str = "sqlite3",
    sigma: float = 5e-4,
) -> CaptureExperiment:
    """robot_calibration's capture of a "true" robot seen by a fixed depth camera.

    One ``CalibrationData`` message per configuration on ``/calibration_data`` (with the URDF on
    ``/robot_description``, as robot_calibration records it): the joint states (the arm's and
    :data:`EXTRA_JOINTS`), the camera sensor (a 4 x 3 checkerboard's corners on the tool, in the
    camera frame, noise ``sigma`` [m] per axis; with its camera info and point cloud) and the
    chain sensor (the same corners in the gripper frame).

    Args:
        path: A new ``.bag`` file (ROS 1) or a new folder (ROS 2).
        robot: Robot name or loaded robot.
        n: Configurations (messages).
        rng: Random generator (default seeded 0).
        ros: 1 or 2.
        storage: ROS 2 storage plugin, ``sqlite3`` or ``mcap``.
        sigma: Camera noise per axis [m].
    """
    rng = np.random.default_rng(0) if rng is None else rng
    robot = load_robot(robot) if isinstance(robot, str) else robot
    model = CalibrationModel(robot, placements_preset(robot))
    theta = perturb_parameters(model.parameters, rng, 1e-3, 2e-3)
    q = sample_configurations(model, n, rng)
    ix, iy = np.meshgrid(np.arange(4), np.arange(3))
    corners = np.stack([0.03 * ix.ravel(), 0.03 * iy.ravel(), np.zeros(ix.size)], axis=1) + [-0.045, -0.03, 0.05]
    R, p = model.predict(theta, q)
    points = np.einsum("nij,kj->nki", R, corners) + p[:, None, :] + rng.normal(0.0, sigma, (n, len(corners), 3))
    names = [*robot.joint_names, *EXTRA_JOINTS]
    with _BagWriter(Path(path), ros, storage) as w:
        ts = w.ts
        urdf = message(ts, "std_msgs/msg/String", data=robot.urdf or robot.urdf_path.read_text())
        w.write("/robot_description", "std_msgs/msg/String", urdf, EPOCH)
        for i in range(n):
            stamp = EPOCH + 10.0 * (i + 1)
            js = message(
                ts,
                "sensor_msgs/msg/JointState",
                header=header(ts, stamp, ""),
                name=names,
                position=np.concatenate([q[i], np.zeros(len(EXTRA_JOINTS))]),
            )
            obs = [
                _observation(ts, CAMERA_SENSOR, CAMERA_FRAME, points[i], stamp, camera=True),
                _observation(ts, CHAIN_SENSOR, TOOL_FRAME, corners, stamp, camera=False),
            ]
            msg = message(ts, "robot_calibration_msgs/msg/CalibrationData", joint_states=js, observations=obs)
            w.write(DEFAULT_TOPIC, "robot_calibration_msgs/msg/CalibrationData", msg, stamp + LATENCY_S)
    return CaptureExperiment(model, theta, q, corners, points)
