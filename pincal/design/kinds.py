"""Measurement kinds as the design sees them: their Jacobian rows at any configurations.

A kind gives a residual block (:mod:`pincal.kinds`) at configurations ``q`` without
measurements: its kinematic Jacobian (``kinematic=True``) does not depend on measured values.
A new kind is one more entry of :data:`KINDS`; the design code does not change.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pincal.estimation.problem import ResidualBlock
from pincal.exceptions import DataError, UsageError
from pincal.kinds.pose import PoseBlock
from pincal.kinds.pose_set import PoseSet
from pincal.model.calibration_model import CalibrationModel


def _pose_set(model: CalibrationModel, q: np.ndarray, position_only: bool) -> PoseSet:
    n = q.shape[0]
    quat = None if position_only else np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    return PoseSet(model.robot.joint_names, tuple(f"d{i}" for i in range(n)), q, np.zeros((n, 3)), quat)


@dataclass(frozen=True)
class MeasurementKind:
    """What a measurement kind gives the design: its rows at any configurations.

    Attributes:
        name: ``pose``, ``point``, ...
        position_only: The preset's tool is a point (3 parameters), not a frame (6).
        block: ``(model, q) -> ResidualBlock`` whose kinematic Jacobian (``kinematic=True``,
            independent of measured values) has the same number of rows for every
            configuration, grouped by configuration in the order of ``q``.
    """

    name: str
    position_only: bool
    block: Callable[[CalibrationModel, np.ndarray], ResidualBlock]


#: The kinds the design knows. A new kind is one more entry; nothing else changes.
KINDS: dict[str, MeasurementKind] = {
    "pose": MeasurementKind("pose", False, lambda m, q: PoseBlock(m, _pose_set(m, q, False), "design")),
    "point": MeasurementKind("point", True, lambda m, q: PoseBlock(m, _pose_set(m, q, True), "design")),
}


def measurement_kind(name: str) -> MeasurementKind:
    """The kind ``name``.

    Raises:
        UsageError: Unknown kind (the message lists the known ones).
    """
    if name not in KINDS:
        raise UsageError(f"unknown measurement kind {name!r}: expected one of {', '.join(KINDS)}")
    return KINDS[name]


def kind_jacobian(model: CalibrationModel, kind: MeasurementKind, q: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """Kinematic Jacobian of ``kind`` at ``q`` over ``columns``, per configuration: ``(n, r, len(columns))``."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    rows = kind.block(model, q).evaluate(model.parameters.nominal, columns, jacobian=True, kinematic=True)
    J = rows.jacobian
    assert J is not None
    if J.shape[0] % q.shape[0]:
        raise DataError(
            f"kind {kind.name}: {J.shape[0]} rows for {q.shape[0]} configurations is not a whole number each"
        )
    return J.reshape(q.shape[0], -1, columns.size)
