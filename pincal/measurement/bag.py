"""ROS bags in: ROS 1 ``.bag`` and ROS 2 bags (sqlite3 and MCAP storage), read with ``rosbags``.

``rosbags`` is pure Python: no ROS installation is needed. A ROS 2 bag is its folder (with
``metadata.yaml``) or one of its storage files (``.db3``, ``.mcap``); a ROS 1 bag is a
``.bag`` file. Message types are the ones the bag embeds (ROS 1 always, ROS 2 from Iron on);
a ROS 2 bag without them is read with ROS 2 Humble's standard types.

This module reads what a calibration needs:

* :func:`list_topics` -- topics, types, message counts and rates (record time), and the child
  frames of TF topics;
* :func:`read_streams` -- one pass over the bag for a ``sensor_msgs/JointState`` topic (the
  joint readings, :class:`JointStream`) and a measurement topic (:class:`PoseStream`): a
  ``geometry_msgs`` ``PoseStamped`` or ``TransformStamped``, a child frame of a
  ``tf2_msgs/TFMessage`` topic (``/tf:tool``), or a ``PointStamped`` (position only).

Times are the messages' header stamps [s] (when the measurement was taken), never the record
time (when the recorder received it); the two streams may be stamped on different clocks
(:mod:`pincal.measurement.bag_poses` estimates their offset). Positions [m], quaternions
scalar-last ``(qx, qy, qz, qw)`` as in ROS.
"""

from __future__ import annotations

import contextlib
import math
import sqlite3
import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pincal.exceptions import DataError, UsageError
from pincal.io.text import freeze_field

JOINT_STATE = "sensor_msgs/msg/JointState"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TRANSFORM_STAMPED = "geometry_msgs/msg/TransformStamped"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
POINT_STAMPED = "geometry_msgs/msg/PointStamped"
#: Types a ``--pose`` topic may have (a TFMessage topic needs ``TOPIC:CHILD``).
POSE_TYPES = (POSE_STAMPED, TRANSFORM_STAMPED, TF_MESSAGE)
#: Types a ``--point`` topic may have (of a pose, only the position is kept).
POINT_TYPES = (POINT_STAMPED, *POSE_TYPES)
#: A stream's gap longer than this many median periods counts as dropped messages.
GAP_PERIODS = 3.0


def _reader_errors() -> tuple[type[BaseException], ...]:
    """The exceptions ``rosbags`` (and its storage back ends) raise on a damaged bag."""
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as ReaderError1
    from rosbags.rosbag2 import ReaderError as ReaderError2
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    errors: list[type[BaseException]] = [AnyReaderError, ReaderError1, ReaderError2, SerdeError, TypesysError]
    with contextlib.suppress(ImportError):
        import apsw  # rosbags' sqlite3 back end when installed

        errors.append(apsw.Error)
    return (*errors, sqlite3.Error, struct.error, EOFError, UnicodeDecodeError)


