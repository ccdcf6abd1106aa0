"""Measurement kinds as data: which block reads which kind, what robot frames it sees, its nuisance start.

A calibration from several kinds (:func:`measurement_setup`):

1. the preset, cut to the frames the kinds can see (:func:`kind_parameters`): a base frame
   ``T_base_ref`` only when a kind measures in a tracker's frame (pose, point, points); tool
   parameters: 6 for poses, the tool point (3) for point, plane and sphere, none for points
   (the markers are the tool) and pixels (the target's or the camera's pose on the flange);
   without a base frame, ``ref`` is the robot's base and the planes, spheres and fixed cameras
   are expressed in it;
2. each kind's nuisance parameters with a closed-form start at the nominal robot
   (:func:`nuisance_start`): a plane fitted to the contacts (SVD), a sphere to its points
   (algebraic fit), markers and the base frame by alternating Kabsch and linear least squares,
   cameras and target from the approximate poses of the settings; a pose set registers the
   base and tool (:func:`pincal.kinds.registration.register`);
3. the nuisance parameters polished by least squares with the robot held at nominal
   (:func:`polish_nuisance`), so that the calibration starts where only the robot is wrong;
4. the blocks (:func:`measurement_blocks`), each weighted by its noise.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import pinocchio as pin

from pincal.calibration.identify import block_statistics, calibrate
from pincal.calibration.results import CalibrationResult, ErrorStats
from pincal.estimation.identifiability import scale_columns
from pincal.estimation.problem import Problem
from pincal.estimation.solvers import solve
from pincal.exceptions import DataError, ParameterError, UsageError
from pincal.geometry.rigid import kabsch, xyzrpy_to_se3
from pincal.kinds.base import (
    KindBlock,
    WeightedBlock,
    length_parameter,
    plane_parameters,
    point_parameters,
    pose_parameters,
    with_parameters,
)
from pincal.kinds.observations import Observations
from pincal.kinds.pixels import PixelsBlock
from pincal.kinds.plane import PlaneBlock
from pincal.kinds.points import PointsBlock
from pincal.kinds.pose import PoseBlock, evaluate_poses
from pincal.kinds.pose_set import PoseSet
from pincal.kinds.registration import register
from pincal.kinds.sphere import SphereBlock, radius_name
from pincal.model.calibration_model import DEFAULT_LENGTH, CalibrationModel
from pincal.model.parameters import Kind, Parameter, ParameterSet, base_values
from pincal.model.presets import registration_preset
from pincal.model.robot import Robot

log = logging.getLogger(__name__)

#: The block of each kind.
BLOCKS: dict[str, type[KindBlock]] = {
    "points": PointsBlock,
    "plane": PlaneBlock,
    "sphere": SphereBlock,
    "pixels": PixelsBlock,
}
#: Every kind: the pose set's two and the blocks'.
ALL_KINDS = ("pose", "point", *BLOCKS)
#: Whether a kind measures in a tracker's frame (needs the base frame), and its tool parameters.
FRAMES = {"pose": (True, 6), "point": (True, 3), "points": (True, 0), "plane": (False, 3), "sphere": (False, 3)}
FRAMES["pixels"] = (False, 0)
#: Default noise of a pose set among other kinds [m] (a laser tracker).
POSE_SIGMA = 0.05e-3

Measurement = PoseSet | Observations


def kind_of(m: Measurement) -> str:
    """``pose``, ``point`` or the observations' kind."""
    if isinstance(m, PoseSet):
        return "point" if m.position_only else "pose"
    return m.kind


def frames_seen(kinds: Sequence[str]) -> tuple[bool, int]:
    """Whether the kinds need the base frame, and how many tool parameters they see (0, 3 or 6)."""
    unknown = [k for k in kinds if k not in FRAMES]
    if unknown:
        raise UsageError(f"unknown measurement kinds {', '.join(unknown)}: expected {', '.join(ALL_KINDS)}")
    return any(FRAMES[k][0] for k in kinds), max(FRAMES[k][1] for k in kinds)


