"""Whether the identification data can answer: joints that never move, directions barely excited.

Checked before the solve (:func:`check_excitation`), on the identifiable parameters at the start:

* a joint whose value never changes in the data (range under :data:`STILL_RANGE`) is named:
  what depends on it being moved cannot be identified;
* the *excitation ratio* of each direction of the parameters (the workspace prior's,
  :func:`pincal.calibration.workspace_prior.excitation_ratios`): how many times less the data's
  configurations excite it than an average configuration in the joint limits. Well-spread data
  give ratios of 2-30 (UR5, Panda, the linkage: 60 poses); TIAGo's mocap day gives 602 with full
  placements; 30 UR5 poses in a small region 9,469 and more; 60 UR5 poses within 0.005 rad of one
  configuration 2.6e6, contacts on three planes with a
  full placement model 1.8e9 (the scale is not observable). Above :data:`UNDETERMINED_RATIO` the
  data cannot determine the result in practice: the calibration says so (a note, a concern that
  ``--check`` turns into status 3) and, unless disabled, a *nominal-tolerance prior* (lengths
  known to ``tolerance[0]``, angles to ``tolerance[1]``) keeps those directions near the nominal
  values instead of letting them run away.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pincal.calibration.workspace_prior import excitation_ratios
from pincal.estimation.priors import DEFAULT_TOLERANCE
from pincal.kinds.base import MeasurementBlock
from pincal.model.calibration_model import CalibrationModel

#: A joint whose values span less than this in the data "never moves" [rad or m].
STILL_RANGE = 1e-3

#: Excitation ratio above which the data cannot determine the result in practice (TIAGo's mocap
#: day with placements: 602, and plain least squares helps; 30 UR5 poses in a small region:
#: 9,469 and more, and plain least squares extrapolates worse than the nominal model).
UNDETERMINED_RATIO = 2e3
#: Workspace configurations the check compares the data with (seeded draws in the joint limits):
#: 250 configurations give 1,500 or more rows for at most tens of parameters, which sets the
#: ratios to a few per cent, against a threshold that orders of magnitude separate.
CHECK_SAMPLES = 250


@dataclass(frozen=True)
class Excitation:
    """What the identification data excite.

    Attributes:
        still: Joints that never move in the data, with their range [rad or m].
        ratio: Excitation ratio of the weakest identifiable direction (1 = as an average
            configuration of the joint limits; NaN when there is none).
        weakest: The parameters that make up most of that direction.
        undetermined: Whether ``ratio`` exceeds :data:`UNDETERMINED_RATIO`.
        tolerance: The nominal-tolerance prior applied ``(length [m], angle [rad])``, or None.
        workspace_prior: Whether the workspace prior (asked for) shrinks those directions instead.
    """

    still: tuple[tuple[str, float], ...]
    ratio: float
    weakest: tuple[str, ...]
    undetermined: bool
    tolerance: tuple[float, float] | None = None
    workspace_prior: bool = False

    def notes(self) -> list[str]:
        """The notes for people (empty when the data excite everything)."""
        out = []
        for joint, span in self.still:
            out.append(
                f"joint {joint} never moves in the identification data (its values span {span:.2g}): "
                "what depends on it moving cannot be identified; measure with it at several values"
            )
        if self.undetermined:
            text = (
                f"the identification data cannot determine the result: they excite the weakest direction "
                f"(mostly {', '.join(self.weakest)}) {self.ratio:.3g} times less than an average configuration "
                "in the joint limits (well-spread data: 2-30); measure configurations spread over the workspace "
                "(pincal design chooses them)"
            )
            if self.workspace_prior:
                text += "; the workspace prior shrinks those directions"
            elif self.tolerance is not None:
                text += (
                    f"; a nominal-tolerance prior ({self.tolerance[0] * 1e3:g} mm, {self.tolerance[1] * 1e3:g} mrad) "
                    "keeps those directions near the nominal values"
                )
            out.append(text)
        return out

    def to_dict(self) -> dict:
        """JSON-ready (the result JSON's ``excitation``)."""
        return {
            "still_joints": {j: s for j, s in self.still},
            "weakest_ratio": None if not np.isfinite(self.ratio) else self.ratio,
            "weakest_direction": list(self.weakest),
            "undetermined": self.undetermined,
            "tolerance_prior": None if self.tolerance is None else list(self.tolerance),
            "workspace_prior": self.workspace_prior,
        }

    @classmethod
    def from_dict(cls, data: dict) -> Excitation:
        """Inverse of :meth:`to_dict`."""
        ratio = data.get("weakest_ratio")
        tol = data.get("tolerance_prior")
        return cls(
            tuple((str(j), float(s)) for j, s in dict(data.get("still_joints") or {}).items()),
            float("nan") if ratio is None else float(ratio),
            tuple(data.get("weakest_direction") or ()),
            bool(data.get("undetermined", False)),
            None if tol is None else (float(tol[0]), float(tol[1])),
            bool(data.get("workspace_prior", False)),
        )


def still_joints(model: CalibrationModel, blocks: Sequence[MeasurementBlock]) -> tuple[tuple[str, float], ...]:
    """Joints whose values span less than :data:`STILL_RANGE` over every block's configurations."""
    qs = [np.asarray(b.data.q) for b in blocks if getattr(b, "data", None) is not None and hasattr(b.data, "q")]
    if not qs:
        return ()
    q = np.vstack(qs)
    span = q.max(axis=0) - q.min(axis=0)
    return tuple((j, float(s)) for j, s in zip(model.robot.joint_names, span, strict=True) if s < STILL_RANGE)


def check_excitation(
    model: CalibrationModel,
    blocks: Sequence[MeasurementBlock],
    theta: np.ndarray,
    cols: np.ndarray,
    tolerance: tuple[float, float] | None = DEFAULT_TOLERANCE,
    workspace_prior: bool = False,
) -> Excitation:
    """What the data excite (module docstring), on the identifiable columns ``cols`` at ``theta``.

    ``workspace_prior``: the calibration shrinks weak directions by the workspace prior (then
    no tolerance prior is proposed).
    """
    still = still_joints(model, blocks)
    ratios, V, names = (
        excitation_ratios(model, theta, cols, blocks, samples=CHECK_SAMPLES) if cols.size else (np.zeros(0), None, ())
    )
    if not ratios.size:
        return Excitation(still, float("nan"), (), False)
    v = np.abs(V[:, 0]) if V is not None else np.zeros(0)
    share = v**2 / max(float(v @ v), 1e-300)
    top = [names[k] for k in np.argsort(-share)[:3] if share[k] > 0.1] or [names[int(np.argmax(share))]]
    undetermined = bool(ratios[0] > UNDETERMINED_RATIO)
    proposed = tolerance if undetermined and not workspace_prior else None
    return Excitation(still, float(ratios[0]), tuple(top), undetermined, proposed, undetermined and workspace_prior)