def default_typestore() -> Any:
    """ROS 2 Humble's standard message types (for ROS 2 bags that do not embed their types)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


@contextlib.contextmanager
def open_bag(path: str | Path, typestore: Any | None = None) -> Iterator[Any]:
    """An open ``rosbags.highlevel.AnyReader`` of a bag; its errors become one-line DataErrors.

    Args:
        path: A ROS 1 ``.bag`` file, a ROS 2 bag folder, or a ROS 2 ``.db3`` / ``.mcap`` file.
        typestore: Types for a ROS 2 bag that embeds none (default :func:`default_typestore`).

    Raises:
        DataError: A missing path, or a bag that cannot be read (truncated, damaged, not a bag).
    """
    from rosbags.highlevel import AnyReader

    path = Path(path)
    src = str(path)
    if path.name == "metadata.yaml" and path.is_file():
        path = path.parent  # a ROS 2 bag named by its metadata: the bag is the folder
    if not path.exists():
        raise DataError("bag not found (a ROS 1 .bag file, a ROS 2 bag folder, or its .db3 / .mcap file)", src)
    errors = _reader_errors()
    try:
        reader = AnyReader([path], default_typestore=typestore or default_typestore())
        reader.open()
    except errors as exc:
        raise DataError(f"cannot read the bag: {_why(exc)}", src) from None
    try:
        yield reader
    except errors as exc:
        raise DataError(f"cannot read the bag: {_why(exc)}", src) from None
    finally:
        with contextlib.suppress(*errors):
            reader.close()


def _why(exc: BaseException) -> str:
    """Why a bag cannot be read, with what usually causes it."""
    text = " ".join(str(a) for a in exc.args) or type(exc).__name__
    if text.startswith("Unrecognized storage format"):
        return f"{text}: not a bag (a ROS 1 .bag file, a ROS 2 bag folder, or its .db3 / .mcap file)"
    return f"{text} (truncated or damaged: a recording that was not closed, or a partial copy)"


def ros_type(msgtype: str) -> str:
    """``sensor_msgs/JointState`` for ``sensor_msgs/msg/JointState`` (how ROS 1 users name types)."""
    return msgtype.replace("/msg/", "/")


@dataclass(frozen=True)
class Topic:
    """One topic of a bag, for ``--list``.

    Attributes:
        name: Topic name.
        msgtype: Message type (``sensor_msgs/msg/JointState``).
        count: Messages.
        rate_hz: Mean message rate over the record times [Hz] (NaN with fewer than 2 messages).
        frames: TF topics: ``parent -> child`` of each transform carried, with its count.
    """

    name: str
    msgtype: str
    count: int
    rate_hz: float
    frames: tuple[str, ...] = ()

    def describe(self) -> str:
        """One line: name, type, count, rate and TF frames."""
        rate = f"{self.rate_hz:8.1f} Hz" if math.isfinite(self.rate_hz) else "       - Hz"
        text = f"{self.name:<32} {ros_type(self.msgtype):<36} {self.count:>8} msgs {rate}"
        return text + (f"  frames: {', '.join(self.frames)}" if self.frames else "")


def _frame(name: str) -> str:
    """A TF frame name without ROS 1's leading slash."""
    return name[1:] if name.startswith("/") else name


def list_topics(path: str | Path) -> tuple[Topic, ...]:
    """Topics of a bag with their types, counts, rates (record time) and TF frames.

    Raises:
        DataError: The bag cannot be read.
    """
    with open_bag(path) as reader:
        times: dict[str, list[int]] = {}
        frames: dict[str, dict[str, int]] = {}
        for con, stamp, raw in reader.messages():
            times.setdefault(con.topic, []).append(stamp)
            if con.msgtype == TF_MESSAGE:
                msg = reader.deserialize(raw, con.msgtype)
                seen = frames.setdefault(con.topic, {})
                for tf in msg.transforms:
                    key = f"{_frame(tf.header.frame_id)} -> {_frame(tf.child_frame_id)}"
                    seen[key] = seen.get(key, 0) + 1
        out = []
        for name, info in sorted(reader.topics.items()):
            t = np.array(times.get(name, []), dtype=float) * 1e-9
            rate = (len(t) - 1) / (t.max() - t.min()) if len(t) > 1 and t.max() > t.min() else float("nan")
            tf = tuple(f"{k} ({n})" for k, n in frames.get(name, {}).items())
            out.append(Topic(name, info.msgtype or "(several types)", int(info.msgcount), float(rate), tf))
    return tuple(out)