def kind_parameters(ps: ParameterSet, kinds: Sequence[str]) -> ParameterSet:
    """The preset ``ps`` without the base and tool parameters the kinds cannot see (module docstring).

    ``ps`` should be built for the tool the kinds see (position-only for a tool point).
    """
    base, tool = frames_seen(kinds)
    keep = [p for p in ps if (p.kind != Kind.BASE or base) and (p.kind != Kind.TOOL or tool > 0)]
    return ParameterSet(tuple(keep), tuple(c for c in ps.couplings if c.source in {p.name for p in keep}), ps.name)


# -- nuisance starts ---------------------------------------------------------------------------


def _tool_points(model: CalibrationModel, theta: np.ndarray, obs: Observations, column: str):
    """``(id, predicted tool points of its observations)`` for each object of ``column``."""
    _, p = model.predict(theta, obs.q)
    ids = np.array(obs.column(column))
    return [(k, p[obs.config[ids == k]].copy()) for k in obs.objects(column)]


def _plane_start(model: CalibrationModel, theta: np.ndarray, obs: Observations) -> list[Parameter]:
    out = []
    for j, pts in _tool_points(model, theta, obs, "plane"):
        centre = pts.mean(axis=0)
        _, s, Vt = np.linalg.svd(pts - centre)
        if s.size < 3 or s[1] < 1e-6 * max(s[0], 1e-12):
            raise DataError(f"the contacts of plane {j} lie on one line: a plane needs them spread over it", obs.source)
        n = Vt[2]
        if n @ (np.zeros(3) - centre) < 0:  # the normal points to the robot's side of the plane
            n = -n
        d = float(n @ centre) - obs.settings.probe_radius
        out += plane_parameters(f"plane.{j}", n, d, owner=f"plane {j}")
    return out


def _sphere_start(model: CalibrationModel, theta: np.ndarray, obs: Observations) -> list[Parameter]:
    out = []
    for s, pts in _tool_points(model, theta, obs, "sphere"):
        # |x|^2 = 2 c . x + (rho^2 - |c|^2): linear in (c, k)
        A = np.hstack([2 * pts, np.ones((len(pts), 1))])
        sol, *_ = np.linalg.lstsq(A, np.sum(pts**2, axis=1), rcond=None)
        c = sol[:3]
        out += point_parameters(f"sphere.{s}", c, owner=f"sphere {s}")
        if s not in obs.settings.radii:
            rho = float(np.sqrt(max(sol[3] + c @ c, 0.0)))
            out.append(length_parameter(radius_name(s), rho, owner=f"sphere {s}"))
    return out


def _points_start(
    model: CalibrationModel, theta: np.ndarray, obs: Observations, iterations: int = 10
) -> tuple[list[Parameter], dict[str, float]]:
    """Markers in ``ee`` and (when the set has base parameters) the base frame, alternately."""
    R, p = model.forward(theta, obs.q)
    R, p = R[obs.config], p[obs.config]
    markers = np.array(obs.column("marker"))
    names = obs.objects("marker")
    has_base = any(q.kind == Kind.BASE for q in model.parameters)
    T = model.base_pose(theta)
    t = {m: np.zeros(3) for m in names}
    for _ in range(iterations):
        pred = p + np.einsum("nij,nj->ni", R, np.array([t[m] for m in markers]))
        if has_base:
            T, _ = kabsch(obs.values, pred)
        y = obs.values @ T.rotation.T + T.translation  # in base
        for m in names:
            rows = markers == m
            t[m] = np.einsum("nji,nj->i", R[rows], y[rows] - p[rows]) / rows.sum()
    params = [q for m in names for q in point_parameters(f"marker.{m}", t[m], owner=f"marker {m}")]
    return params, (base_values(T) if has_base else {})


