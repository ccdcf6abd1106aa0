"""Commands that make up for the joints' sag under gravity (a calibration with joint compliances).

A calibrated compliance ``c_j`` (1 / the joint's stiffness, :mod:`pincal.model.calibration_model`)
says that joint ``j`` sits at ``q_j - c_j tau_j(q)`` when it is commanded (read) at ``q``, with
``tau`` the gravity torque its drive holds there. Compensation first finds the joint positions
``s`` that reach the target with the calibrated geometry (the inverse kinematics), then the
command ``q`` whose sag lands on them: the fixed point of

    q = s + C tau(q),

which converges at once in practice: ``C dtau/dq`` is of the order of 1e-3 (a stiffness of
1e3-1e4 N m/rad against gravity torques that change by tens of N m per radian). Even at the
bound (1e-2 rad/Nm on a UR5 the step shrinks by about 0.6) it settles within :data:`MAX_STEPS`;
a configuration where it does not is reported, not returned as a command.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pincal.model.calibration_model import CalibrationModel
from pincal.model.robot import Robot

#: Largest change of a command in the last fixed-point step [rad or m], and the steps allowed.
TOLERANCE, MAX_STEPS = 1e-11, 500


@dataclass(frozen=True)
class Compliances:
    """The non-zero joint compliances of a calibration.

    Attributes:
        names: Their parameters' names.
        joints: Each one's column in the robot's configuration.
        velocity: Each one's row of the twin's gravity torques.
        gains: The compliances [rad/Nm or m/N].
    """

    names: tuple[str, ...]
    joints: np.ndarray
    velocity: np.ndarray
    gains: np.ndarray

    def __len__(self) -> int:
        return len(self.names)


def compliances_of(model: CalibrationModel, values: np.ndarray) -> Compliances:
    """The compliances of ``values`` that are not 0."""
    robot = model.robot
    names, joints, velocity, gains = [], [], [], []
    for i, p in enumerate(model.parameters):
        if p.kind.value != "compliance" or values[i] == 0.0:
            continue
        joint = p.target.name
        names.append(p.name)
        joints.append(robot.joint_names.index(joint))
        velocity.append(robot.twin.joints[robot.twin_joint_id(joint)].idx_v)
        gains.append(float(values[i]))
    return Compliances(tuple(names), np.array(joints, dtype=int), np.array(velocity, dtype=int), np.array(gains))


def geometry_only(model: CalibrationModel, values: np.ndarray) -> np.ndarray:
    """``values`` with every compliance at 0: the calibrated geometry alone."""
    out = np.array(values, dtype=float)
    out[[i for i, p in enumerate(model.parameters) if p.kind.value == "compliance"]] = 0.0
    return out


def loads(robot: Robot, comp: Compliances, q_twin: np.ndarray) -> np.ndarray:
    """``c_j tau_j`` of each compliant joint at each twin configuration, shape ``(n, len(comp))`` [rad or m]."""
    return comp.gains * robot.gravity_torques(q_twin)[:, comp.velocity]


def sag(model: CalibrationModel, comp: Compliances, q: np.ndarray) -> np.ndarray:
    """``C tau(q)`` of each configuration of ``q`` ``(n, nq)``, in the robot's columns [rad or m]."""
    robot = model.robot
    out = np.zeros_like(q)
    out[:, comp.joints] = loads(robot, comp, np.array([robot.expand(x) for x in q]).reshape(len(q), -1))
    return out


def commands(model: CalibrationModel, comp: Compliances, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The commands ``q`` whose sag lands on ``positions`` (module docstring), shape ``(n, nq)``.

    Returns:
        The commands and, per configuration, whether the fixed point settled (:data:`TOLERANCE`
        within :data:`MAX_STEPS`); only the unsettled ones keep iterating.
    """
    s = np.atleast_2d(np.asarray(positions, dtype=float))
    q = s.copy()
    busy = np.ones(len(q), dtype=bool)
    for _ in range(MAX_STEPS):
        if not busy.any():
            break
        new = s[busy] + sag(model, comp, q[busy])
        settled = np.abs(new - q[busy]).max(axis=1) <= TOLERANCE
        q[busy] = new
        busy[np.flatnonzero(busy)[settled]] = False
    return q, ~busy