@dataclass(frozen=True, eq=False)
class JointStream:
    """Joint readings of a ``sensor_msgs/JointState`` topic, by header stamp.

    Attributes:
        topic: Topic name.
        names: Joints kept, in column order.
        time: Header stamps [s], strictly increasing, shape ``(n,)``.
        position: Joint readings [rad or m], shape ``(n, len(names))``.
        dropped: Joints of the topic that were not kept.
        skipped: Messages that did not carry every kept joint (another publisher on the
            topic, a gripper's own message): not used.
        duplicates: Messages whose stamp repeats an earlier one: not used.
        source: The bag.
    """

    topic: str
    names: tuple[str, ...]
    time: np.ndarray
    position: np.ndarray
    dropped: tuple[str, ...] = ()
    skipped: int = 0
    duplicates: int = 0
    source: str | None = None

    def __post_init__(self) -> None:
        freeze_field(self, "time", float)
        freeze_field(self, "position", float)

    @property
    def where(self) -> str:
        """``BAG:TOPIC`` for messages."""
        return f"{self.source}:{self.topic}"


@dataclass(frozen=True, eq=False)
class PoseStream:
    """Measured poses (or points) of a pose, transform, TF or point topic, by header stamp.

    Attributes:
        topic: What was read: the topic, or ``TOPIC:CHILD`` for a TF child frame.
        msgtype: The topic's message type.
        frame: The frame the measurements are in (``header.frame_id``; a TF parent frame).
        child: The measured frame (``child_frame_id``; ``""`` for poses and points).
        time: Header stamps [s], strictly increasing, shape ``(n,)``.
        position: Positions [m], shape ``(n, 3)``.
        quaternion: Orientations ``(qx, qy, qz, qw)``, shape ``(n, 4)``, or None (points).
        duplicates: Messages whose stamp repeats an earlier one: not used.
        invalid: Messages with non-finite numbers or a zero quaternion: not used.
        source: The bag.
    """

    topic: str
    msgtype: str
    frame: str
    child: str
    time: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray | None = None
    duplicates: int = 0
    invalid: int = 0
    source: str | None = None

    def __post_init__(self) -> None:
        for name in ("time", "position", "quaternion"):
            if getattr(self, name) is not None:
                freeze_field(self, name, float)

    @property
    def where(self) -> str:
        """``BAG:TOPIC`` for messages."""
        return f"{self.source}:{self.topic}"


def stream_rate(time: np.ndarray) -> tuple[float, int, float]:
    """Rate [Hz] (median period), gaps longer than ``GAP_PERIODS`` periods, and the longest gap [s]."""
    if len(time) < 2:
        return float("nan"), 0, 0.0
    dt = np.diff(time)
    period = float(np.median(dt))
    gaps = dt > GAP_PERIODS * period
    return 1.0 / period, int(gaps.sum()), float(dt.max())


@dataclass
class _Collected:
    """Per-message values gathered in the pass over the bag."""

    stamps: list[float] = field(default_factory=list)
    values: list[Any] = field(default_factory=list)
    frames: dict[str, int] = field(default_factory=dict)
    zero_stamps: int = 0


def _stamp(header: Any) -> float:
    return float(header.stamp.sec) + 1e-9 * float(header.stamp.nanosec)


def _check_topic(reader: Any, topic: str, allowed: Sequence[str], flag: str, src: str) -> str:
    """The type of ``topic``, or a DataError naming it and the types found."""
    topics = reader.topics
    if topic not in topics:
        fits = [f"{n} ({ros_type(i.msgtype)})" for n, i in sorted(topics.items()) if i.msgtype in allowed]
        have = ", ".join(fits) or "none; the bag has " + (
            ", ".join(f"{n} ({ros_type(i.msgtype or '?')})" for n, i in sorted(topics.items())) or "no topics"
        )
        raise DataError(f"{flag} {topic}: no such topic; topics of the types {flag} reads: {have}", src)
    msgtype = topics[topic].msgtype
    if msgtype not in allowed:
        raise DataError(
            f"{flag} {topic}: the topic is {ros_type(msgtype or 'of several types')}; {flag} reads "
            + ", ".join(ros_type(t) for t in allowed),
            src,
        )
    return str(msgtype)


