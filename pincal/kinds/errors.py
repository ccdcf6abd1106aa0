"""Errors of measurements and their RMS: DESIGN's metrics, the yardstick of every calibration.

Per pose: translation error ``|p_meas - p_pred|`` [m] and rotation error ``|log3(R_pred^T R_meas)|``
[rad]; RMS = ``sqrt(mean(error^2))`` over poses. Another kind's observation contributes its error
in metres (:meth:`pincal.kinds.base.KindBlock.metric_errors`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pincal.io.display import html_repr, short_repr


@dataclass(frozen=True)
class Evaluation:
    """Residuals (and optionally the Jacobian) of a pose set at one parameter vector.

    Attributes:
        residual: Stacked residuals, shape ``(m * k,)`` with ``k`` = 6 (poses) or 3 (points) [m].
        jacobian: ``d residual / d theta[columns]``, shape ``(m * k, n_columns)``, or None.
        position_error: Per-pose ``p_meas - p_pred``, shape ``(m, 3)`` [m].
        rotation_error: Per-pose ``log3(R_pred^T R_meas)``, shape ``(m, 3)`` [rad], or None.
    """

    residual: np.ndarray
    jacobian: np.ndarray | None
    position_error: np.ndarray
    rotation_error: np.ndarray | None


def _row_norms(a: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(a, axis=1)`` of real data (its arithmetic, without its checks)."""
    return np.sqrt(np.add.reduce(a * a, axis=1))


@dataclass(frozen=True)
class ErrorStats:
    """Per-pose errors and their RMS (DESIGN's metrics).

    Attributes:
        translation: ``|p_meas - p_pred|`` per pose [m] (another kind's observation: its error in metres).
        rotation: ``|log3(R_pred^T R_meas)|`` per pose [rad], or None (position-only).
        position_error: ``p_meas - p_pred`` per pose and axis, shape ``(m, 3)`` [m] (in ``ref``).
        rotation_error: ``log3(R_pred^T R_meas)`` per pose and axis, shape ``(m, 3)`` [rad] (in
            the predicted frame), or None.
        what: What each error is, for people (``poses``, ``points``, ``observations``).
    """

    __repr__ = short_repr
    _repr_html_ = html_repr

    translation: np.ndarray
    rotation: np.ndarray | None
    position_error: np.ndarray | None = None
    rotation_error: np.ndarray | None = None
    what: str = "poses"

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

    def percentile(self, q: float, rotation: bool = False) -> float | None:
        """``q``-th percentile of the translation (or rotation) errors [m or rad]."""
        errors = self.rotation if rotation else self.translation
        return None if errors is None else float(np.percentile(errors, q))

    def maximum(self, rotation: bool = False) -> float | None:
        """Largest translation (or rotation) error [m or rad]."""
        errors = self.rotation if rotation else self.translation
        return None if errors is None else float(np.max(errors))

    def axis_rms(self) -> dict[str, float]:
        """RMS of each component: ``x y z`` [m] (in ``ref``) and ``rx ry rz`` [rad] (in the predicted frame)."""
        out: dict[str, float] = {}
        for names, a in (("xyz", self.position_error), (("rx", "ry", "rz"), self.rotation_error)):
            if a is not None:
                out.update({n: float(v) for n, v in zip(names, np.sqrt(np.mean(a**2, axis=0)), strict=True)})
        return out

    def to_dict(self) -> dict:
        """RMS, 95th percentile and maximum of the norms and the RMS per axis [m, rad]."""
        return {
            "rms_translation_m": self.rms_translation,
            "p95_translation_m": self.percentile(95),
            "max_translation_m": self.maximum(),
            "rms_rotation_rad": self.rms_rotation,
            "p95_rotation_rad": self.percentile(95, rotation=True),
            "max_rotation_rad": self.maximum(rotation=True),
            "rms_per_axis": self.axis_rms(),
        }

    def per_pose(self) -> dict:
        """Per-pose residuals: per axis ``position_m`` ``(m, 3)`` and ``rotation_rad`` ``(m, 3)`` (or None).

        With ``translation_m`` (the norms: an observation of another kind has no axes) and ``what``.
        """
        pos = self.position_error
        rot = self.rotation_error
        return {
            "position_m": None if pos is None else pos.tolist(),
            "rotation_rad": None if rot is None else rot.tolist(),
            "translation_m": None if pos is not None else self.translation.tolist(),
            "what": self.what,
        }

    def per_pose_arrays(self) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
        """The arrays of :meth:`per_pose`: ``position_m``, ``rotation_rad``, ``translation_m`` (None where absent)."""
        pos = self.position_error
        return pos, self.rotation_error, self.translation if pos is None else None

    @classmethod
    def from_per_pose(cls, data: dict) -> ErrorStats:
        """The statistics :meth:`per_pose` describes (the result JSON's ``per_pose`` entries: lists or arrays)."""
        pos, rot = data.get("position_m"), data.get("rotation_rad")
        what = str(data.get("what", "poses"))
        if pos is None:
            return cls(np.asarray(data["translation_m"], dtype=float), None, what=what)
        p = np.asarray(pos, dtype=float).reshape(-1, 3)
        r = None if rot is None else np.asarray(rot, dtype=float).reshape(-1, 3)
        return cls(_row_norms(p), None if r is None else _row_norms(r), p, r, what)

    @classmethod
    def joined(cls, parts: Sequence[ErrorStats]) -> ErrorStats:
        """The errors of ``parts`` (of one kind: poses, or points) one after the other."""

        def cat(name: str) -> np.ndarray | None:
            arrays = [getattr(p, name) for p in parts]
            return None if any(a is None for a in arrays) else np.concatenate(arrays)

        t = cat("translation")
        assert t is not None
        return cls(t, cat("rotation"), cat("position_error"), cat("rotation_error"), parts[0].what)

    @classmethod
    def of(cls, ev: Evaluation) -> ErrorStats:
        """Statistics of an evaluation."""
        rot = None if ev.rotation_error is None else _row_norms(ev.rotation_error)
        what = "points" if ev.rotation_error is None else "poses"
        return cls(_row_norms(ev.position_error), rot, ev.position_error, ev.rotation_error, what)
