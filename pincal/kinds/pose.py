"""The pose kinds: tool poses (``pose``) or tool points (``point``) measured by a tracker.

A pose set (:mod:`pincal.kinds.pose_set`) measures the measured frame ``T_ref_ee`` in the
tracker's frame ``ref`` (or its origin only): these kinds see the base frame ``T_base_ref`` and
the tool (6 or 3 parameters), registered onto the data before the calibration
(:func:`pincal.kinds.registration.register`). Their rows are :class:`pincal.kinds.pose_block.PoseBlock`'s,
and their errors the yardstick of every calibration (:class:`pincal.kinds.errors.ErrorStats`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import ClassVar

import numpy as np

from pincal.kinds.base import MeasurementKind, Simulation
from pincal.kinds.pose_block import PoseBlock
from pincal.kinds.pose_set import PoseSet, pose_set_csv, read_pose_set, simulate_pose_set
from pincal.kinds.registration import register as register_frames
from pincal.model.calibration_model import CalibrationModel


class PoseKind(MeasurementKind):
    """Tool poses measured by a tracker: ``pose,<joints>,x,y,z,qx,qy,qz,qw`` (DESIGN's pose set)."""

    name = "pose"
    title = "tool poses from a tracker"
    base_frame = True
    tool = 6
    #: A laser tracker's position noise [m] (its orientation noise in the simulation: 0.5 mrad).
    sigma = 0.05e-3
    #: Orientation noise of the simulated tracker [rad]: ``sigma_rotation / sigma`` per metre of
    #: position noise (0.5 mrad at the default 0.05 mm; noise-free with a noise-free position).
    sigma_rotation = 0.5e-3
    position_only: ClassVar[bool] = False

    def detect(self, header: Sequence[str]) -> bool:
        """``pose`` first; a quaternion (``qw``) for poses, none for points."""
        cols = list(header)
        return bool(cols) and cols[0] == "pose" and (("qw" in cols) != self.position_only)

    def read(self, path: str | Path, joint_names: Sequence[str] | None = None, minimum: bool = True) -> PoseSet:
        """:func:`pincal.kinds.pose_set.read_pose_set` (``minimum`` has nothing to require)."""
        return read_pose_set(path, joint_names)

    def files(self, data: PoseSet) -> dict[str, str]:
        """The CSV."""
        return {".csv": pose_set_csv(data)}

    def block(self, model: CalibrationModel, data: PoseSet, name: str, sigma: float | None = None) -> PoseBlock:
        """A :class:`PoseBlock` (rows in metres without ``sigma``; whitened with it)."""
        return PoseBlock(model, data.reordered(model.robot.joint_names), name, sigma)

    def start(
        self, model: CalibrationModel, data: PoseSet, theta: np.ndarray, register: bool = True
    ) -> tuple[list, dict[str, float]]:
        """No nuisance parameters; the base and tool registered onto the poses (when ``register``)."""
        return [], (register_frames(model, data) if register else {})

    def simulate(self, sim: Simulation, n: int, prefix: str) -> PoseSet:
        """Poses (or points) of ``n`` valid configurations measured by the tracker of ``sim.theta``."""
        q = sim.draw(n)
        rotation = self.sigma_rotation * sim.sigma / self.sigma
        return simulate_pose_set(
            sim.model, sim.theta, q, sim.rng, sim.sigma, rotation, self.position_only, prefix=prefix
        )

    def design_block(self, model: CalibrationModel, q: np.ndarray) -> PoseBlock:
        """The rows of poses at ``q`` (their kinematic Jacobian does not depend on measured values)."""
        n = q.shape[0]
        quat = None if self.position_only else np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
        poses = PoseSet(model.robot.joint_names, tuple(f"d{i}" for i in range(n)), q, np.zeros((n, 3)), quat)
        return PoseBlock(model, poses, "design")


class PointKind(PoseKind):
    """Tool points measured by a tracker: ``pose,<joints>,x,y,z`` (a pose set without orientations)."""

    name = "point"
    title = "tool points from a tracker"
    tool = 3
    position_only = True
    blind_spots = ("points do not see the tool's orientation",)


KINDS = (PoseKind(), PointKind())
