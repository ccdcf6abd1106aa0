"""From measurements of any kinds to a calibration model and its blocks (one setup for every kind).

A calibration from one or several measurements (:func:`measurement_setup`):

1. the preset, cut to the frames the kinds can see (:func:`kind_parameters`): a base frame
   ``T_base_ref`` only when a kind measures in a tracker's frame (pose, point, points); tool
   parameters as many as the kind that sees most (6 for poses, 3 for a tool point, none for
   markers and cameras); without a base frame, ``ref`` is the robot's base and the planes,
   spheres, anchors and fixed cameras are expressed in it;
2. each kind's nuisance parameters with their closed-form start at the nominal robot
   (:meth:`pincal.kinds.base.MeasurementKind.start`): a pose set registers the base frame and
   the tool (:func:`pincal.kinds.registration.register`), planes and spheres are fitted to the
   contacts, markers by alternating Kabsch and least squares, cameras from their settings;
3. with several measurements or nuisance parameters, the nuisance (and base, tool) values
   polished by least squares with the robot held at nominal (:func:`polish_nuisance`), so that
   the calibration starts where only the robot is wrong;
4. the blocks (:func:`measurement_blocks`): a pose set alone has its rows in metres (as in the
   paper); otherwise every block's rows are whitened by its noise, so that kinds mix.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from pincal.estimation.identifiability import scale_columns
from pincal.estimation.problem import Problem
from pincal.estimation.solvers import solve
from pincal.exceptions import DataError, ParameterError, UsageError
from pincal.kinds import registry
from pincal.kinds.base import MeasurementBlock, MeasurementKind
from pincal.kinds.errors import ErrorStats
from pincal.kinds.nuisance import with_parameters
from pincal.kinds.pose import PoseKind
from pincal.kinds.pose_block import PoseBlock, evaluate_poses
from pincal.kinds.pose_set import PoseSet
from pincal.kinds.registration import register
from pincal.model.calibration_model import DEFAULT_LENGTH, CalibrationModel
from pincal.model.parameters import Kind, Parameter, ParameterSet
from pincal.model.presets import registration_preset
from pincal.model.robot import Robot

log = logging.getLogger(__name__)

#: Noise of a pose set among other kinds [m] (a laser tracker): its rows are whitened by it.
POSE_SIGMA = PoseKind.sigma


def kinds_of(measurements: Sequence[Any]) -> tuple[MeasurementKind, ...]:
    """The kind of each measurement (:mod:`pincal.kinds.registry`)."""
    return tuple(registry.kind(m.kind) for m in measurements)


def frames_seen(kinds: Sequence[MeasurementKind]) -> tuple[bool, int]:
    """Whether the kinds need the base frame, and how many tool parameters they see (0, 3 or 6)."""
    return any(k.base_frame for k in kinds), max(k.tool for k in kinds)


def kind_parameters(ps: ParameterSet, kinds: Sequence[MeasurementKind]) -> ParameterSet:
    """The preset ``ps`` without the base and tool parameters the kinds cannot see (module docstring).

    ``ps`` should be built for the tool the kinds see (position-only for a tool point).
    """
    base, tool = frames_seen(kinds)
    keep = [p for p in ps if (p.kind != Kind.BASE or base) and (p.kind != Kind.TOOL or tool > 0)]
    if len(keep) == len(ps):
        return ps
    names = {p.name for p in keep}
    couplings = tuple(c for c in ps.couplings if c.source in names)
    return ParameterSet(tuple(keep), couplings, ps.name, tuple(n for n in ps.given if n in names))


def single_pose_set(measurements: Sequence[Any]) -> bool:
    """Whether the measurements are one pose set (whose rows stay in metres, as in the paper)."""
    return len(measurements) == 1 and isinstance(measurements[0], PoseSet)


def measurement_blocks(
    model: CalibrationModel, measurements: Sequence[Any], prefix: str = ""
) -> list[MeasurementBlock]:
    """One block per measurement (module docstring, step 4); ``prefix`` names them (``verification ``)."""
    alone = len(measurements) == 1
    stated = [m for m in measurements if isinstance(m, PoseSet) and m.covariance is not None]
    blocks = []
    for i, (m, k) in enumerate(zip(measurements, kinds_of(measurements), strict=True)):
        base = "poses" if isinstance(m, PoseSet) else k.name
        name = prefix + (base if alone else f"{base}{i + 1}")
        # a pose set alone keeps its rows in metres; among others it is whitened like them
        sigma = POSE_SIGMA if isinstance(m, PoseSet) and not alone else None
        block = k.block(model, m, name, sigma)
        if stated and isinstance(block, PoseBlock) and m.covariance is None:
            block.sigma_source = "the pose kind's default: no covariance columns"
        blocks.append(block)
    return blocks


def _say_default_pose_noise(measurements: Sequence[Any]) -> tuple[str, ...]:
    """Warn about pose sets without covariances calibrated beside pose sets with them (their noise is assumed)."""
    stated = [m for m in measurements if isinstance(m, PoseSet) and m.covariance is not None]
    said = []
    for i, m in enumerate(measurements):
        if stated and isinstance(m, PoseSet) and m.covariance is None:
            said.append(
                f"{m.source or f'pose set {i + 1}'} has no covariance columns while "
                f"{stated[0].source or 'another pose set'} has: its poses are weighted by the pose kind's default "
                f"noise, {POSE_SIGMA * 1e3:.3g} mm (rotations times --length), and the noise check rests on that; "
                "give it covariance columns (pincal prepare, pincal import-mocap --marker-noise) or use --noise "
                "uniform to weigh every pose alike"
            )
            log.warning("%s", said[-1])
    return tuple(said)


def polish_nuisance(model: CalibrationModel, blocks: Sequence[MeasurementBlock], theta: np.ndarray) -> dict[str, float]:
    """Nuisance values (and base, tool) that best fit the blocks with the robot's joints at nominal."""
    ps = model.parameters
    cols = np.array([i for i, p in enumerate(ps) if p.kind in (Kind.NUISANCE, Kind.BASE, Kind.TOOL)], dtype=int)
    if not cols.size:
        return {}
    problem = Problem(ps, blocks, model.length)
    scale = 1.0 / scale_columns(ps, tuple(ps.names[i] for i in cols), model.length)
    inf = np.full(cols.size, np.inf)
    sol = solve(problem.function(cols, theta), theta[cols], scale, -inf, inf, "lm", max_iterations=100)
    return {ps.names[i]: float(v) for i, v in zip(cols, sol.x, strict=True)}


