"""Candidate configurations: inside the joint limits, free of collisions, seen by the tracker."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pincal.exceptions import DataError, UsageError
from pincal.io.progress import track
from pincal.kinds.validation import repeats
from pincal.measurement.config import MeasurementConfig
from pincal.model.calibration_model import CalibrationModel
from pincal.model.configurations import CollisionChecker, ConfigurationSet, draw_configurations, within_limits
from pincal.model.robot import Robot

log = logging.getLogger(__name__)


def tracker_visibility(model: CalibrationModel, config: MeasurementConfig) -> Callable[[np.ndarray], np.ndarray]:
    """``q -> mask``: every marker of every tool inside the tracker's volume (nominal kinematics).

    Tools whose frame is ``ref`` stand still in the reference frame; the others ride on the
    measured frame: ``p_ref = T_ref_ee(q) * marker``.

    Raises:
        DataError: The configuration has no ``[tracker]`` section.
    """
    volume = config.tracker
    if volume is None:
        raise DataError("the measurement configuration has no [tracker] section (pose and volume)", config.source)
    fixed = [t.markers for t in config.tools.values() if t.frame == "ref"]
    moving = [t.markers for t in config.tools.values() if t.frame != "ref"]
    still = bool(np.all(volume.contains(np.vstack(fixed)))) if fixed else True

    def visible(q: np.ndarray) -> np.ndarray:
        q = np.atleast_2d(q)
        if not still:
            return np.zeros(q.shape[0], dtype=bool)
        if not moving:
            return np.ones(q.shape[0], dtype=bool)
        R, p = model.predict(model.parameters.nominal, q)
        markers = np.vstack(moving)
        points = np.einsum("mij,kj->mki", R, markers) + p[:, None, :]
        return np.asarray(volume.contains(points).all(axis=1), dtype=bool)

    return visible


@dataclass(frozen=True)
class Validity:
    """The checks a candidate configuration must pass.

    Attributes:
        robot: The robot (joint limits).
        checker: Self-collision and floor checks, or None.
        visible: ``q -> mask`` of configurations the tracker sees (both tools in its volume), or None.
    """

    robot: Robot
    checker: CollisionChecker | None = None
    visible: Callable[[np.ndarray], np.ndarray] | None = None

    def reasons(self, q: np.ndarray) -> list[str | None]:
        """Why each configuration of ``q`` is invalid (None: valid)."""
        q = np.atleast_2d(q)
        out: list[str | None] = [None] * q.shape[0]
        inside = within_limits(self.robot, q, 1e-12)
        seen = self.visible(q) if self.visible is not None else np.ones(q.shape[0], dtype=bool)
        for i in track(range(q.shape[0]), "design: checking candidates", unit="candidate"):
            if not inside[i]:
                out[i] = "outside the joint limits"
            elif self.checker is not None and (hit := self.checker.collision(q[i])) is not None:
                out[i] = f"collision of {hit}"
            elif not seen[i]:
                out[i] = "a tool outside the tracker's measurement volume"
        return out


def draw_candidates(validity: Validity, n: int, rng: np.random.Generator, margin: float = 0.0) -> ConfigurationSet:
    """``n`` valid configurations, uniform in the joint limits (:func:`draw_configurations`), seen by the tracker.

    Raises:
        UsageError: Too few of the draws are valid (says how many).
    """
    robot, drawn = validity.robot, 0
    out: list[np.ndarray] = []
    while sum(x.shape[0] for x in out) < n and drawn < 50 * n + 1000:
        batch = draw_configurations(robot, max(16, n), rng, margin, validity.checker)
        drawn += batch.shape[0]
        if validity.visible is not None:
            batch = batch[validity.visible(batch)]
        out.append(batch)
    q = np.vstack(out)[:n] if out else np.zeros((0, robot.nq))
    if q.shape[0] < n:
        raise UsageError(f"only {q.shape[0]} of {n} candidates are seen by the tracker in {drawn} valid draws")
    return ConfigurationSet.of(robot.joint_names, q, prefix="c")


def exclude_kept(candidates: ConfigurationSet, keep: ConfigurationSet | None, atol: float = 1e-9) -> ConfigurationSet:
    """The candidates without the ones equal to a kept configuration (within ``atol`` [rad or m])."""
    if keep is None or not len(candidates):
        return candidates
    # by chunks of candidates: all at once, 1,000,000 candidates and 1,000 kept ones would need 56 GB
    chunk = max(1, 2_000_000 // max(1, keep.q.size))
    d = np.concatenate(
        [
            np.abs(candidates.q[i : i + chunk, None, :] - keep.q[None, :, :]).max(axis=2).min(axis=1)
            for i in range(0, len(candidates), chunk)
        ]
    )
    out = np.flatnonzero(d > atol)
    if out.size < len(candidates):
        log.info("%d candidates are already kept: not candidates", len(candidates) - out.size)
    return candidates.subset(out)


def distinct_candidates(candidates: ConfigurationSet) -> ConfigurationSet:
    """The candidates without repeats (the same joint values under another label), dropped with one note.

    A repeated candidate is one configuration: a plan choosing it twice would list the same
    configuration under two labels (:func:`pincal.kinds.validation.repeats`, as for pose sets).
    """
    first = repeats(candidates.q)
    dup = np.flatnonzero(first != np.arange(len(first)))
    if not dup.size:
        return candidates
    shown = ", ".join(f"{candidates.labels[i]} = {candidates.labels[first[i]]}" for i in dup[:3])
    log.warning(
        "%d of %d candidates dropped: the same joint values as an earlier one (%s%s)",
        dup.size,
        len(candidates),
        shown,
        ", ..." if dup.size > 3 else "",
    )
    return candidates.subset(np.flatnonzero(first == np.arange(len(first))))


def valid_candidates(candidates: ConfigurationSet, validity: Validity) -> ConfigurationSet:
    """The valid candidates; the others are dropped with one note (how many, the first reasons)."""
    reasons = validity.reasons(candidates.q)
    bad = [(label, r) for label, r in zip(candidates.labels, reasons, strict=True) if r is not None]
    if bad:
        shown = "; ".join(f"{label}: {r}" for label, r in bad[:3])
        log.warning(
            "%d of %d candidates dropped (%s%s)", len(bad), len(candidates), shown, "; ..." if len(bad) > 3 else ""
        )
    return candidates.subset([i for i, r in enumerate(reasons) if r is None])
