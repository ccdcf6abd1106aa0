"""Results back to the robot: corrected configurations as a URScript program or a joint trajectory.

``pincal compensate`` writes its configurations (DESIGN, "Compensation") as CSV, or as:

* **URScript** (``.script``, ``.urscript``): a program of ``movej`` commands for a Universal
  Robots controller, one per configuration, in order, with the acceleration and speed as
  variables at the top (defaults :data:`UR_ACCELERATION`, :data:`UR_SPEED`: the URScript
  manual's). ``movej`` takes the six joints in the order base, shoulder, elbow, wrist 1, 2, 3:
  a UR URDF's joints (``shoulder_pan_joint`` ... ``wrist_3_joint``, with any prefix) are put in
  that order; other six-joint robots keep the model's order, said in a comment.
* **Joint trajectory** (``.yaml``, ``.yml``): a ``trajectory_msgs/msg/JointTrajectory`` as
  YAML (ROS 2 field names, as ``ros2 topic echo`` prints it and ``ros2 topic pub`` reads it):
  one point per configuration with zero velocities (the robot stops at each, as ``movej``
  does), ``time_from_start`` spaced so that no joint moves faster than ``speed``
  (:data:`TRAJECTORY_SPEED`) and no segment is shorter than :data:`MIN_SEGMENT_S`; the first
  point at :data:`START_S` (the controller moves there from wherever the robot is).

Targets that were not reached (status other than ``ok``) are never sent as if they were: in
URScript they are commented out, in the trajectory left out; both name them in their header.
Units: rad (m for prismatic joints), s.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pincal.compensation.compensate import Compensation, compensation_csv
from pincal.exceptions import DataError, UsageError
from pincal.model.configurations import ConfigurationSet

#: Output formats of ``pincal compensate --format``.
FORMATS = ("csv", "urscript", "trajectory")
#: The format of an output by its extension (other extensions: CSV).
EXTENSIONS = {
    ".csv": "csv",
    ".script": "urscript",
    ".urscript": "urscript",
    ".yaml": "trajectory",
    ".yml": "trajectory",
}
#: ``movej``'s default joint acceleration [rad/s^2] and speed [rad/s] (URScript manual).
UR_ACCELERATION, UR_SPEED = 1.4, 1.05
#: The joints of a UR arm in ``movej``'s order (matched as name suffixes).
UR_JOINTS = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
#: Fastest joint speed of a trajectory segment [rad/s], shortest segment and first point [s].
TRAJECTORY_SPEED, MIN_SEGMENT_S, START_S = 0.5, 1.0, 5.0


def output_format(path: str | Path, fmt: str | None = None) -> str:
    """The format of an output: ``fmt`` if given, else by the extension (CSV when unknown).

    Raises:
        UsageError: An unknown ``fmt``.
    """
    if fmt is not None:
        if fmt not in FORMATS:
            raise UsageError(f"unknown format {fmt!r}; expected one of {', '.join(FORMATS)}")
        return fmt
    name = Path(str(path)).name
    suffix = Path(name).suffix or (name if name.startswith(".") else "")  # (".script": the name is the extension)
    return EXTENSIONS.get(suffix.lower(), "csv")


#: Characters that end a line (or are invisible controls) in URScript's and YAML's comments.
_UNSAFE = re.compile("[\x00-\x08\x0a-\x1f\x7f\x85\u2028\u2029]")


def _text(text: str) -> str:
    r"""``text`` for a comment: line breaks and control characters as escapes (``\n``), so it stays one line.

    A configuration's label or a file name comes from the user's files: written bare, a label
    ``"c1\n  movej(...)"`` would put a command into the program.
    """
    return _UNSAFE.sub(lambda m: m.group().encode("unicode_escape").decode("ascii"), str(text))


def urscript_refusal(joint_names: Sequence[str]) -> str | None:
    """Why a URScript program cannot move these joints (not 6), or None."""
    if len(joint_names) == 6:
        return None
    return (
        f"URScript's movej takes the 6 joints of a UR arm; these configurations have {len(joint_names)} "
        f"({', '.join(joint_names)}): write CSV (.csv) or a joint trajectory (.yaml) instead"
    )


def _status(configs: ConfigurationSet, status: Sequence[str] | None) -> tuple[str, ...]:
    if status is None:
        return ("ok",) * len(configs)
    if len(status) != len(configs):
        raise DataError(f"{len(status)} statuses for {len(configs)} configurations")
    return tuple(status)


def ur_order(joint_names: Sequence[str]) -> list[int] | None:
    """Indices putting ``joint_names`` in ``movej``'s order, or None if they are not a UR arm's."""
    order = []
    for ur in UR_JOINTS:
        hits = [i for i, n in enumerate(joint_names) if n == ur or n.endswith("_" + ur) or n.endswith("/" + ur)]
        if len(hits) != 1:
            return None
        order.append(hits[0])
    return order if len(set(order)) == len(order) else None


def _number(v: float) -> str:
    # fixed notation: 1e-05 is not a URScript number literal
    return f"{v:.8f}"


def urscript(
    configs: ConfigurationSet,
    status: Sequence[str] | None = None,
    *,
    name: str = "pincal_program",
    acceleration: float = UR_ACCELERATION,
    speed: float = UR_SPEED,
    comment: str = "",
) -> str:
    """A URScript program moving through ``configs`` with ``movej`` (see the module docstring).

    Args:
        configs: Six-joint configurations [rad], in the order to visit them.
        status: Each configuration's compensation status (``ok`` ones are sent); default all ok.
        name: Name of the program's function (letters, digits, underscores).
        acceleration: Joint acceleration [rad/s^2], > 0.
        speed: Joint speed [rad/s], > 0.
        comment: A line about where the program comes from.

    Raises:
        DataError: Not six joints, or a status per configuration missing.
        UsageError: A bad name, acceleration or speed.
    """
    refused = urscript_refusal(configs.joint_names)
    if refused:
        raise DataError(refused)
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name):
        raise UsageError(f"URScript program name {name!r}: letters, digits and underscores only")
    for what, v in (("acceleration", acceleration), ("speed", speed)):
        if not (math.isfinite(v) and v > 0):
            raise UsageError(f"URScript {what} must be a number > 0, got {v!r}")
    status = _status(configs, status)
    if "ok" not in status:
        raise DataError(f"no configuration was reached ({len(configs)} given): nothing to put in a program")
    order = ur_order(configs.joint_names)
    names = [configs.joint_names[i] for i in order] if order else list(configs.joint_names)
    skipped = [f"{_text(lab)} ({s})" for lab, s in zip(configs.labels, status, strict=True) if s != "ok"]
    lines = [f"# {_text(comment)}"] if comment else []
    lines.append(f"# {len(configs)} configurations, joints {_text(', '.join(names))} [rad]")
    if order is None:
        lines.append(
            "# not a UR arm's joint names: in the model's order; movej expects base, shoulder, elbow, wrist 1-3"
        )
    if skipped:
        lines.append(f"# not reached, commented out: {', '.join(skipped)}")
    lines += [
        f"def {name}():",
        f"  pincal_a = {_number(acceleration)}  # [rad/s^2]",
        f"  pincal_v = {_number(speed)}  # [rad/s]",
    ]
    for label, s, q in zip(configs.labels, status, configs.q, strict=True):
        values = [q[i] for i in order] if order else list(q)
        move = f"movej([{', '.join(_number(v) for v in values)}], a=pincal_a, v=pincal_v)"
        lines.append(f"  {move}  # {_text(label)}" if s == "ok" else f"  # {_text(label)} {s}: {move}")
    lines += ["end", f"{name}()"]
    return "\n".join(lines) + "\n"


def _yaml_list(values: Sequence[float] | np.ndarray) -> str:
    return "[" + ", ".join(repr(float(v)) for v in values) + "]"


def _yaml_string(text: str) -> str:
    return "'" + text.replace("'", "''") + "'"


def _duration(t: float) -> list[str]:
    sec = int(math.floor(t))
    nanosec = min(int(round((t - sec) * 1e9)), 999_999_999)
    return ["  time_from_start:", f"    sec: {sec}", f"    nanosec: {nanosec}"]


def joint_trajectory_yaml(
    configs: ConfigurationSet,
    status: Sequence[str] | None = None,
    *,
    speed: float = TRAJECTORY_SPEED,
    min_segment: float = MIN_SEGMENT_S,
    start: float = START_S,
    comment: str = "",
) -> str:
    """A ``trajectory_msgs/msg/JointTrajectory`` through ``configs`` as YAML (see the module docstring).

    Args:
        configs: Configurations [rad or m], in the order to visit them.
        status: Each configuration's compensation status (``ok`` ones are kept); default all ok.
        speed: Fastest joint speed of a segment [rad/s or m/s], > 0.
        min_segment: Shortest segment [s], > 0.
        start: Time of the first point [s], > 0.
        comment: A line about where the trajectory comes from.

    Raises:
        DataError: No configuration reached, a status per configuration missing.
        UsageError: A speed or time that is not > 0.
    """
    for what, v in (("speed", speed), ("min_segment", min_segment), ("start", start)):
        if not (math.isfinite(v) and v > 0):
            raise UsageError(f"trajectory {what} must be a number > 0, got {v!r}")
    status = _status(configs, status)
    keep = [i for i, s in enumerate(status) if s == "ok"]
    if not keep:
        raise DataError(f"no configuration was reached ({len(configs)} given): nothing to put in a trajectory")
    q = np.asarray(configs.q)[keep]
    steps = np.abs(np.diff(q, axis=0)).max(axis=1) / speed if len(q) > 1 else np.zeros(0)
    times = start + np.concatenate([[0.0], np.cumsum(np.maximum(min_segment, steps))])
    skipped = [f"{_text(configs.labels[i])} ({s})" for i, s in enumerate(status) if s != "ok"]
    lines = ["# trajectory_msgs/msg/JointTrajectory (ROS 2 fields; rad or m, s)"]
    lines += [f"# {_text(comment)}"] if comment else []
    lines.append("# points: " + ", ".join(_text(configs.labels[i]) for i in keep))
    if skipped:
        lines.append(f"# not reached, left out: {', '.join(skipped)}")
    lines += ["header:", "  stamp:", "    sec: 0", "    nanosec: 0", "  frame_id: ''", "joint_names:"]
    lines += [f"- {_yaml_string(n)}" for n in configs.joint_names]
    lines.append("points:")
    zeros = _yaml_list(np.zeros(q.shape[1]))
    for row, t in zip(q, times, strict=True):
        lines += [f"- positions: {_yaml_list(row)}", f"  velocities: {zeros}", "  accelerations: []", "  effort: []"]
        lines += _duration(float(t))
    return "\n".join(lines) + "\n"


def program_text(comp: Compensation, fmt: str, comment: str = "") -> str:
    """``pincal compensate``'s output in format ``fmt`` (:data:`FORMATS`): CSV, URScript or trajectory."""
    if fmt == "csv":
        return compensation_csv(comp)
    configs = comp.configurations
    if fmt == "urscript":
        return urscript(configs, comp.status, comment=comment)
    if fmt == "trajectory":
        return joint_trajectory_yaml(configs, comp.status, comment=comment)
    raise UsageError(f"unknown format {fmt!r}; expected one of {', '.join(FORMATS)}")
