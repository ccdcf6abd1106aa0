"""ISO 9283 pose accuracy (AP) and pose repeatability (RP), where the data repeat a pose.

ISO 9283:1998, section 7.2: a robot is sent ``n`` times (30 in the standard) to the same
commanded pose; with the attained positions ``x_j`` and their barycentre ``x_bar``,

* pose accuracy ``AP_p = |x_bar - x_c|``, the distance from the commanded position ``x_c`` to the
  barycentre of the attained ones;
* pose repeatability ``RP_l = l_bar + 3 S_l``, with ``l_j = |x_j - x_bar|``, ``l_bar`` their mean
  and ``S_l`` their standard deviation (``n - 1``).

Here the *commanded* position is the model's prediction at the joint readings (the nominal model
before calibration, the calibrated one after) and the *attained* one the measurement: AP says how
far the model puts the tool from where the robot really goes, RP how well the robot (and the
tracker) repeat, which no calibration changes. Poses count as the same commanded pose when every
joint reading agrees within ``tolerance`` (default 1 mrad or 1 mm). AP's orientation part is
reported as the angle of the mean rotation error (ISO gives three Euler angles; one angle is what
people compare).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pincal.kinds.errors import ErrorStats

#: Joint readings closer than this [rad or m] are the same commanded pose.
TOLERANCE = 1e-3


@dataclass(frozen=True)
class RepeatedPose:
    """AP and RP of one pose the data visit several times.

    Attributes:
        rows: The rows of the set that visit it.
        ap_before: Pose accuracy of the nominal model [m].
        ap_after: Pose accuracy of the calibrated model [m].
        rp: Pose repeatability [m] (the same before and after).
        ap_rotation_before: Angle of the mean rotation error, nominal model [rad], or None.
        ap_rotation_after: The same, calibrated model [rad], or None.
    """

    rows: tuple[int, ...]
    ap_before: float
    ap_after: float
    rp: float
    ap_rotation_before: float | None
    ap_rotation_after: float | None


def repeated_groups(q: np.ndarray, tolerance: float = TOLERANCE) -> list[np.ndarray]:
    """Rows of ``q`` that repeat one configuration (every joint within ``tolerance``), groups of 2 or more.

    Readings are snapped to a grid of ``tolerance``; a group is the rows that share a cell (linear
    time for any number of poses; two readings straddling a cell edge count apart).
    """
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or len(q) < 2:
        return []
    keys = np.round(q / tolerance).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    return [np.flatnonzero(inverse == g) for g in np.flatnonzero(counts >= 2)]


def _repeatability(points: np.ndarray) -> float:
    bary = points.mean(axis=0)
    dist = np.linalg.norm(points - bary, axis=1)
    return float(dist.mean() + 3.0 * dist.std(ddof=1)) if len(points) > 1 else 0.0


def _angle(rotation_error: np.ndarray | None, rows: np.ndarray) -> float | None:
    return None if rotation_error is None else float(np.linalg.norm(rotation_error[rows].mean(axis=0)))


def pose_accuracy(
    q: np.ndarray, measured: np.ndarray, pair: tuple[ErrorStats, ErrorStats], tolerance: float = TOLERANCE
) -> list[RepeatedPose]:
    """AP (before and after) and RP of every pose the set repeats (module docstring).

    Args:
        q: Joint readings, shape ``(m, n)`` [rad or m].
        measured: Measured positions, shape ``(m, 3)`` [m] (the attained positions).
        pair: The set's errors ``(before, after)``: ``p_meas - p_pred`` per pose.
        tolerance: Joint readings closer than this are the same commanded pose.

    Returns:
        One entry per repeated pose, the most visited first.
    """
    before, after = pair
    out = []
    for rows in repeated_groups(q, tolerance):
        if before.position_error is None or after.position_error is None:
            continue
        out.append(
            RepeatedPose(
                rows=tuple(int(r) for r in rows),
                ap_before=float(np.linalg.norm(before.position_error[rows].mean(axis=0))),
                ap_after=float(np.linalg.norm(after.position_error[rows].mean(axis=0))),
                rp=_repeatability(np.asarray(measured, dtype=float)[rows]),
                ap_rotation_before=_angle(before.rotation_error, rows),
                ap_rotation_after=_angle(after.rotation_error, rows),
            )
        )
    return sorted(out, key=lambda r: -len(r.rows))
