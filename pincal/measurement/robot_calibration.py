"""robot_calibration's captures in: ``CalibrationData`` messages of a bag -> ``points`` files.

ROS's ``robot_calibration`` (github.com/mikeferguson/robot_calibration) captures one
``robot_calibration_msgs/CalibrationData`` message per pose of the robot, on the topic
``/calibration_data`` of the bag its ``calibrate`` node writes and reads (with the URDF on
``/robot_description``). A message holds the joint states of that pose and one ``Observation``
per sensor: its name, the features it detected (``geometry_msgs/PointStamped``; e.g. the
checkerboard corners, in the camera frame), the camera's information and, for debugging, a
point cloud and an image.

:func:`read_calibration_data` turns each sensor into observations of pincal's ``points`` kind
(``config,<joints>,marker,x,y,z``; ``docs/formats.md``): one configuration per message (its
joint states), feature ``k`` as marker ``k`` (a checkerboard corner keeps its index), its
position in the sensor's frame (the kind's measurement frame ``ref``). What pincal does not
read is said, one line each (:attr:`CalibrationCapture.notes`): point clouds, camera_info,
images, and 2-D features (``z = 0`` throughout: pixel detections); a sensor whose features are
the same in every message (robot_calibration's *chain* sensor: the target's geometry on the
robot, not a measurement) is written but flagged.

The message definitions (:data:`MESSAGE_DEFINITIONS`) are copied verbatim from
``robot_calibration_msgs/msg/*.msg`` of mikeferguson/robot_calibration (branch ``ros2``,
commit 89d9f40; unchanged on ``ros1`` since 2015) and registered with ``rosbags``' type
system, so that bags which do not embed their types (ROS 2 before Iron) are read too.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pincal.exceptions import DataError
from pincal.kinds.observations import KindSettings, Observations
from pincal.kinds.points import PointsKind
from pincal.measurement.bag import default_typestore, open_bag, ros_type

CALIBRATION_DATA = "robot_calibration_msgs/msg/CalibrationData"
#: The topic robot_calibration's ``calibrate`` node records and reads.
DEFAULT_TOPIC = "/calibration_data"

#: ``robot_calibration_msgs`` as upstream defines them (see the module docstring).
MESSAGE_DEFINITIONS = {
    "robot_calibration_msgs/msg/CalibrationData": """\
# State of the robot when this data was collected
sensor_msgs/JointState  joint_states

# Observations, one entry per sensor that is collecting data
Observation[]           observations
""",
    "robot_calibration_msgs/msg/Observation": """\
# Name of the "sensor" that generate this data.
string sensor_name

# Features "detected" by the sensor.
geometry_msgs/PointStamped[] features

# Sensor information
ExtendedCameraInfo ext_camera_info

# Debugging data (optional)
sensor_msgs/PointCloud2 cloud
sensor_msgs/Image image
""",
    "robot_calibration_msgs/msg/ExtendedCameraInfo": """\
sensor_msgs/CameraInfo  camera_info
CameraParameter[]       parameters
""",
    "robot_calibration_msgs/msg/CameraParameter": """\
