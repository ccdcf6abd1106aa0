"""One library call for the whole calibration of a pose set: what the CLI, scripts and tests share.

:func:`run_calibration` does, in order:

1. load the robot (``linkage``, ``ur5``, ``panda`` or a URDF) with its measured frame;
2. hold the joints the pose set lacks at their neutral value (:func:`robot_for_joints`);
3. build the preset for the data (full poses or points) and the calibration model; with
   ``preset="auto"`` (the default for robots other than the linkage) the model is chosen by
   cross-validation on the identification poses (:mod:`pincal.calibration.selection`);
4. register the base frame and the tool onto the data (``base="auto"``), or take the paper's
   base (eq. (13)) or given values, and rebuild the model from them (:func:`build_model`);
5. calibrate (:func:`pincal.calibrate`).

It returns a :class:`Calibration`, whose :class:`Setup` records everything needed to rebuild
the model later (robot source, locked joints, measured frame, preset, position-only, the
characteristic length and the base values used).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from pincal.calibration.identify import calibrate
from pincal.calibration.results import CalibrationResult
from pincal.estimation.options import AnalysisOptions, PriorOptions, SolverOptions, WorkspaceOptions
from pincal.exceptions import DataError, UsageError
from pincal.kinds.pose_set import PoseSet
from pincal.kinds.registration import register
from pincal.model.calibration_model import DEFAULT_LENGTH, CalibrationModel
from pincal.model.configurations import check_limits
from pincal.model.paper_data import PAPER_BASE
from pincal.model.parameters import BASE_NAMES, ParameterSet
from pincal.model.presets import PRESETS, make_preset
from pincal.model.robot import KNOWN_ROBOTS, Robot, load_robot

if TYPE_CHECKING:
    from pincal.calibration.selection import PresetChoice

log = logging.getLogger(__name__)

#: How the nominal base frame is chosen: the paper's eq. (13), or registered from the data.
BASE_MODES = ("paper", "auto")


@dataclass(frozen=True)
class Setup:
    """Everything needed to rebuild a calibration model.

    Attributes:
        robot: ``linkage``, ``ur5``, ``panda`` or the resolved path of a URDF.
        frame: The measured frame.
        locked: Joints held at their neutral value (the data lack them).
        preset: Preset name, or the resolved path of a preset TOML.
        position_only: Whether the data are points (no orientations).
        length: Characteristic length weighting rotation residuals [m/rad].
        base: ``paper``, ``auto`` (registered from the data) or ``given``.
        nominal: The nominal values that the preset's were replaced by (base and tool values
            registered or given) [m, rad].
    """

    robot: str
    frame: str
    locked: tuple[str, ...]
    preset: str
    position_only: bool
    length: float = DEFAULT_LENGTH
    base: str = "auto"
    nominal: dict[str, float] = field(default_factory=dict)

    def robot_model(self) -> Robot:
        """The robot, with the locked joints held."""
        robot = load_robot(self.robot, self.frame)
        return robot.with_locked(self.locked) if self.locked else robot

    def model(self) -> CalibrationModel:
        """The calibration model this setup describes."""
        robot = self.robot_model()
        base = dict(PAPER_BASE) if self.base == "paper" else None
        ps = make_preset(self.preset, robot, self.position_only, base)
        if self.nominal:
            ps = ps.with_nominal(self.nominal, recenter_bounds=True)
        return CalibrationModel(robot, ps, self.length)


@dataclass(frozen=True, eq=False)
class Calibration:
    """A pipeline run.

    Attributes:
        setup: How the model was built.
        model: The calibration model (nominal values = the starting point).
        result: The calibration result.
        poses: Identification poses (joint columns in the robot's order).
        verify: Verification poses, or None.
        choice: The comparison behind ``preset="auto"``, or None.
    """

    setup: Setup
    model: CalibrationModel
    result: CalibrationResult
    poses: PoseSet
    verify: PoseSet | None = None
    choice: PresetChoice | None = None

    def __repr__(self) -> str:
        return f"Calibration({self.result!r})"


def robot_source(spec: str | Path) -> str:
    """A robot name as is, a URDF path resolved (so that a result opens from any folder)."""
    text = str(spec)
    return text if text in KNOWN_ROBOTS else str(Path(text).resolve())


def robot_for_joints(robot: Robot, joint_names: tuple[str, ...], source: str | None = None) -> Robot:
    """The robot with the joints that ``joint_names`` lacks held at their neutral value.

    Raises:
        DataError: A name that is not an independent joint of the robot (both lists named).
    """
    unknown = [j for j in joint_names if j not in robot.joint_names]
    if unknown:
        raise DataError(
            f"joint columns {', '.join(unknown)} are not independent joints of robot {robot.name}; "
            f"the file has {', '.join(joint_names)}, the robot has {', '.join(robot.joint_names)}",
            source,
        )
    rest = tuple(j for j in robot.joint_names if j not in joint_names)
    if not rest:
        return robot
    log.info(
        "holding %d joints the pose set lacks at their neutral value (%s%s)",
        len(rest),
        ", ".join(rest[:5]),
        ", ..." if len(rest) > 5 else "",
    )
    return robot.with_locked(rest)


def default_preset(robot: Robot) -> str:
    """``paper`` for the linkage, ``auto`` (chosen by the data) otherwise."""
    return "paper" if robot.name == "linkage" else "auto"


def _base_mode(base: str | Mapping[str, float] | None, preset: str) -> tuple[str, dict[str, float] | None]:
    if base is None:
        base = "paper" if preset == "paper" else "auto"
    if isinstance(base, str):
        if base not in BASE_MODES:
            raise UsageError(f"base {base!r}: expected one of {', '.join(BASE_MODES)} or six values X..Rz")
        return base, (dict(PAPER_BASE) if base == "paper" else None)
    values = {k: float(v) for k, v in base.items()}
    unknown = sorted(set(values) - set(BASE_NAMES))
    if unknown:
        raise UsageError(f"base values {', '.join(unknown)}: expected {', '.join(BASE_NAMES)}")
    return "given", values


def build_model(
    robot: Robot,
    preset: str | ParameterSet,
    poses: PoseSet,
    base: str | Mapping[str, float] | None = None,
    length: float = DEFAULT_LENGTH,
) -> tuple[CalibrationModel, str, dict[str, float]]:
    """The calibration model for ``poses``: preset, then the nominal base (and tool).

    Args:
        robot: The robot (joints the data lack already held).
        preset: A preset name, a TOML path, or a parameter set.
        poses: The identification poses (their kind chooses the tool parameters).
        base: ``paper`` (eq. (13); the paper preset's default), ``auto`` (registered from
            ``poses``; the default elsewhere) or ``{X, Y, Z, Rx, Ry, Rz}`` [m, rad].
        length: Characteristic length [m/rad].

    Returns:
        The model, the base mode (``paper``, ``auto``, ``given``) and the nominal values that
        replaced the preset's (registered or given).
    """
    name = preset.name if isinstance(preset, ParameterSet) else str(preset)
    mode, given = _base_mode(base, name)
    if isinstance(preset, ParameterSet):
        ps = preset
    else:
        ps = make_preset(str(preset), robot, poses.position_only, given)
    nominal: dict[str, float] = {}
    model = CalibrationModel(robot, ps, length)
    if mode == "auto":
        nominal = register(model, poses)
        log.info(
            "nominal base and tool registered onto the data (%s)",
            ", ".join(f"{n}={nominal[n]:.4g}" for n in BASE_NAMES if n in nominal),
        )
        _log_moved(ps, nominal)
    elif given is not None and name != "paper":
        nominal = {k: v for k, v in given.items() if k in ps.names}
    if nominal:
        model = model.with_parameters(ps.with_nominal(nominal, recenter_bounds=True))
    return model, mode, nominal


def _log_moved(ps: ParameterSet, registered: Mapping[str, float]) -> None:
    """Say how far the registration moved the nominal values the user gave."""
    moved = []
    for name in ps.given:
        if name in registered:
            p = ps[name]
            d = registered[name] - p.nominal
            moved.append(
                f"{name} {p.nominal:.6g} -> {registered[name]:.6g} ({d * 1e3:+.3f} {'mm' if p.unit == 'm' else 'mrad'})"
            )
    if moved:
        log.info("the registration started from the given nominal values and moved %s", "; ".join(moved))


def _preset_source(preset: str | ParameterSet) -> str:
    if isinstance(preset, ParameterSet):
        return preset.name
    return preset if preset in PRESETS else str(Path(preset).resolve())


def _aligned(
    robot: Robot, poses: PoseSet, verify: PoseSet | None, allow_outside_limits: bool
) -> tuple[Robot, PoseSet, PoseSet | None]:
    """The robot with the joints the data lack held, the sets in its joint order, limits checked."""
    if verify is not None:
        if verify.position_only != poses.position_only:
            raise UsageError("the verification poses must have the same kind of measurement (poses or points)")
        if sorted(verify.joint_names) != sorted(poses.joint_names):
            raise DataError(
                f"joint columns {', '.join(verify.joint_names)} differ from the identification poses' "
                f"{', '.join(poses.joint_names)}",
                verify.source,
            )
    robot = robot_for_joints(robot, poses.joint_names, poses.source)
    sets = []
    for s in (poses, verify):
        if s is not None:
            s = s.reordered(robot.joint_names)
            check_limits(robot, s.q, s.where, s.source, allow_outside_limits)
        sets.append(s)
    assert sets[0] is not None
    return robot, sets[0], sets[1]


def run_calibration(
    poses: PoseSet,
    verify: PoseSet | None = None,
    *,
    robot: str | Path | Robot = "linkage",
    frame: str | None = None,
    preset: str | ParameterSet | None = None,
    base: str | Mapping[str, float] | None = None,
    length: float = DEFAULT_LENGTH,
    solver: SolverOptions | None = None,
    analysis: AnalysisOptions | None = None,
    priors: PriorOptions | None = None,
    workspace: WorkspaceOptions | None = None,
    allow_outside_limits: bool = False,
) -> Calibration:
    """Calibrate ``robot`` from ``poses`` (see the module docstring for the steps).

    Args:
        poses: Identification poses (any joint column order; joints they lack are held).
        verify: Verification poses with the same joint columns and kind.
        robot: ``linkage``, ``ur5``, ``panda``, a URDF path or a loaded :class:`Robot`.
        frame: Measured frame (default: the robot's end frame).
        preset: Preset name, TOML path, parameter set or ``auto`` (default: ``paper`` for the
            linkage, ``auto`` otherwise: :mod:`pincal.calibration.selection` compares registration, offsets
            and placements with the workspace prior by cross-validation on ``poses`` and
            calibrates with the one chosen; ``workspace`` then configures that prior).
        base: See :func:`build_model`.
        length: Characteristic length [m/rad].
        solver: Solver options.
        analysis: Identifiability options.
        priors: Gaussian-prior weight.
        workspace: Workspace-prior options (None: no workspace prior).
        allow_outside_limits: Accept joint readings outside the joint limits (logged).

    Raises:
        UsageError: ``verify`` of another kind than ``poses``.
        DataError: Joint columns that are not the robot's, or that differ between the sets;
            joint readings outside the joint limits (unless ``allow_outside_limits``).
    """
    if isinstance(robot, Robot):
        if frame is not None and frame != robot.frame:
            raise UsageError(f"frame {frame!r}: load the robot with it (the robot given measures {robot.frame!r})")
        loaded = robot
        source = robot.name if robot.name in KNOWN_ROBOTS else str(robot.urdf_path)
    else:
        loaded, source = load_robot(robot, frame), robot_source(robot)
    loaded, poses, verify = _aligned(loaded, poses, verify, allow_outside_limits)
    chosen = preset if preset is not None else default_preset(loaded)
    choice = None
    if isinstance(chosen, str) and chosen == "auto":
        from pincal.calibration.selection import choose_preset  # (--preset auto only)

        choice = choose_preset(
            lambda name, data: build_model(loaded, name, data, base, length)[0], poses, workspace, solver
        )
        log.debug("%s", choice.summary())
        chosen = choice.chosen
        workspace = (workspace or WorkspaceOptions()) if choice.regularize == "workspace" else None
    model, mode, nominal = build_model(loaded, chosen, poses, base, length)
    ps = model.parameters
    log.info(
        "calibrating %s (%s preset, %d free parameters) on %d poses",
        loaded.name,
        ps.name,
        len(ps.free_names),
        len(poses),
    )
    result = calibrate(model, poses, verify, solver=solver, analysis=analysis, priors=priors, workspace=workspace)
    setup = Setup(
        robot=source,
        frame=loaded.frame,
        locked=loaded.locked,
        preset=_preset_source(chosen),
        position_only=poses.position_only,
        length=model.length,
        base=mode,
        nominal=nominal,
    )
    return Calibration(setup, model, result, poses, verify, choice)
