"""What a calibration produced: error statistics and the calibration result."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from pincal.calibration_model import CalibrationModel
from pincal.identifiability import Identifiability
from pincal.parameters import ParameterSet
from pincal.residuals.base import BlockStats
from pincal.residuals.pose import Evaluation
from pincal.solvers import SolverResult
from pincal.uncertainty import Uncertainty
from pincal.workspace import WorkspacePrior


@dataclass(frozen=True)
class ErrorStats:
    """Per-pose errors and their RMS (DESIGN's metrics).

    Attributes:
        translation: ``|p_meas - p_pred|`` per pose [m].
        rotation: ``|log3(R_pred^T R_meas)|`` per pose [rad], or None (position-only).
        position_error: ``p_meas - p_pred`` per pose and axis, shape ``(m, 3)`` [m] (in ``ref``).
        rotation_error: ``log3(R_pred^T R_meas)`` per pose and axis, shape ``(m, 3)`` [rad] (in
            the predicted frame), or None.
    """

    translation: np.ndarray
    rotation: np.ndarray | None
    position_error: np.ndarray | None = None
    rotation_error: np.ndarray | None = None

    def __post_init__(self) -> None:
        for name in ("translation", "rotation", "position_error", "rotation_error"):
            a = getattr(self, name)
            if a is not None:
                a = np.array(a, dtype=float)
                a.setflags(write=False)
                object.__setattr__(self, name, a)

    @property
    def rms_translation(self) -> float:
        """RMS translation error [m]."""
        return float(np.sqrt(np.mean(self.translation**2)))

    @property
    def rms_rotation(self) -> float | None:
        """RMS rotation error [rad], None for position-only data."""
        if self.rotation is None:
            return None
        return float(np.sqrt(np.mean(self.rotation**2)))

    @property
    def poses(self) -> int:
        """Number of poses."""
        return int(self.translation.size)

    @classmethod
    def of(cls, ev: Evaluation) -> ErrorStats:
        """Statistics of an evaluation."""
        rot = None if ev.rotation_error is None else np.linalg.norm(ev.rotation_error, axis=1)
        return cls(np.linalg.norm(ev.position_error, axis=1), rot, ev.position_error, ev.rotation_error)


@dataclass(frozen=True)
class CalibrationResult:
    """Everything a calibration produced.

    Attributes:
        model: The calibration model (robot + parameter set).
        nominal: Starting values (the parameter set's nominal values) [m, rad].
        values: Identified values [m, rad].
        std: Standard deviation per parameter name (identifiable, not at a bound) [m, rad].
        at_bound: Names of free parameters that ended at a bound.
        identifiability: The analysis before solving.
        uncertainty: Covariance of the identifiable parameters not at a bound.
        solver: Solver outcome.
        identification: Errors ``(before, after)`` on the identification poses.
        verification: Errors ``(before, after)`` on the verification poses, or None.
        warnings: Notes emitted on the way (also logged on the ``pincal`` logger).
        released: Fixed members of dependent groups released again because a partner hit a
            bound (solved by minimum-norm steps; no individual std).
        workspace_prior: The workspace prior applied, or None.
        blocks: With a list of measurement blocks (several kinds), each block's RMS in its own
            unit (m or px) before and after; empty for a single pose set.
    """

    model: CalibrationModel
    nominal: np.ndarray
    values: np.ndarray
    std: dict[str, float]
    at_bound: tuple[str, ...]
    identifiability: Identifiability
    uncertainty: Uncertainty
    solver: SolverResult
    identification: tuple[ErrorStats, ErrorStats]
    verification: tuple[ErrorStats, ErrorStats] | None
    warnings: tuple[str, ...] = field(default=())
    released: tuple[str, ...] = field(default=())
    workspace_prior: WorkspacePrior | None = None
    blocks: tuple[BlockStats, ...] = ()

    def __post_init__(self) -> None:
        for name in ("nominal", "values"):
            a = np.array(getattr(self, name), dtype=float)
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @property
    def parameters(self) -> ParameterSet:
        """The parameter set (nominal values = starting point)."""
        return self.model.parameters

    def value(self, name: str) -> float:
        """Identified value of ``name`` [m or rad]."""
        return float(self.values[self.parameters.index(name)])

    def calibrated_model(self) -> pin.Model:
        """Twin model with the identified placements."""
        return self.model.apply(self.values)

    def base_pose(self) -> pin.SE3:
        """Identified ``T_base_ref``."""
        return self.model.base_pose(self.values)
