"""The whole job: build the design problem from files, choose, order, compare with random sets."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pincal.design.candidates import (
    Validity,
    distinct_candidates,
    draw_candidates,
    exclude_kept,
    tracker_visibility,
    valid_candidates,
)
from pincal.design.criteria import CRITERIA, DEFAULT_NOISE, DesignSpace, Quality, design_space, quality
from pincal.design.kinds import measurement_kind, position_only
from pincal.design.path import order_path, path_length
from pincal.design.search import Selection, random_sets, select
from pincal.exceptions import UsageError
from pincal.io.budget import Estimate, announce
from pincal.io.display import html_repr, short_repr
from pincal.kinds.base import MeasurementKind
from pincal.measurement.config import MeasurementConfig
from pincal.model.calibration_model import CalibrationModel
from pincal.model.configurations import CollisionChecker, ConfigurationSet
from pincal.model.robot import Robot

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class Design:
    """The chosen configurations, in measuring order, and what they are predicted to give.

    Attributes:
        configurations: The chosen configurations, in the order to measure them.
        selection: How they were chosen (indices in search order, criterion history).
        space: The design space (candidates, parameters).
        designed: Predicted quality of the chosen set.
        random: Predicted quality of uniform random sets of the same size from the candidates.
        path: Length of the measuring path [rad or m] (:func:`path_length`).
        path_unordered: Its length in the search order.
        robot: Robot name; ``preset``: the preset's name.
        preset: The preset's name.
    """

    __repr__ = short_repr
    _repr_html_ = html_repr

    configurations: ConfigurationSet
    selection: Selection
    space: DesignSpace
    designed: Quality
    random: tuple[Quality, ...]
    path: float
    path_unordered: float
    robot: str = ""
    preset: str = ""

    @property
    def efficiency(self) -> float | None:
        """Lower bound on the D-efficiency ``(det M / det M*)^(1/p)`` (relaxation bound), or None."""
        b = self.selection.bound
        return None if b is None else float(np.exp((self.designed.objective["D"] - b) / self.space.p))

    def _median(self, values: list[float]) -> float:
        return float(np.median(values)) if values else float("nan")

    def summary(self) -> str:
        """Lines for people: criterion, predicted std and workspace RMS, designed against random."""
        s, sel, ran = self.space, self.selection, self.random
        kept = f" + {s.kept} kept" if s.kept else ""
        bound = f"; D-efficiency >= {self.efficiency:.1%} (relaxation bound)" if self.efficiency is not None else ""
        lines = [
            f"design: {len(self.configurations)} of {len(s.candidates)} candidates{kept}, criterion "
            f"{sel.criterion} ({self.robot}, {self.preset} preset, {s.kind} rows, {s.p} identifiable "
            f"parameters, "
            + (
                "noise of each configuration from the measurement config's model"
                if s.whitened
                else f"noise {s.noise * 1e3:.2f} mm per row"
            )
            + ")",
            f"search: {sel.start} start + {len(sel.history) - 1} exchanges{bound}",
            f"path: {self.path:.2f} (sum of the largest joint move per step), {self.path_unordered:.2f} unordered",
            "",
            f"{'':34}{'designed':>12}{f'random (median of {len(ran)})':>26}",
        ]
        rows = [
            (f"criterion {c} ({_LABEL[c]})", self.designed.objective[c], [x.objective[c] for x in ran])
            for c in CRITERIA
        ]
        rows.append(
            ("predicted workspace RMS [mm]", self.designed.workspace_rms * 1e3, [x.workspace_rms * 1e3 for x in ran])
        )
        rows.append(
            ("predicted workspace max [mm]", self.designed.workspace_max * 1e3, [x.workspace_max * 1e3 for x in ran])
        )
        lines += [f"{name:34}{a:12.4g}{self._median(b):26.4g}" for name, a, b in rows]
        deficient = sum(x.rank < s.p for x in ran)
        if deficient:
            lines.append(f"{deficient} of {len(ran)} random sets do not identify every parameter")
        lines += ["", f"{'predicted std':34}{'designed':>12}{'random':>26}"]
        for i, (name, unit) in enumerate(zip(s.names, s.units, strict=True)):
            label = f"{name} [{'mm' if unit == 'm' else 'mrad'}]"
            b = self._median([x.std[i] * 1e3 for x in ran])
            lines.append(f"{label:34}{self.designed.std[i] * 1e3:12.4g}{b:26.4g}")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """The summary as data (SI units; None for infinite values)."""

        def num(v: float) -> float | None:
            return float(v) if np.isfinite(v) else None

        def q(x: Quality) -> dict:
            return {
                "criteria": {c: num(v) for c, v in x.objective.items()},
                "std": {n: num(v) for n, v in zip(self.space.names, x.std, strict=True)},
                "workspace_rms_m": num(x.workspace_rms),
                "workspace_max_m": num(x.workspace_max),
                "rank": x.rank,
            }

        return {
            "robot": self.robot,
            "preset": self.preset,
            "kind": self.space.kind,
            "criterion": self.selection.criterion,
            "selected": list(self.configurations.labels),
            "candidates": len(self.space.candidates),
            "kept": self.space.kept,
            "noise_m": None if self.space.whitened else self.space.noise,
            "noise_model": "measurement config (per configuration)" if self.space.whitened else "per row",
            "parameters": list(self.space.names),
            "start": self.selection.start,
            "exchanges": len(self.selection.history) - 1,
            "d_efficiency_lower_bound": None if self.efficiency is None else num(self.efficiency),
            "path": self.path,
            "path_unordered": self.path_unordered,
            "designed": q(self.designed),
            "random": [q(x) for x in self.random],
        }


_LABEL = {"D": "log det M", "A": "-tr M^-1", "E": "lambda_min", "I": "-mean pred. var.", "G": "-max pred. var."}


def plan(
    space: DesignSpace,
    k: int,
    criterion: str = "D",
    rng: np.random.Generator | None = None,
    draws: int = 20,
    start: np.ndarray | None = None,
    names: tuple[str, str] = ("", ""),
) -> Design:
    """Choose ``k`` configurations, order them and compare them with random sets of the same size.

    Args:
        space: The design space (:func:`design_space`).
        k: How many configurations to choose.
        criterion: One of :data:`CRITERIA`.
        rng: Random generator of the random sets (default seed 0).
        draws: Number of random sets.
        start: Where the measuring path starts (e.g. the last kept configuration), or None.
        names: Robot and preset names, for the summary.

    Raises:
        UsageError: Unknown criterion, too many or too few configurations.
    """
    sel = select(space, k, criterion)
    rows = space.kept_rows + k * space.rows
    if rows < space.free:
        need = -(-(space.free - space.kept_rows) // space.rows)
        log.warning(
            "%d rows are fewer than the %d free parameters of the preset: pincal calibrate will refuse them; "
            "select at least %d configurations or fix parameters",
            rows,
            space.free,
            need,
        )
    q = space.candidates.q[sel.indices]
    order = order_path(q, start)
    rng = rng if rng is not None else np.random.default_rng(0)
    others = tuple(quality(space, idx) for idx in random_sets(space, k, rng, draws))
    chosen = space.candidates.subset(sel.indices[order])
    return Design(
        configurations=chosen,
        selection=sel,
        space=space,
        designed=quality(space, sel.indices),
        random=others,
        path=path_length(q[order]),
        path_unordered=path_length(q),
        robot=names[0],
        preset=names[1],
    )


@dataclass(frozen=True, eq=False)
class DesignProblem:
    """Everything :func:`plan` needs, built from the command line's inputs.

    Attributes:
        space: The design space.
        model: The calibration model at nominal.
        validity: The checks the candidates passed.
        start: Where the measuring path starts (the last kept configuration, or home).
        robot: Robot name.
        preset: Preset name.
    """

    space: DesignSpace
    model: CalibrationModel
    validity: Validity
    start: np.ndarray
    robot: str
    preset: str


#: Measured cost of a design [s per candidate x residual row x parameter]: on the 2-core machine
#: (docs/benchmarks.md, section 11) the linkage's paper preset (6 rows, 20 free parameters, 10
#: chosen) took 1.0 s for 2,000 candidates, 1.7 s for 8,000 and 28.2 s for 100,000; the UR5's
#: placements (48 free) 1.4 s for 2,000 and 10.3 s for 20,000 with 30 chosen; the linkage with 100
#: chosen 2.2 s for 2,000. The estimate is 1.0-2.4 times those. Each chosen configuration adds
#: 1/:data:`SELECT_SHARE` of it (the greedy start and the exchanges).
SECONDS_PER_UNIT = 2.5e-6
SELECT_SHARE = 45.0
#: Peak memory [bytes per candidate x row x parameter]: the Jacobians and three copies in the relaxation.
BYTES_PER_UNIT = 32


def design_cost(candidates: int, samples: int, rows: int, parameters: int, select: int = 10) -> Estimate:
    """What a design will take: its time and memory from its sizes (:data:`SECONDS_PER_UNIT`, :data:`BYTES_PER_UNIT`).

    Args:
        candidates: Candidate configurations.
        samples: Workspace samples.
        rows: Residual rows per configuration (6 for a pose, 3 for a point).
        parameters: Free parameters.
        select: Configurations chosen.
    """
    unit = rows * parameters
    seconds = SECONDS_PER_UNIT * unit * (candidates * (1.0 + select / SELECT_SHARE) + samples)
    return Estimate(seconds, float(BYTES_PER_UNIT * unit * (candidates + samples)))


def _announce_cost(model: CalibrationModel, kind: MeasurementKind, candidates: int, samples: int, select: int) -> None:
    """Say (or refuse) what the design will take, before drawing anything."""
    try:
        rows = kind.design_block(model, model.robot.neutral()[None]).rows
    except UsageError:
        rows = 6  # (the kind is refused later, with its reason)
    cost = design_cost(candidates, samples, rows, len(model.parameters.free_names), select)
    announce(f"design: {candidates:,} candidates, {samples:,} workspace samples", cost, "--candidates, --samples")


def _pool(
    model: CalibrationModel,
    kind: MeasurementKind,
    validity: Validity,
    candidates: int | None,
    candidates_file: str | Path | None,
    samples: int,
    select: int,
    rng: np.random.Generator,
) -> ConfigurationSet:
    """The candidates, read (repeats and invalid ones dropped) or drawn, their cost said first."""
    from pincal.model.configurations import read_configurations

    if candidates_file is not None:
        given = read_configurations(candidates_file, model.robot.joint_names)
        _announce_cost(model, kind, len(given), samples, select)
        return valid_candidates(distinct_candidates(given), validity)
    _announce_cost(model, kind, int(candidates or 0), samples, select)
    return draw_candidates(validity, int(candidates or 0), rng)


def design_model(robot: Robot, preset: str | None, kind: MeasurementKind) -> CalibrationModel:
    """The calibration model to design on: the preset for the kind, at nominal (the paper's base for the linkage)."""
    from pincal.calibration.pipeline import default_preset
    from pincal.model.paper_data import PAPER_BASE
    from pincal.model.presets import make_preset

    name = preset if preset is not None else default_preset(robot)
    if name == "auto":  # chosen later by the data: design for the richest model it may choose
        name = "placements"
    base = dict(PAPER_BASE) if robot.name == "linkage" else None
    return CalibrationModel(robot, make_preset(name, robot, position_only(kind), base))


def pose_covariance(
    model: CalibrationModel, config: MeasurementConfig, robot: Robot
) -> Callable[[np.ndarray], np.ndarray] | None:
    """``q -> (n, 6, 6)``: the predicted poses' covariance under ``config``'s noise model, or None without one.

    The tools' noise at the nominal model's pose and the encoders' steps through its Jacobian
    (:mod:`pincal.measurement.noise`): the design then prefers configurations measured with less noise.
    """
    from pincal.measurement.noise import encoder_variance, joint_covariance

    tools = config.noise
    if tools is None:
        return None
    var = encoder_variance(config.encoder_steps, robot.joint_names)

    def covariance(q: np.ndarray) -> np.ndarray:
        R, p = model.predict(model.parameters.nominal, q)
        return tools.covariance(R, p) + joint_covariance(robot, q, R, var)

    return covariance


def design_problem(
    *,
    robot: str | Path | Robot = "linkage",
    frame: str | None = None,
    preset: str | None = None,
    kind: MeasurementKind | None = None,
    joints: tuple[str, ...] | None = None,
    candidates: int | None = 1000,
    candidates_file: str | Path | None = None,
    keep_file: str | Path | None = None,
    workspace_file: str | Path | None = None,
    config_file: str | Path | None = None,
    floor: float | None = 0.0,
    samples: int = 1000,
    noise: float = DEFAULT_NOISE,
    rng: np.random.Generator | None = None,
    select: int = 10,
) -> DesignProblem:
    """Robot, held joints, model, candidates (drawn or read, then checked), kept set and workspace.

    Args:
        robot: ``linkage``, ``ur5``, ``panda``, a URDF path or a loaded robot.
        frame: Measured frame (default: the robot's end frame).
        preset: Preset name or TOML (default: ``paper`` for the linkage, ``offsets`` otherwise).
        kind: Measurement kind (default ``pose``).
        joints: Joint columns of the configurations; the robot's other joints are held at
            their neutral value (default: every joint).
        candidates: Number of candidates to draw (ignored with ``candidates_file``).
        candidates_file: Configurations CSV of the candidates (invalid ones are dropped with a note).
        keep_file: Configurations (or pose set) already measured.
        workspace_file: Configurations where the robot will work (default: ``samples`` valid
            draws in the joint limits).
        config_file: Measurement configuration TOML with a ``[tracker]`` section (default: the
            linkage's, for the linkage).
        floor: Floor height [m] for the collision checks, or None.
        samples: Workspace samples drawn without ``workspace_file``.
        noise: Noise of one residual row [m].
        rng: Random generator of the draws (default seed 0).
        select: Configurations to be chosen (for the estimate of the time).

    Raises:
        UsageError, DataError: Bad inputs (each says what would be valid); sizes whose memory
            this machine does not have free (:func:`pincal.io.budget.announce`).
    """
    from pincal.calibration.pipeline import robot_for_joints
    from pincal.measurement.config import default_config_path, load_config
    from pincal.model.configurations import read_configurations
    from pincal.model.robot import load_robot

    kind = kind or measurement_kind("pose")
    rng = rng if rng is not None else np.random.default_rng(0)
    loaded = robot if isinstance(robot, Robot) else load_robot(robot, frame)
    if joints is not None:
        loaded = robot_for_joints(loaded, tuple(joints))
    model = design_model(loaded, preset, kind)
    names = loaded.joint_names
    checker: CollisionChecker | None = CollisionChecker(loaded, floor)
    if checker is not None and not checker.available:
        checker = None
    if config_file is None and loaded.name == "linkage":
        config_file = default_config_path()
    visible = covariance = None
    if config_file is not None:
        config = load_config(config_file)
        visible = tracker_visibility(model, config) if config.tracker is not None else None
        covariance = pose_covariance(model, config, loaded) if kind.name == "pose" else None
    validity = Validity(loaded, checker, visible)
    keep = read_configurations(keep_file, names) if keep_file is not None else None
    samples_drawn = 0 if workspace_file is not None else samples
    pool = _pool(model, kind, validity, candidates, candidates_file, samples_drawn, select, rng)
    pool = exclude_kept(pool, keep)
    if not len(pool):
        raise UsageError("no valid candidate configurations left (see the notes above)")
    if workspace_file is not None:
        work = read_configurations(workspace_file, names).q
    else:
        work = draw_candidates(Validity(loaded, checker), samples, rng).q
    space = design_space(model, kind, pool, work, keep, noise, covariance)
    start = keep.q[-1] if keep is not None else loaded.neutral()
    return DesignProblem(space, model, validity, start, loaded.name, model.parameters.name)


def design_experiment(
    select: int,
    *,
    robot: str | Path | Robot = "linkage",
    criterion: str = "D",
    draws: int = 20,
    seed: int = 0,
    **problem: Any,
) -> Design:
    """Choose ``select`` configurations to measure, in one call (``pincal design``).

    Args:
        select: How many configurations to choose.
        robot: ``linkage``, ``ur5``, ``panda``, a URDF path or a loaded robot.
        criterion: ``D``, ``A``, ``E``, ``I`` or ``G`` (:mod:`pincal.design`).
        draws: Random sets the choice is compared with.
        seed: Seed of the candidates and of the random sets.
        **problem: Further options of :func:`design_problem` (``preset``, ``kind``, ``candidates``,
            ``candidates_file``, ``keep_file``, ``workspace_file``, ``floor``, ...).

    Returns:
        The design: its ``configurations`` (in the order to measure them), ``summary()``.
    """
    p = design_problem(robot=robot, rng=np.random.default_rng(seed), **problem)
    return plan(p.space, select, criterion, np.random.default_rng(seed + 1), draws, p.start, (p.robot, p.preset))