def _check_own_objects(new: Sequence[Parameter], owner: dict[str, Any], measurement: Any) -> None:
    """Refuse two measurements that define the same object (a sphere, a plane, a camera of the same id).

    Each measurement's objects are its own nuisance parameters; two files of one kind naming the
    same object (the same file given twice, or two sessions with the same ids) would define
    them twice.
    """
    for p in new:
        first = owner.setdefault(p.name, measurement)
        if first is not measurement:
            obj = p.name.rsplit(".", 1)[0]
            here = measurement.source or f"the {measurement.kind} measurements"
            there = first.source or f"the {first.kind} measurements"
            raise DataError(
                f"{here} and {there} both define {obj} (parameter {p.name}): an object is one file's; "
                "put their rows into one file or give the objects different ids"
            )


@dataclass(frozen=True, eq=False)
class MeasurementSetup:
    """A calibration model with the kinds' nuisance parameters, and its blocks.

    Attributes:
        model: Robot + preset (cut to what the kinds see) + nuisance parameters, nominal values
            at the (polished) start.
        blocks: One measurement block per input, in order.
        kinds: The kind of each input.
        nominal: The robot's nominal values the start replaced (base and tool registered) [m, rad].
        notes: What the setup assumed and said (the result's warnings carry them).
    """

    model: CalibrationModel
    blocks: tuple[MeasurementBlock, ...]
    kinds: tuple[str, ...]
    nominal: dict[str, float]
    notes: tuple[str, ...] = ()

    @property
    def blocks_data(self) -> tuple[Any, ...]:
        """The measurements of the blocks."""
        return tuple(b.data for b in self.blocks)