def _pose_values(msg: Any, msgtype: str, child: str) -> list[tuple[Any, str, tuple[float, ...]]]:
    """``(header, frame, x y z qx qy qz qw)`` of each measurement in one message (quaternion NaN for points)."""
    if msgtype == POINT_STAMPED:
        p = msg.point
        return [(msg.header, msg.header.frame_id, (p.x, p.y, p.z, *(math.nan,) * 4))]
    if msgtype == POSE_STAMPED:
        p, q = msg.pose.position, msg.pose.orientation
        return [(msg.header, msg.header.frame_id, (p.x, p.y, p.z, q.x, q.y, q.z, q.w))]
    transforms = msg.transforms if msgtype == TF_MESSAGE else [msg]
    out: list[tuple[Any, str, tuple[float, ...]]] = []
    for tf in transforms:
        if msgtype == TF_MESSAGE and _frame(tf.child_frame_id) != child:
            continue
        p, q = tf.transform.translation, tf.transform.rotation
        out.append((tf.header, tf.header.frame_id, (p.x, p.y, p.z, q.x, q.y, q.z, q.w)))
    return out


def _tf_children(reader: Any, topic: str) -> list[str]:
    """``child (parent)`` of every transform on a TF topic (for messages)."""
    seen: dict[str, str] = {}
    con = [c for c in reader.connections if c.topic == topic]
    for c, _, raw in reader.messages(connections=con):
        for tf in reader.deserialize(raw, c.msgtype).transforms:
            seen.setdefault(_frame(tf.child_frame_id), _frame(tf.header.frame_id))
    return [f"{k} (parent {v})" for k, v in seen.items()]


def _parse_target(target: str) -> tuple[str, str]:
    """``(topic, child)`` of ``--pose``/``--point``: ROS topic names cannot hold a colon."""
    topic, _, child = target.partition(":")
    return topic, _frame(child)


def read_streams(
    path: str | Path, joints: str, target: str, kind: str = "pose", keep: Sequence[str] | None = None
) -> tuple[JointStream, PoseStream]:
    """The joint readings and the measurements of a bag, in one pass.

    Args:
        path: The bag.
        joints: A ``sensor_msgs/JointState`` topic.
        target: The measurement topic; ``TOPIC:CHILD`` for a child frame of a TF topic.
        kind: ``pose`` (orientations kept) or ``point`` (positions only).
        keep: Joints to keep, in this order (those of the topic; others are dropped); default
            every joint of the topic, in the order first seen.

    Raises:
        DataError: A missing topic or one of the wrong type (with the types found), a TF child
            frame not on the topic, messages without header stamps, a frame that changes, no
            message with every joint, a damaged bag.
    """
    if kind not in ("pose", "point"):
        raise UsageError(f"kind must be 'pose' or 'point', got {kind!r}")
    src = str(path)
    flag = f"--{kind}"
    topic, child = _parse_target(target)
    with open_bag(path) as reader:
        _check_topic(reader, joints, (JOINT_STATE,), "--joints", src)
        ptype = _check_topic(reader, topic, POSE_TYPES if kind == "pose" else POINT_TYPES, flag, src)
        if (ptype == TF_MESSAGE) != bool(child):
            what = "needs TOPIC:CHILD (a child frame)" if ptype == TF_MESSAGE else "takes no :CHILD (not a TF topic)"
            raise DataError(f"{flag} {target}: {ros_type(ptype)} {what}", src)
        js, ps = _Collected(), _Collected()
        cons = [c for c in reader.connections if c.topic in (joints, topic)]
        for con, _, raw in reader.messages(connections=cons):
            msg = reader.deserialize(raw, con.msgtype)
            if con.topic == joints:
                _add(js, msg.header, msg.header.frame_id, (tuple(msg.name), np.asarray(msg.position, dtype=float)))
            if con.topic == topic:
                for header, frame, values in _pose_values(msg, ptype, child):
                    _add(ps, header, frame, values)
        if not ps.stamps and ptype == TF_MESSAGE:
            children = ", ".join(_tf_children(reader, topic)) or "none"
            raise DataError(f"{flag} {target}: no transform to child frame {child!r}; child frames: {children}", src)
    return _joint_stream(js, joints, keep, src), _pose_stream(ps, target, ptype, child, kind, src)


