"""A virtual testbed for any robot and any measurement kind (``pincal simulate --robot ... --kind ...``).

A true robot is the nominal one with placement errors: every joint placement on the chain moved
by ``N(0, 1 mm)`` per axis and turned by ``N(0, 2 mrad)``, plus a zero offset ``N(0, 0.01 rad)``
about the joint's own axis (the ``placements`` preset's slots), and the tool point moved by
1 mm. Configurations are drawn inside the joint limits (5 % margin) and free of self-collisions
and of the floor (Pinocchio's collision model, where the URDF has one). Each kind then measures
what its device would (:meth:`pincal.kinds.base.MeasurementKind.simulate`, in the kind's
module): a tracker 2 m in front of the robot for poses, points and markers; probe contacts on
three planes, a ball bar, a camera and a checkerboard, wires from fixed anchors -- each kind
places its objects where the robot reaches. Kinds without a tracker measure in the robot's base.

Every experiment also writes held-out configurations measured as poses by the tracker
(``verification_poses.csv``), the common yardstick of the kinds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from pincal.estimation.identifiability import REFERENCE_TORQUE
from pincal.exceptions import UsageError
from pincal.io.budget import Estimate, announce
from pincal.io.display import html_repr, short_repr
from pincal.io.progress import stage
from pincal.io.text import json_text
from pincal.kinds import registry
from pincal.kinds.base import Simulation
from pincal.kinds.pose import PoseKind
from pincal.kinds.pose_set import PoseSet, pose_set_csv, simulate_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.configurations import CollisionChecker
from pincal.model.parameters import BASE_NAMES, Kind, ParameterSet, base_values
from pincal.model.presets import make_preset
from pincal.model.robot import Robot

#: The tracker of the kinds that measure in a tracker's frame: ``T_base_ref`` (2 m in front, facing the robot).
TRACKER = pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, math.pi), np.array([2.0, 0.3, 0.6]))
EYES = ("to-hand", "in-hand")


@dataclass(frozen=True)
class SimulationOptions:
    """What to simulate.

    Attributes:
        kind: A measurement kind's name (:func:`pincal.kinds.registry.names`).
        poses: Identification configurations.
        verify: Verification configurations.
        sigma: Noise [m, px] (None: the kind's default).
        eye: ``to-hand`` (fixed camera) or ``in-hand`` (camera on the flange), for pixels.
        translation: Placement error per axis [m].
        rotation: Placement rotation error per axis [rad].
        offset: Joint zero-offset error [rad].
    """

    kind: str = "pose"
    poses: int = 60
    verify: int = 30
    sigma: float | None = None
    eye: str = "to-hand"
    translation: float = 1e-3
    rotation: float = 2e-3
    offset: float = 0.01

    def __post_init__(self) -> None:
        registry.kind(self.kind)  # (an unknown kind is a UsageError naming the known ones)
        if self.eye not in EYES:
            raise UsageError(f"eye {self.eye!r}: expected to-hand or in-hand")

    def noise(self) -> float:
        """The noise used [m or px]."""
        return self.sigma if self.sigma is not None else registry.kind(self.kind).sigma


@dataclass(frozen=True, eq=False)
class Experiment:
    """A simulated experiment.

    Attributes:
        robot: The robot.
        kind: The kind.
        identification: The identification measurements (pose set or observations).
        verification: The verification measurements, same kind and objects.
        verification_poses: Held-out configurations measured as poses by the tracker.
        truth: What was true (parameters by name, objects, noise), JSON-ready.
    """

    __repr__ = short_repr
    _repr_html_ = html_repr

    robot: Robot
    kind: str
    identification: Any
    verification: Any
    verification_poses: PoseSet
    truth: dict = field(default_factory=dict)


def true_parameters(model: CalibrationModel, rng: np.random.Generator, opts: SimulationOptions) -> np.ndarray:
    """True values: every robot parameter moved (module docstring); base parameters untouched.

    Translations get ``N(0, translation)``, rotations ``N(0, rotation)``, and a joint's zero
    offset (an ``offset`` parameter, or the slot of a placement about the joint's own axis)
    ``N(0, offset)``.
    """
    ps = model.parameters
    theta = ps.nominal.copy()
    robot = model.robot
    axis_slots = {f"{j}.{_axis_of(robot, j)}" for j in robot.joint_names}
    for i, p in enumerate(ps):
        if p.kind in (Kind.BASE, Kind.NUISANCE) or not p.free:
            continue
        if p.kind == Kind.OFFSET or p.name in axis_slots:
            theta[i] += rng.normal(scale=opts.offset)
        else:
            std = opts.translation if p.motion.is_translation else opts.rotation
            if p.kind.value == "compliance":  # the deflection under the reference torque as large
                std /= REFERENCE_TORQUE
            theta[i] += rng.normal(scale=std)
    return theta


def _axis_of(robot: Robot, joint: str) -> str:
    short = robot.twin.joints[robot.twin_joint_id(joint)].shortname()
    return {"RX": "rx", "RY": "ry", "RZ": "rz", "PX": "x", "PY": "y", "PZ": "z"}.get(short[-2:], "")


def truth_setup(
    robot: Robot, opts: SimulationOptions, rng: np.random.Generator, preset: str = "placements"
) -> Simulation:
    """The true robot of an experiment and its (empty) world: what the kind's simulation reads.

    Args:
        robot: The robot (any URDF).
        opts: What to simulate.
        rng: Random generator.
        preset: The preset whose parameters carry the true errors (with a full tool frame).

    Raises:
        UsageError: A preset without a base frame (the tracker is placed with it).
    """
    ps = make_preset(preset, robot, position_only=False)
    if not all(n in ps.names for n in BASE_NAMES):
        raise UsageError(f"preset {preset!r} has no base frame X..Rz: the simulator places the tracker with it")
    ps = ps.with_nominal(base_values(TRACKER), recenter_bounds=True)
    model = CalibrationModel(robot, ps)
    theta = true_parameters(model, rng, opts)
    if not registry.kind(opts.kind).base_frame:
        theta[[ps.index(n) for n in BASE_NAMES]] = 0.0  # no tracker: ref is the robot's base
    return Simulation(model, theta, rng, CollisionChecker(robot), opts.noise(), {"eye": opts.eye})


#: Cost of a simulated experiment per configuration, twice what was measured on the 2-core machine
#: (docs/benchmarks.md, section 11: 100,000 UR5 poses 8.8 s, 20,000 panda poses 2.3 s, whole
#: commands), and a generous memory per configuration.
SECONDS_PER_CONFIGURATION = 2e-4
BYTES_PER_CONFIGURATION = 20e3


def experiment_cost(opts: SimulationOptions) -> Estimate:
    """What :func:`simulate_experiment` will take (identification, verification and held-out poses)."""
    n = opts.poses + 2 * opts.verify
    return Estimate(SECONDS_PER_CONFIGURATION * n, BYTES_PER_CONFIGURATION * n)


def simulate_experiment(
    robot: Robot, opts: SimulationOptions, rng: np.random.Generator, preset: str = "placements"
) -> Experiment:
    """A true robot and world, then identification and verification measurements (module docstring).

    Args:
        robot: The robot (any URDF).
        opts: What to simulate.
        rng: Random generator.
        preset: The preset whose parameters carry the true errors (with a full tool frame).

    Raises:
        UsageError: Sizes whose memory this machine lacks (:func:`experiment_cost`, said before
            the work when it is long).
    """
    announce(f"simulating {opts.poses:,} + {opts.verify:,} configurations", experiment_cost(opts), "--poses, --verify")
    sim = truth_setup(robot, opts, rng, preset)
    kind = registry.kind(opts.kind)
    with stage(f"simulate: {opts.poses} identification {opts.kind} measurements"):
        ident = kind.simulate(sim, opts.poses, "c")
    with stage(f"simulate: {opts.verify} verification {opts.kind} measurements"):
        verify = kind.simulate(sim, opts.verify, "v")
    ps: ParameterSet = sim.model.parameters
    q_held = sim.draw(opts.verify)
    theta_trk = sim.theta.copy()
    base_idx = [ps.index(n) for n in BASE_NAMES]
    theta_trk[base_idx] = ps.values(base_values(TRACKER))[base_idx]
    held = simulate_pose_set(sim.model, theta_trk, q_held, rng, PoseKind.sigma, PoseKind.sigma_rotation, prefix="h")
    scene: dict[str, Any] = {k: sim.truth.pop(k) for k in ("camera", "target", "target_mount") if k in sim.truth}
    truth: dict[str, Any] = {
        "robot": robot.name,
        "frame": robot.frame,
        "kind": opts.kind,
        "noise": opts.noise(),
        "preset": preset,
        "parameters": {n: float(v) for n, v in zip(ps.names, sim.theta, strict=True)},
        "tracker": _pose(TRACKER),
        "objects": sim.truth,
        **scene,
    }
    return Experiment(robot, opts.kind, ident, verify, held, truth)


def _pose(T: pin.SE3) -> list[float]:
    return [*map(float, T.translation), *map(float, pin.rpy.matrixToRpy(T.rotation))]


def experiment_files(exp: Experiment) -> dict[str, str]:
    """The files of an experiment, by name.

    ``identification.csv`` and ``verification.csv`` (with their ``.toml`` for the kinds that have
    settings), ``verification_poses.csv`` and ``truth.json``.
    """
    kind = registry.kind(exp.kind)
    files = {}
    for name, m in (("identification", exp.identification), ("verification", exp.verification)):
        files.update({name + suffix: text for suffix, text in kind.files(m).items()})
    files["verification_poses.csv"] = pose_set_csv(exp.verification_poses)
    files["truth.json"] = json_text(exp.truth)
    return files


def write_experiment(folder: Path, exp: Experiment) -> list[Path]:
    """Write :func:`experiment_files` into ``folder`` (created if its parent exists), all or none."""
    from pincal.io.transaction import Outputs

    files = experiment_files(exp)
    outputs = Outputs()
    outputs.folder(folder, files)
    with outputs.transaction():
        for name, text in files.items():
            outputs.write_text(folder / name, text)
    return [folder / name for name in files]


def preset_for(robot: Robot, preset: str, kind: str) -> ParameterSet:
    """The preset ``preset`` built for what ``kind`` sees (a tool point or a full tool frame)."""
    return make_preset(preset, robot, position_only=registry.kind(kind).tool < 6)