string name
float64 value
""",
}


def register_types(typestore: Any) -> Any:
    """Register ``robot_calibration_msgs`` in a ``rosbags`` typestore (and return it).

    Raises:
        DataError: The store already holds these names with other definitions.
    """
    from rosbags.typesys import TypesysError, get_types_from_msg

    types: dict[str, Any] = {}
    for name, text in MESSAGE_DEFINITIONS.items():
        types.update(get_types_from_msg(text, name))
    try:
        typestore.register(types)
    except TypesysError as exc:
        raise DataError(f"cannot register robot_calibration_msgs: {exc}") from None
    return typestore


@dataclass(frozen=True, eq=False)
class CalibrationCapture:
    """The ``points`` observations of each sensor of a robot_calibration capture.

    Attributes:
        sensors: Observations per sensor name, in first-appearance order.
        frames: The frame of each sensor's features.
        topic: The topic read.
        messages: ``CalibrationData`` messages read (configurations).
        dropped: Joints of the joint states that were not kept.
        notes: What was not read or needs care, one line each.
        source: The bag.
    """

    sensors: dict[str, Observations]
    frames: dict[str, str]
    topic: str
    messages: int
    dropped: tuple[str, ...] = ()
    notes: tuple[str, ...] = ()
    source: str | None = None

    def summary(self) -> str:
        """What a person reads after ``pincal import-bag --robot-calibration``."""
        lines = [f"{self.topic} (robot_calibration_msgs/CalibrationData): {self.messages} messages (configurations)"]
        for name, obs in self.sensors.items():
            markers = len(obs.objects("marker"))
            lines.append(
                f"sensor {name}: {len(obs)} features of {markers} markers in {len(obs.labels)} configurations, "
                f"frame {self.frames[name] or '(none)'}"
            )
        return "\n".join(lines + [f"note: {n}" for n in self.notes])


def _topic(reader: Any, topic: str | None, src: str) -> str:
    """The CalibrationData topic: ``topic``, or the only one of that type."""
    topics = reader.topics
    found = [n for n, i in sorted(topics.items()) if i.msgtype == CALIBRATION_DATA]
    if topic is None:
        if len(found) != 1:
            have = ", ".join(f"{n} ({ros_type(i.msgtype or '?')})" for n, i in sorted(topics.items()))
            what = "no topic" if not found else f"{len(found)} topics ({', '.join(found)}); name one"
            raise DataError(
                f"--robot-calibration: {what} of type robot_calibration_msgs/CalibrationData; "
                f"the bag has {have or 'no topics'}",
                src,
            )
        return found[0]
    if topic not in topics or topics[topic].msgtype != CALIBRATION_DATA:
        what = "no such topic" if topic not in topics else f"the topic is {ros_type(topics[topic].msgtype or '?')}"
        raise DataError(
            f"--robot-calibration {topic}: {what}; topics of type robot_calibration_msgs/CalibrationData: "
            f"{', '.join(found) or 'none'}",
            src,
        )
    return topic


@dataclass
class _Sensor:
    """One sensor's features gathered over the messages."""

    frames: dict[str, int]
    config: list[int]
    markers: list[str]
    xyz: list[tuple[float, float, float]]
    non_finite: int = 0
    clouds: int = 0
    camera_infos: int = 0
    images: int = 0


def _joints(msg: Any, keep: Sequence[str] | None) -> tuple[dict[str, float], set[str]]:
    """The kept joint readings of one message and the names dropped."""
    js = msg.joint_states
    values = {n: float(p) for n, p in zip(js.name, js.position, strict=False)}
    kept = {n: v for n, v in values.items() if keep is None or n in keep}
    return kept, set(values) - set(kept)


def _gather(sensor: _Sensor, obs: Any, config: int) -> None:
    for k, f in enumerate(obs.features):
        xyz = (float(f.point.x), float(f.point.y), float(f.point.z))
        if not np.all(np.isfinite(xyz)):
            sensor.non_finite += 1
            continue
        sensor.frames[f.header.frame_id] = sensor.frames.get(f.header.frame_id, 0) + 1
        sensor.config.append(config)
        sensor.markers.append(str(k))
        sensor.xyz.append(xyz)
    sensor.clouds += int(len(obs.cloud.data) > 0)
    info = obs.ext_camera_info.camera_info
    sensor.camera_infos += int(info.width > 0 or len(obs.ext_camera_info.parameters) > 0)
    sensor.images += int(len(obs.image.data) > 0)


def read_calibration_data(
    path: str | Path, topic: str | None = None, keep: Sequence[str] | None = None
) -> CalibrationCapture:
    """Every sensor of a robot_calibration capture as ``points`` observations (module docstring).

    Args:
        path: The bag (ROS 1 or ROS 2).
        topic: The CalibrationData topic (default: the only topic of that type).
        keep: Joints to keep, in this order (default: every joint of the joint states).

    Raises:
        DataError: No (or several) CalibrationData topics, no features, a sensor whose features
            change frame, messages without the kept joints, a damaged bag.
    """
    src = str(path)
    sensors: dict[str, _Sensor] = {}
    q: list[dict[str, float]] = []
    dropped: set[str] = set()
    with open_bag(path, register_types(default_typestore())) as reader:
        topic = _topic(reader, topic, src)
        cons = [c for c in reader.connections if c.topic == topic]
        for con, _, raw in reader.messages(connections=cons):
            msg = reader.deserialize(raw, con.msgtype)
            values, gone = _joints(msg, keep)
            dropped |= gone
            for obs in msg.observations:
                _gather(sensors.setdefault(obs.sensor_name, _Sensor({}, [], [], [])), obs, len(q))
            q.append(values)
    if not q:
        raise DataError(f"--robot-calibration {topic}: no messages", src)
    names = _joint_names(q, keep, topic, src)
    Q = np.array([[c[n] for n in names] for c in q])
    out, frames, notes = {}, {}, []
    for name, s in sensors.items():
        obs, frame, sensor_notes = _observations(name, s, names, Q, src)
        notes += sensor_notes
        if obs is not None:
            out[name], frames[name] = obs, frame
    if not out:
        raise DataError(f"--robot-calibration {topic}: no sensor has 3-D features to import; " + "; ".join(notes), src)
    order = [n for n in (keep or ()) if n in dropped] + sorted(dropped - set(keep or ()))
    return CalibrationCapture(out, frames, topic, len(q), tuple(order), tuple(notes), src)


