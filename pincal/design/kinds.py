"""Measurement kinds as the design sees them: their Jacobian rows at any configurations.

A kind's :meth:`~pincal.kinds.base.MeasurementKind.design_block` gives its rows at configurations
without measurements: their kinematic Jacobian (``kinematic=True``) does not depend on measured
values. Kinds whose rows need their objects (planes, cameras) say so when asked.
"""

from __future__ import annotations

import numpy as np

from pincal.exceptions import DataError
from pincal.kinds import registry
from pincal.kinds.base import MeasurementKind
from pincal.model.calibration_model import CalibrationModel


def measurement_kind(name: str) -> MeasurementKind:
    """The kind ``name`` (:func:`pincal.kinds.registry.kind`).

    Raises:
        UsageError: Unknown kind (the message lists the known ones).
    """
    return registry.kind(name)


def position_only(kind: MeasurementKind) -> bool:
    """Whether the preset for ``kind`` has a tool point (3 parameters) rather than a frame (6)."""
    return kind.tool < 6


def kind_jacobian(model: CalibrationModel, kind: MeasurementKind, q: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """Kinematic Jacobian of ``kind`` at ``q`` over ``columns``, per configuration: ``(n, r, len(columns))``."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    rows = kind.design_block(model, q).evaluate(model.parameters.nominal, columns, jacobian=True, kinematic=True)
    J = rows.jacobian
    assert isinstance(J, np.ndarray)
    if J.shape[0] % q.shape[0]:
        raise DataError(
            f"kind {kind.name}: {J.shape[0]} rows for {q.shape[0]} configurations is not a whole number each"
        )
    return J.reshape(q.shape[0], -1, columns.size)
