"""One library call for the whole calibration, from measurements of any kinds: what the CLI, scripts and tests share.

:func:`run_calibration` does, in order:

1. load the robot (``linkage``, ``ur5``, ``panda`` or a URDF) with its measured frame;
2. hold the joints the measurements lack at their neutral value (:func:`robot_for_joints`) and
   check every reading against the joint limits;
3. build the preset for what the kinds see (a tool frame, a tool point or none) and choose it by
   cross-validation with ``preset="auto"`` (the default for robots other than the linkage;
   :mod:`pincal.calibration.selection`);
4. set the calibration up (:func:`pincal.calibration.setup.measurement_setup`): the base frame
   and tool registered onto the data (``base="auto"``), or the paper's base (eq. (13)) or given
   values; each kind's nuisance parameters (planes, markers, cameras) started and polished;
5. calibrate (:func:`pincal.calibrate`) and score the verification sets: pose sets directly
   when the calibration has a base frame, else after registering the base and tool onto them;
   other kinds on the identified objects (per-block RMS in their own unit, and in metres).

It returns a :class:`Calibration`, whose :class:`Setup` records everything needed to rebuild
the model later (robot source, locked joints, measured frame, preset, position-only, the
characteristic length, the base values used and the kinds).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pincal.calibration.identify import block_statistics, calibrate
from pincal.calibration.results import CalibrationResult
from pincal.calibration.setup import (
    MeasurementSetup,
    frames_seen,
    kinds_of,
    measurement_setup,
    registered_errors,
    verification_blocks,
)
from pincal.estimation.options import AnalysisOptions, PriorOptions, SolverOptions, WorkspaceOptions
from pincal.exceptions import DataError, UsageError, did_you_mean
from pincal.io.progress import stage
from pincal.kinds.errors import ErrorStats
from pincal.kinds.pose_set import PoseSet
from pincal.measurement.config import MeasurementConfig
from pincal.measurement.noise import encoder_variance, joint_covariance
from pincal.model.calibration_model import DEFAULT_LENGTH, CalibrationModel
from pincal.model.configurations import check_limits
from pincal.model.paper_data import PAPER_BASE
from pincal.model.parameters import BASE_NAMES, Kind, ParameterSet
from pincal.model.presets import PRESETS, make_preset
from pincal.model.robot import KNOWN_ROBOTS, Robot, default_frame, load_robot

if TYPE_CHECKING:
    from pincal.calibration.selection import PresetChoice
    from pincal.calibration.verdict import Verdict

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
        kinds: The identification measurements' kinds (their nuisance parameters are in the
            result's parameter set, not rebuilt here).
        payload: The point mass added for the gravity torques, ``(mass [kg], centre [m] in the
            measured frame)``, or None (:meth:`pincal.model.robot.Robot.with_payload`).
    """

    robot: str
    frame: str
    locked: tuple[str, ...]
    preset: str
    position_only: bool
    length: float = DEFAULT_LENGTH
    base: str = "auto"
    nominal: dict[str, float] = field(default_factory=dict)
    kinds: tuple[str, ...] = ("pose",)
    payload: tuple[float, tuple[float, float, float]] | None = None

    def robot_model(self) -> Robot:
        """The robot, with the locked joints held (and its payload)."""
        robot = load_robot(self.robot, self.frame)
        robot = robot.with_locked(self.locked) if self.locked else robot
        return robot.with_payload(*self.payload) if self.payload else robot

    def model(self) -> CalibrationModel:
        """The calibration model this setup describes (the robot's parameters; kinds' nuisance aside)."""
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
        measurements: The identification measurements (joint columns in the robot's order).
        verification: The verification measurements.
        choice: The comparison behind ``preset="auto"``, or None.
    """

    setup: Setup
    model: CalibrationModel
    result: CalibrationResult
    measurements: tuple[Any, ...]
    verification: tuple[Any, ...] = ()
    choice: PresetChoice | None = None

    def __repr__(self) -> str:
        return f"Calibration({self.result!r})"

    def _repr_html_(self) -> str:
        """The model choice (``preset="auto"``) and the result (Jupyter)."""
        import html

        verdict = self.verdict()._repr_html_()
        head = f"<pre>{html.escape(self.choice.summary())}</pre>" if self.choice is not None else ""
        return verdict + head + self.result._repr_html_()

    def labels(self) -> dict[str, tuple[str, ...]]:
        """Pose labels of the identification and the first verification pose sets (set name -> labels).

        Several identification pose sets of one kind are scored together
        (:func:`pincal.calibration.identify.statistics`): their labels follow one another, each
        prefixed with its file's name.
        """
        out = {}
        sets = pose_sets_scored(self.measurements)
        if len(sets) > 1:
            out["identification"] = tuple(f"{_name(m)}:{label}" for m in sets for label in m.labels)
        elif sets:
            out["identification"] = tuple(sets[0].labels)
        if self.verify is not None:
            out["verification"] = tuple(self.verify.labels)
        return out

    def verdict(self) -> Verdict:
        """Did it work, where, what next: :meth:`CalibrationResult.verdict` with the poses' labels."""
        return self.result.verdict(self.labels())

    @property
    def poses(self) -> PoseSet | None:
        """The first identification pose set, or None."""
        return next((m for m in self.measurements if isinstance(m, PoseSet)), None)

    @property
    def verify(self) -> PoseSet | None:
        """The first verification pose set, or None."""
        return next((m for m in self.verification if isinstance(m, PoseSet)), None)


def robot_source(spec: str | Path) -> str:
    """A robot name as is, a URDF path resolved (so that a result opens from any folder)."""
    text = str(spec)
    return text if text in KNOWN_ROBOTS else str(Path(text).resolve())


def frame_for_data(robot: Robot, joint_names: Sequence[str]) -> Robot:
    """``robot`` measured at the link of the last joint ``joint_names`` move (logged: which, and why).

    A URDF's last frame is often one the measured joints do not move (TIAGo's ``rgbd_laser_link``,
    on the base): the default measured frame of a robot loaded from a file is the child link of the
    last of the data's joints along the chain (:func:`pincal.model.robot.default_frame`).
    """
    frame, joint = default_frame(robot, joint_names)
    if frame != robot.frame or joint:
        log.info("measured frame %s: the link of %s, the last joint the data move (--frame to choose)", frame, joint)
    return robot.with_frame(frame)


def robot_for_joints(
    robot: Robot, joint_names: tuple[str, ...], source: str | None = None, level: int = logging.INFO
) -> Robot:
    """The robot with the joints that ``joint_names`` lacks held at their neutral value (logged at ``level``).

    A calibration logs them at DEBUG: its start line names them (``_log_start``).

    Raises:
        DataError: A name that is not an independent joint of the robot (both lists named).
    """
    unknown = [j for j in joint_names if j not in robot.joint_names]
    if unknown:
        raise DataError(
            f"joint columns {', '.join(unknown)} are not independent joints of robot {robot.name}"
            f"{did_you_mean(unknown[0], robot.joint_names)} "
            f"(the file has {', '.join(joint_names)}, the robot has {', '.join(robot.joint_names)})",
            source,
        )
    rest = tuple(j for j in robot.joint_names if j not in joint_names)
    if not rest:
        return robot
    log.log(
        level,
        "holding %d joints the pose set lacks at their neutral value (%s%s)",
        len(rest),
        ", ".join(rest[:5]),
        ", ..." if len(rest) > 5 else "",
    )
    return robot.with_locked(rest)


NOISE_MODES = ("auto", "uniform")


def apply_noise(measurements: Sequence[Any], noise: str | MeasurementConfig, robot: Robot) -> list[Any]:
    """The measurements with the pose sets' noise model (``run_calibration``'s ``noise``).

    ``auto``: a pose set's covariance columns; without them, for the linkage, its tracker's
    marker noise through both tools and its encoders' steps (``robot/linkage.toml``'s
    ``[noise]`` and ``[encoders]``), elsewhere every pose alike. ``uniform``: every pose alike
    (positions, rotations times the length), the covariance columns ignored. A measurement
    config (with ``[noise]``): its model for the pose sets without covariances.
    """
    if isinstance(noise, str) and noise not in NOISE_MODES:
        raise UsageError(f"noise {noise!r}: expected one of {', '.join(NOISE_MODES)} or a measurement config")
    if noise == "uniform":
        return [m.with_covariance(None) if isinstance(m, PoseSet) else m for m in measurements]
    if isinstance(noise, str):
        if robot.name != "linkage":
            return list(measurements)
        from pincal.measurement.config import load_config

        noise = load_config()
    return [
        pose_noise(m, noise, robot) if isinstance(m, PoseSet) and m.covariance is None and not m.position_only else m
        for m in measurements
    ]


def pose_noise(poses: PoseSet, config: MeasurementConfig, robot: Robot) -> PoseSet:
    """``poses`` with the covariance of ``config``'s tools and encoders (one reading per pose)."""
    tools = config.noise
    if tools is None:
        raise UsageError(f"{config.source}: no [noise] marker_rms, or no tools 'reference' and 'platform'")
    cov = tools.covariance(poses.rotation, poses.position)
    what = tools.describe()
    steps = config.encoder_steps
    if any(j in steps for j in robot.joint_names) and set(poses.joint_names) == set(robot.joint_names):
        var = encoder_variance(steps, robot.joint_names)
        cov = cov + joint_covariance(robot, poses.reordered(robot.joint_names).q, poses.rotation, var)
        what += ", and the encoders' steps"
    return poses.with_covariance(cov, what)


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


def _tool_kind(measurements: Sequence[Any]) -> bool:
    """Whether the kinds see a tool point at most (the preset is then built position-only)."""
    return frames_seen(kinds_of(measurements))[1] < 6


def build_setup(
    robot: Robot,
    preset: str | ParameterSet,
    measurements: Sequence[Any],
    base: str | Mapping[str, float] | None = None,
    length: float = DEFAULT_LENGTH,
) -> tuple[MeasurementSetup, str]:
    """The calibration's setup for ``measurements``: preset, then the nominal base, tool and nuisance.

    Args:
        robot: The robot (joints the data lack already held).
        preset: A preset name, a TOML path, or a parameter set.
        measurements: The identification measurements (their kinds choose the tool and base).
        base: ``paper`` (eq. (13); the paper preset's default), ``auto`` (registered from the
            data; the default elsewhere) or ``{X, Y, Z, Rx, Ry, Rz}`` [m, rad].
        length: Characteristic length [m/rad].

    Returns:
        The setup (model, blocks, the robot's nominal values that replaced the preset's:
        registered or given) and the base mode (``paper``, ``auto``, ``given``).
    """
    name = preset.name if isinstance(preset, ParameterSet) else str(preset)
    mode, given = _base_mode(base, name)
    if isinstance(preset, ParameterSet):
        ps = preset
    else:
        ps = make_preset(str(preset), robot, _tool_kind(measurements), given)
    fixed: dict[str, float] = {}
    if mode != "auto" and given is not None and name != "paper":
        fixed = {k: v for k, v in given.items() if k in ps.names}
        ps = ps.with_nominal(fixed, recenter_bounds=True)
    setup = measurement_setup(robot, ps, measurements, length, register_frames=mode == "auto")
    if mode == "auto" and setup.nominal:
        log.debug(
            "nominal base and tool registered onto the data (%s)",
            ", ".join(f"{n}={setup.nominal[n]:.4g}" for n in BASE_NAMES if n in setup.nominal),
        )
        _log_moved(ps, setup.nominal)
    return (replace(setup, nominal=fixed) if fixed else setup), mode


def build_model(
    robot: Robot,
    preset: str | ParameterSet,
    poses: Any,
    base: str | Mapping[str, float] | None = None,
    length: float = DEFAULT_LENGTH,
) -> tuple[CalibrationModel, str, dict[str, float]]:
    """:func:`build_setup` for one measurement: ``(model, base mode, nominal values replaced)``."""
    setup, mode = build_setup(robot, preset, [poses], base, length)
    return setup.model, mode, setup.nominal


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
    robot: Robot, measurements: Sequence[Any], verify: Sequence[Any], allow_outside_limits: bool
) -> tuple[Robot, list[Any], list[Any]]:
    """The robot with the joints the data lack held, every set in its joint order, limits checked."""
    first = measurements[0]
    for m in [*measurements[1:], *verify]:
        if sorted(m.joint_names) != sorted(first.joint_names):
            raise DataError(
                f"joint columns {', '.join(m.joint_names)} differ from {first.source or 'the identification'}'s "
                f"{', '.join(first.joint_names)}",
                m.source,
            )
    robot = robot_for_joints(robot, first.joint_names, first.source, logging.DEBUG)
    out: list[list[Any]] = [[], []]
    for k, sets in enumerate((measurements, verify)):
        for m in sets:
            m = m.reordered(robot.joint_names)
            check_limits(robot, m.q, m.where, m.source, allow_outside_limits)
            out[k].append(m)
    return robot, out[0], out[1]