def _pixels_start(obs: Observations) -> list[Parameter]:
    s = obs.settings
    assert s.target is not None
    out = []
    for c in obs.objects("camera"):
        cam = s.camera(c)
        out += pose_parameters(f"camera.{c}", xyzrpy_to_se3(cam.pose), owner=f"camera {c} ({cam.mount})")
    out += pose_parameters("target", xyzrpy_to_se3(s.target.pose), owner=f"target ({s.target.mount})")
    return out


def nuisance_start(
    model: CalibrationModel, measurement: Measurement, theta: np.ndarray
) -> tuple[list[Parameter], dict[str, float]]:
    """Nuisance parameters of one measurement with their closed-form start, and robot values it fixes.

    Returns:
        The new parameters and nominal values of existing ones (base and tool registered).
    """
    if isinstance(measurement, PoseSet):
        return [], register(model, measurement)
    if measurement.kind == "plane":
        return _plane_start(model, theta, measurement), {}
    if measurement.kind == "sphere":
        return _sphere_start(model, theta, measurement), {}
    if measurement.kind == "points":
        return _points_start(model, theta, measurement)
    return _pixels_start(measurement), {}


# -- blocks and the setup ------------------------------------------------------------------------


def measurement_blocks(model: CalibrationModel, measurements: Sequence[Measurement]) -> list:
    """One block per measurement; a pose set among other kinds is weighted by its noise."""
    alone = len(measurements) == 1
    blocks: list = []
    for i, m in enumerate(measurements):
        if isinstance(m, PoseSet):
            block = PoseBlock(model, m, name=f"poses{i + 1}" if not alone else "poses")
            blocks.append(block if alone else WeightedBlock(block, POSE_SIGMA))
        else:
            blocks.append(BLOCKS[m.kind](model, m, name=m.kind if alone else f"{m.kind}{i + 1}"))
    return blocks


def polish_nuisance(model: CalibrationModel, blocks: Sequence, theta: np.ndarray) -> dict[str, float]:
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


@dataclass(frozen=True, eq=False)
class MeasurementSetup:
    """A calibration model with the kinds' nuisance parameters, and its blocks.

    Attributes:
        model: Robot + preset (cut to what the kinds see) + nuisance parameters, nominal values
            at the polished start.
        blocks: One measurement block per input, in order.
        kinds: The kind of each input.
    """

    model: CalibrationModel
    blocks: tuple
    kinds: tuple[str, ...]


def measurement_setup(
    robot: Robot,
    parameters: ParameterSet,
    measurements: Sequence[Measurement],
    length: float = DEFAULT_LENGTH,
    polish: bool = True,
) -> MeasurementSetup:
    """The model and blocks of a calibration from several measurement kinds (module docstring).

    Args:
        robot: The robot (joints the data lack already held).
        parameters: The preset for it; base and tool parameters the kinds cannot see are dropped.
        measurements: Pose sets and observations, joints in any column order.
        length: Characteristic length [m/rad].
        polish: Refine the nuisance start by least squares (robot at nominal).

    Raises:
        UsageError: No measurements.
        DataError: Observations of another robot, degenerate objects (a plane's contacts on a line).
    """
    if not measurements:
        raise UsageError("no measurements")
    measurements = [m.reordered(robot.joint_names) for m in measurements]
    kinds = tuple(kind_of(m) for m in measurements)
    ps = kind_parameters(parameters, kinds)
    model = CalibrationModel(robot, ps, length)
    extra: list[Parameter] = []
    nominal: dict[str, float] = {}
    for m in sorted(measurements, key=lambda m: not isinstance(m, PoseSet)):  # poses register the base first
        theta = model.parameters.values(nominal)
        new, values = nuisance_start(model, m, theta)
        extra += new
        nominal.update(values)
        if values:
            model = model.with_parameters(ps.with_nominal(nominal, recenter_bounds=True))
    full = with_parameters(ps.with_nominal(nominal, recenter_bounds=True) if nominal else ps, extra)
    model = model.with_parameters(full)  # (nuisance parameters added: a new structure, compiled)
    blocks = measurement_blocks(model, measurements)
    if polish:
        values = polish_nuisance(model, blocks, full.nominal)
        model = model.with_parameters(full.with_nominal(values, recenter_bounds=True))
        blocks = measurement_blocks(model, measurements)
    log.info(
        "%d measurement blocks (%s), %d nuisance parameters",
        len(blocks),
        ", ".join(kinds),
        sum(p.kind == Kind.NUISANCE for p in model.parameters),
    )
    return MeasurementSetup(model, tuple(blocks), kinds)