def _joint_names(q: list[dict[str, float]], keep: Sequence[str] | None, topic: str, src: str) -> list[str]:
    """The joints kept: in ``keep``'s order (else first seen), each in every message's joint states."""
    seen = list(dict.fromkeys(n for c in q for n in c))
    names = [n for n in keep if n in seen] if keep is not None else seen
    if not names:
        raise DataError(
            f"--robot-calibration {topic}: the joint states carry none of the robot's joints ({', '.join(keep or ())})",
            src,
        )
    partial = [n for n in names if any(n not in c for c in q)]
    if partial:
        count = sum(any(n not in c for n in partial) for c in q)
        raise DataError(
            f"--robot-calibration {topic}: joints {', '.join(partial)} are missing from the joint states "
            f"of {count} of {len(q)} messages",
            src,
        )
    return names


def _observations(
    name: str, s: _Sensor, joints: list[str], Q: np.ndarray, src: str
) -> tuple[Observations | None, str, list[str]]:
    """One sensor's ``points`` observations (None when not importable) and its notes."""
    notes = []
    for n, unit, what in (
        (s.clouds, "messages", "point clouds (sensor_msgs/PointCloud2) are not read: pincal has no kind for them"),
        (s.camera_infos, "messages", "camera_info (ExtendedCameraInfo) is not read: 3-D features need no intrinsics"),
        (s.images, "messages", "images (sensor_msgs/Image) are not read"),
        (s.non_finite, "features", "features with non-finite coordinates were skipped"),
    ):
        if n:
            notes.append(f"sensor {name}: {what} ({n} {unit})")
    if not s.xyz:
        notes.append(f"sensor {name}: no features, nothing written")
        return None, "", notes
    if len(s.frames) > 1:
        frames = ", ".join(f"{f or '(none)'} ({k})" for f, k in s.frames.items())
        raise DataError(f"sensor {name}: its features change frame ({frames}); the points kind needs one frame", src)
    xyz = np.array(s.xyz)
    if np.all(xyz[:, 2] == 0.0) and np.ptp(xyz, axis=0).max() > 0 and not _constant(s):
        notes.append(
            f"sensor {name}: 2-D features (z = 0 throughout: pixel detections) are not imported: pincal's "
            "pixels kind needs the camera's intrinsics, which it does not read from camera_info"
        )
        return None, "", notes
    if _constant(s):
        notes.append(
            f"sensor {name}: the same features in every message: the target's geometry on the robot "
            "(robot_calibration's chain sensor), not a measurement; written, but do not calibrate from it"
        )
    used = sorted(set(s.config))
    index = {c: i for i, c in enumerate(used)}
    labels = tuple(f"c{c + 1:03d}" for c in used)
    settings = KindSettings(PointsKind.name, PointsKind.sigma)
    config = np.array([index[c] for c in s.config])
    ids, values = PointsKind.id_columns, PointsKind.value_columns
    obs = Observations(
        "points", tuple(joints), labels, Q[used], config, (tuple(s.markers),), xyz, settings, ids, values, src
    )
    return obs, next(iter(s.frames)), notes


def _constant(s: _Sensor) -> bool:
    """Whether every message saw the same features at the same coordinates."""
    per: dict[int, list[tuple[str, tuple[float, float, float]]]] = {}
    for c, m, p in zip(s.config, s.markers, s.xyz, strict=True):
        per.setdefault(c, []).append((m, p))
    first = next(iter(per.values()))
    return len(per) > 1 and all(v == first for v in per.values())