def _robot(robot: str | Path | Robot, frame: str | None) -> tuple[Robot, str]:
    """The robot loaded (or as given) and its source as the result records it."""
    if isinstance(robot, Robot):
        if frame is not None and frame != robot.frame:
            raise UsageError(f"frame {frame!r}: load the robot with it (the robot given measures {robot.frame!r})")
        return robot, robot.name if robot.name in KNOWN_ROBOTS else str(robot.urdf_path)
    return load_robot(robot, frame), robot_source(robot)


def _as_list(data: Any) -> list[Any]:
    if data is None:
        return []
    return list(data) if isinstance(data, (list, tuple)) else [data]


def run_calibration(
    poses: Any,
    verify: Any = None,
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
    noise: str | MeasurementConfig = "auto",
    payload: tuple[float, Sequence[float]] | None = None,
    geometry_only: bool = False,
) -> Calibration:
    """Calibrate ``robot`` from measurements of any kinds (see the module docstring for the steps).

    Args:
        poses: The identification measurements: a pose set, a kind's observations, or a list of
            them (any joint column order; joints they lack are held).
        verify: Verification measurements (a pose set, observations of the identification's
            objects, or a list), with the same joint columns.
        robot: ``linkage``, ``ur5``, ``panda``, a URDF path or a loaded :class:`Robot`.
        frame: Measured frame (default: the robot's end frame).
        preset: Preset name, TOML path, parameter set or ``auto`` (default: ``paper`` for the
            linkage, ``auto`` otherwise: :mod:`pincal.calibration.selection` compares
            registration, offsets and placements with the workspace prior by cross-validation
            on the identification data and calibrates with the one chosen; ``workspace`` then
            configures that prior).
        base: See :func:`build_setup`.
        length: Characteristic length [m/rad].
        solver: Solver options.
        analysis: Identifiability options.
        priors: Gaussian-prior weight.
        workspace: Workspace-prior options (None: no workspace prior).
        allow_outside_limits: Accept joint readings outside the joint limits (logged).
        noise: The pose sets' noise model: ``auto``, ``uniform`` or a
            :class:`~pincal.measurement.config.MeasurementConfig` (:func:`apply_noise`).
        payload: ``(mass [kg], centre [m] in the measured frame)`` added to the gravity torques
            the joint compliances multiply (:meth:`~pincal.model.robot.Robot.with_payload`).
        geometry_only: With ``preset="auto"``, leave ``compliance`` out of the candidates: the
            outputs asked for (a URDF, a delta) hold geometry only.

    Raises:
        UsageError: No measurements.
        DataError: Joint columns that are not the robot's, or that differ between the sets;
            joint readings outside the joint limits (unless ``allow_outside_limits``).
    """
    loaded, source, measurements, checks = _inputs(poses, verify, robot, frame, allow_outside_limits, noise)
    loaded = loaded.with_payload(*payload) if payload else loaded
    chosen = preset if preset is not None else default_preset(loaded)
    choice = None
    if isinstance(chosen, str) and chosen == "auto":
        choice = _auto(loaded, measurements, base, length, workspace, solver, geometry_only)
        chosen = choice.chosen
        workspace = (workspace or WorkspaceOptions()) if choice.regularize == "workspace" else None
    with stage("calibrate: registering the base and tool"):
        setup, mode = build_setup(loaded, chosen, measurements, base, length)
    model = setup.model
    _log_start(loaded, setup, measurements, choice, workspace is not None, mode)
    with stage("calibrate"):
        result = _calibrate(setup, checks, solver, analysis, priors, workspace)
    record = Setup(
        robot=source,
        frame=loaded.frame,
        locked=loaded.locked,
        preset=_preset_source(chosen),
        position_only=_tool_kind(measurements),
        length=model.length,
        base=mode,
        nominal=setup.nominal,
        kinds=setup.kinds,
        payload=loaded.payload,
    )
    return Calibration(record, model, result, tuple(measurements), tuple(checks), choice)