def pose_of(T: pin.SE3) -> tuple[float, ...]:
    """``x y z rx ry rz`` of ``T`` [m, rad] (``Rz Ry Rx``), the settings' pose format."""
    return (*map(float, T.translation), *map(float, pin.rpy.matrixToRpy(T.rotation)))


def verification_blocks(model: CalibrationModel, measurements: Sequence[Observations]) -> list:
    """Blocks of verification observations on the objects of the identification (same planes, markers, ...).

    Raises:
        DataError: An object the identification did not see (its parameters are unknown).
    """
    out = []
    for m in measurements:
        try:
            block = BLOCKS[m.kind](model, m.reordered(model.robot.joint_names), name=f"verification {m.kind}")
        except ParameterError as exc:
            raise DataError(f"{exc}: a verification set must see the objects of the identification", m.source) from None
        out.append(block)
    return out


def registered_errors(model: CalibrationModel, theta: np.ndarray, poses: PoseSet) -> ErrorStats:
    """Errors of ``poses`` under ``theta`` after registering the base frame and tool onto them.

    The robot's joints stay at ``theta``; only ``T_base_ref`` and the tool (point or frame) are
    fitted (:func:`pincal.kinds.registration.register`): the accuracy of the kinematics whatever the frames
    the measurements were in (a plane or camera calibration has no tracker frame).
    """
    robot = replace(model.robot, twin=model.apply(theta))
    reg = CalibrationModel(robot, registration_preset(robot, poses.position_only), model.length)
    values = register(reg, poses.reordered(robot.joint_names))
    return ErrorStats.of(evaluate_poses(reg, reg.parameters.values(values), poses.reordered(robot.joint_names), False))


def calibrate_measurements(
    robot: Robot,
    parameters: ParameterSet,
    measurements: Sequence[Measurement],
    verify: Sequence[Measurement] = (),
    length: float = DEFAULT_LENGTH,
    **options: object,
) -> tuple[MeasurementSetup, CalibrationResult]:
    """One call: the kinds' setup, the calibration, and the verification sets scored.

    A verification pose set is scored as :func:`pincal.calibrate` does when the calibration has
    a base frame, else after registering the base frame and tool (:func:`registered_errors`);
    verification observations are scored on the identified objects (per-block RMS in
    :attr:`CalibrationResult.blocks`).

    Args:
        robot: The robot (joints the data lack already held).
        parameters: The preset.
        measurements: Identification pose sets and observations.
        verify: Verification pose sets and observations.
        length: Characteristic length [m/rad].
        **options: ``solver``, ``analysis``, ``priors`` of :func:`pincal.calibrate`.
    """
    setup = measurement_setup(robot, parameters, measurements, length)
    model = setup.model
    poses = [v.reordered(robot.joint_names) for v in verify if isinstance(v, PoseSet)]
    has_base = any(p.kind == Kind.BASE for p in model.parameters)
    direct = poses[0] if poses and has_base else None
    result = calibrate(model, list(setup.blocks), direct, **options)  # type: ignore[arg-type]
    others = verification_blocks(model, [v for v in verify if isinstance(v, Observations)])
    stats = block_statistics(others, result.nominal, result.values)
    verification = result.verification
    if poses and not has_base:
        verification = (
            registered_errors(model, result.nominal, poses[0]),
            registered_errors(model, result.values, poses[0]),
        )
        result = replace(
            result, warnings=(*result.warnings, "verification poses scored after registering base and tool")
        )
    return setup, replace(result, verification=verification, blocks=result.blocks + stats)