def _add(c: _Collected, header: Any, frame: str, value: Any) -> None:
    stamp = _stamp(header)
    if stamp == 0.0:
        c.zero_stamps += 1
        return
    c.stamps.append(stamp)
    c.values.append(value)
    c.frames[frame] = c.frames.get(frame, 0) + 1


def _order(c: _Collected, where: str, src: str) -> tuple[np.ndarray, np.ndarray, int]:
    """Stamps sorted, the order of the messages, and how many repeat a stamp (dropped)."""
    if c.zero_stamps:
        raise DataError(
            f"{where}: {c.zero_stamps} message(s) have a zero header stamp; pincal times each "
            "measurement by its header stamp (not the record time): stamp them where they are taken",
            src,
        )
    if not c.stamps:
        raise DataError(f"{where}: no messages", src)
    t = np.array(c.stamps)
    order = np.argsort(t, kind="stable")
    t = t[order]
    unique = np.concatenate([[True], np.diff(t) > 0])
    return t[unique], order[unique], int((~unique).sum())


def _joint_stream(c: _Collected, topic: str, keep: Sequence[str] | None, src: str) -> JointStream:
    """The joint readings of the collected JointState messages."""
    t, order, duplicates = _order(c, f"--joints {topic}", src)
    seen = list(dict.fromkeys(n for names, _ in c.values for n in names))
    names = [n for n in keep if n in seen] if keep is not None else seen
    if not names:
        raise DataError(
            f"--joints {topic}: none of the robot's joints ({', '.join(keep or ())}) is on the topic; "
            f"it carries {', '.join(seen) or 'no joint'}",
            src,
        )
    rows, times, skipped = [], [], 0
    for k, i in enumerate(order):
        msg_names, position = c.values[i]
        index = {n: j for j, n in enumerate(msg_names)}
        if all(n in index and index[n] < len(position) for n in names):
            rows.append([position[index[n]] for n in names])
            times.append(t[k])
        else:
            skipped += 1
    if not rows:
        raise DataError(f"--joints {topic}: no message carries every joint of {', '.join(names)}", src)
    q = np.array(rows)
    ok = np.all(np.isfinite(q), axis=1)
    dropped = tuple(n for n in seen if n not in names)
    skipped += int((~ok).sum())
    return JointStream(topic, tuple(names), np.array(times)[ok], q[ok], dropped, skipped, duplicates, src)


def _pose_stream(c: _Collected, target: str, msgtype: str, child: str, kind: str, src: str) -> PoseStream:
    """The measurements of the collected messages (one frame throughout)."""
    t, order, duplicates = _order(c, f"--{kind} {target}", src)
    if len(c.frames) > 1:
        frames = ", ".join(f"{_frame(f) or '(empty)'} ({n})" for f, n in c.frames.items())
        raise DataError(f"--{kind} {target}: the measurements change frame ({frames}); one frame is needed", src)
    v = np.array([c.values[i] for i in order], dtype=float)
    p, q = v[:, :3], v[:, 3:]
    with np.errstate(invalid="ignore"):
        norms = np.linalg.norm(q, axis=1)
    ok = np.all(np.isfinite(p), axis=1)
    if kind == "pose":
        ok &= np.isfinite(norms) & (np.abs(norms - 1.0) < 0.05)
    if not ok.any():
        raise DataError(f"--{kind} {target}: no message holds a valid measurement (finite, unit quaternion)", src)
    quat = q[ok] / norms[ok, None] if kind == "pose" else None
    frame = _frame(next(iter(c.frames)))
    return PoseStream(target, msgtype, frame, child, t[ok], p[ok], quat, duplicates, int((~ok).sum()), src)