def _inputs(
    poses: Any, verify: Any, robot: str | Path | Robot, frame: str | None, outside: bool, noise: str | MeasurementConfig
) -> tuple[Robot, str, list[Any], list[Any]]:
    """The robot (at the data's frame by default), its source, the measurements aligned on it with their noise."""
    measurements = _as_list(poses)
    if not measurements:
        raise UsageError("no measurements: give a pose set or a measurement file of any kind")
    loaded, source = _robot(robot, frame)
    if frame is None and not isinstance(robot, Robot) and str(robot) not in KNOWN_ROBOTS:
        loaded = frame_for_data(loaded, measurements[0].joint_names)
    loaded, measurements, checks = _aligned(loaded, measurements, _as_list(verify), outside)
    return loaded, source, apply_noise(measurements, noise, loaded), list(checks)


def _auto(
    robot: Robot,
    measurements: Sequence[Any],
    base: str | Mapping[str, float] | None,
    length: float,
    workspace: WorkspaceOptions | None,
    solver: SolverOptions | None,
    geometry_only: bool,
) -> PresetChoice:
    """``--preset auto``'s comparison (:func:`pincal.calibration.selection.choose_preset`)."""
    from pincal.calibration.selection import choose_preset  # (--preset auto only)

    choice = choose_preset(
        lambda name, data: build_setup(robot, name, data, base, length)[0],
        measurements,
        workspace,
        solver,
        geometry_only=geometry_only,
    )
    log.debug("%s", choice.summary())
    return choice