def measurement_setup(
    robot: Robot,
    parameters: ParameterSet,
    measurements: Sequence[Any],
    length: float = DEFAULT_LENGTH,
    register_frames: bool = True,
    polish: bool | None = None,
) -> MeasurementSetup:
    """The model and blocks of a calibration from measurements of any kinds (module docstring).

    Args:
        robot: The robot (joints the data lack already held).
        parameters: The preset for it; base and tool parameters the kinds cannot see are dropped.
        measurements: Pose sets and observations, joints in any column order.
        length: Characteristic length [m/rad].
        register_frames: Register the base and tool onto the data (off: they are given).
        polish: Refine the nuisance start by least squares with the robot at nominal (default:
            unless the measurements are one pose set, registered already).

    Raises:
        UsageError: No measurements.
        DataError: Degenerate objects (a plane's contacts on a line).
    """
    if not measurements:
        raise UsageError("no measurements: give a pose set or a measurement file of any kind")
    measurements = [m.reordered(robot.joint_names) for m in measurements]
    kinds = kinds_of(measurements)
    ps = kind_parameters(parameters, kinds)
    model = CalibrationModel(robot, ps, length)
    extra: list[Parameter] = []
    nominal: dict[str, float] = {}
    order = sorted(range(len(measurements)), key=lambda i: not isinstance(measurements[i], PoseSet))
    owner: dict[str, Any] = {}
    for i in order:  # pose sets register the base first
        theta = model.parameters.values(nominal)
        new, values = kinds[i].start(model, measurements[i], theta, register_frames)
        _check_own_objects(new, owner, measurements[i])
        extra += new
        nominal.update(values)
        if values:
            model = model.with_parameters(ps.with_nominal(nominal, recenter_bounds=True))
    full = with_parameters(ps.with_nominal(nominal, recenter_bounds=True) if nominal else ps, extra)
    model = model.with_parameters(full)  # (nuisance parameters added: a new structure, compiled)
    blocks = measurement_blocks(model, measurements)
    said = _say_default_pose_noise(measurements)
    if polish is None:
        polish = not single_pose_set(measurements)
    if polish:
        values = polish_nuisance(model, blocks, full.nominal)
        model = model.with_parameters(full.with_nominal(values, recenter_bounds=True))
        blocks = measurement_blocks(model, measurements)
    n_nuisance = sum(p.kind == Kind.NUISANCE for p in model.parameters)
    names = ", ".join(k.name for k in kinds)
    log.debug("%d measurement blocks (%s), %d nuisance parameters", len(blocks), names, n_nuisance)
    robot_values = {n: v for n, v in nominal.items() if n in ps.names}
    return MeasurementSetup(model, tuple(blocks), tuple(k.name for k in kinds), robot_values, said)


def verification_blocks(model: CalibrationModel, measurements: Sequence[Any]) -> list[MeasurementBlock]:
    """Blocks of verification observations on the objects of the identification (same planes, markers, ...).

    Raises:
        DataError: An object the identification did not see (its parameters are unknown).
    """
    out = []
    for m in measurements:
        try:
            out += measurement_blocks(model, [m.reordered(model.robot.joint_names)], prefix="verification ")
        except ParameterError as exc:
            raise DataError(f"{exc}: a verification set must see the objects of the identification", m.source) from None
    return out


def registered_errors(model: CalibrationModel, theta: np.ndarray, poses: PoseSet) -> ErrorStats:
    """Errors of ``poses`` under ``theta`` after registering the base frame and tool onto them.

    The robot's joints stay at ``theta``; only ``T_base_ref`` and the tool (point or frame) are
    fitted (:func:`pincal.kinds.registration.register`): the accuracy of the kinematics whatever the
    frames the measurements were in (a plane or camera calibration has no tracker frame).
    """
    robot = replace(model.robot, twin=model.apply(theta))
    reg = CalibrationModel(robot, registration_preset(robot, poses.position_only), model.length)
    try:
        values = register(reg, poses.reordered(robot.joint_names))
    except DataError:
        # the model puts the frame at (nearly) one point for every configuration (a scale the data
        # could not see, shrunk to nothing): the best registration of a point is the poses' centroid
        e = poses.position - poses.position.mean(axis=0)
        return ErrorStats(np.linalg.norm(e, axis=1), None, e, None, what="positions of the poses")
    return ErrorStats.of(evaluate_poses(reg, reg.parameters.values(values), poses.reordered(robot.joint_names), False))