def _name(m: Any) -> str:
    return Path(m.source).name if m.source else m.kind


def pose_sets_scored(measurements: Sequence[Any]) -> list[PoseSet]:
    """The identification pose sets the identification errors cover: all of the first one's kind."""
    sets = [m for m in measurements if isinstance(m, PoseSet)]
    return [m for m in sets if m.position_only == sets[0].position_only] if sets else []


def _log_start(
    robot: Robot,
    setup: MeasurementSetup,
    measurements: Sequence[Any],
    choice: PresetChoice | None,
    prior: bool,
    mode: str,
) -> None:
    """One line: what is calibrated, with which model (and how it was chosen), on what data."""
    ps = setup.model.parameters
    what = ", ".join(
        f"{len(m)} {m.kind} observations" if not isinstance(m, PoseSet) else f"{len(m)} poses" for m in measurements
    )
    if len(measurements) > 1:  # which file is which
        what = ", ".join(
            f"{len(m)} {'poses' if isinstance(m, PoseSet) else m.kind + ' observations'} ({_name(m)})"
            for m in measurements
        )
    how = f"{ps.name} preset"
    if choice is not None:
        how = f"{choice.chosen}{' + workspace prior' if prior else ''}, " + (
            "chosen by cross-validation" if choice.cross_validated else "too few configurations to cross-validate"
        )
    first = "; base and tool registered onto the data first" if mode == "auto" and setup.nominal else ""
    held = robot.locked
    if held:  # one line for what is calibrated and what is not moved (the joints the data lack)
        names = ", ".join(held[:3]) + (", ..." if len(held) > 3 else "")
        first += f"; {len(held)} joint{'s' if len(held) != 1 else ''} held at their neutral value ({names})"
    log.info("calibrating %s (%s, %d free parameters) on %s%s", robot.name, how, len(ps.free_names), what, first)


def _calibrate(
    setup: MeasurementSetup,
    verify: Sequence[Any],
    solver: SolverOptions | None,
    analysis: AnalysisOptions | None,
    priors: PriorOptions | None,
    workspace: WorkspaceOptions | None,
) -> CalibrationResult:
    """:func:`pincal.calibrate` on the setup's blocks, and the verification sets scored (module docstring, 5)."""
    model = setup.model
    poses = [v for v in verify if isinstance(v, PoseSet)]
    others = [v for v in verify if not isinstance(v, PoseSet)]
    has_base = any(p.kind == Kind.BASE for p in model.parameters)
    direct = poses[0] if poses and has_base else None
    options = {"solver": solver, "analysis": analysis, "priors": priors, "workspace": workspace}
    result = calibrate(model, list(setup.blocks), direct, **options)  # type: ignore[arg-type]
    if setup.notes:  # (what the setup assumed: in the result's notes too)
        result = replace(result, warnings=(*result.warnings, *setup.notes))
    if not (others or (poses and not has_base)):
        return result
    checking = verification_blocks(model, others)
    stats = block_statistics(checking, result.nominal, result.values)
    verification = result.verification
    if verification is None and checking:  # in metres, as the identification of such kinds
        verification = tuple(  # type: ignore[assignment]
            ErrorStats(np.concatenate([b.error_stats(t).translation for b in checking]), None, what="observations")
            for t in (result.nominal, result.values)
        )
    notes = result.warnings
    if poses and not has_base:
        # the kinds see no tracker frame: base and tool registered onto the poses; with no tool
        # frame seen (a point, markers), only the positions are scored
        check = (
            poses[0]
            if frames_seen(kinds_of(setup.blocks_data))[1] == 6
            else replace(poses[0], quaternion=None, covariance=None)
        )
        verification = (registered_errors(model, result.nominal, check), registered_errors(model, result.values, check))
        what = "poses" if check.quaternion is not None else "positions of the poses"
        notes = (*notes, f"verification {what} scored after registering the base and tool onto them")
    return replace(result, verification=verification, blocks=result.blocks + stats, warnings=notes)
