"""Compensation: corrected commands for a controller that keeps its nominal kinematics.

Most controllers cannot load a calibrated URDF; a calibration pays off on them only if the
commands they receive are corrected (what commercial calibration tools call "filtering" a
program). Two kinds of program:

* **joint configurations** ``q`` that the user commands with the nominal model. What the user
  meant is the nominal pose of the measured frame in the measurement frame,
  ``T_t = T_ref_ee(theta_nominal, q)`` (:meth:`CalibrationModel.predict`); the corrected
  configuration ``q'`` solves ``T_ref_ee(theta_calibrated, q') = T_t`` as closely as the robot
  allows, from ``q``.
* **Cartesian targets** ``T_t`` of the measured frame in ``ref``. The nominal solution is the
  configuration the controller's nominal model gives for ``T_t``; the corrected ``q'`` reaches
  ``T_t`` under the calibrated model, from it; the *filtered* target is the pose that the
  nominal model maps to ``q'``, ``T_ref_ee(theta_nominal, q')``: sent to a controller that only
  accepts Cartesian targets, its own nominal inverse kinematics returns ``q'``.

Both solve the inverse kinematics of :mod:`pincal.compensation.inverse_kinematics` (least squares on the
identification's residual, rotation weighted by the calibration's characteristic length
``L``, inside the joint limits). Because ``ref`` is the reference, a corrected base frame
``T_base_ref`` is compensated too: the tool goes where the nominal model put it relative to
``ref`` (the workcell), not relative to the robot's base.

A calibration with joint compliances (``--preset compliance``) is compensated too: the
geometry's inverse kinematics gives where the joints must be, and
:mod:`pincal.compensation.compliance` the commands whose sag under gravity lands there.

Status of each target (``STATUSES``): ``ok`` when the remaining error is within the
tolerances (default 0.1 mm and 1 mrad: with ``L = 0.1 m`` the same weight in the residual) and
the command is inside the joint limits; otherwise the target is reported, never returned as if
reached. A robot with fewer degrees of freedom than the target (the linkage: 4 joints, a 6-D
pose) reaches the least-squares closest pose; when that is farther than the tolerances the
target is ``not_reached`` (``position_only`` asks for the position alone).
"""

from __future__ import annotations

import copy
import io
import logging
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol

import numpy as np

from pincal.compensation.batch import BatchSolution, limits_batch, solve_batch
from pincal.compensation.compliance import commands, compliances_of, geometry_only, sag
from pincal.compensation.inverse_kinematics import MAX_ITERATIONS, IKSolution, InverseKinematics
from pincal.compensation.targets import TargetSet, read_targets
from pincal.exceptions import DataError, UsageError
from pincal.geometry.rigid import matrix_to_quat
from pincal.io.text import CsvWriter, csv_cell
from pincal.kinds.pose_set import PoseSet
from pincal.model.calibration_model import CalibrationModel
from pincal.model.configurations import COMPENSATION_COLUMNS, ConfigurationSet, read_configurations
from pincal.model.robot import Robot

log = logging.getLogger(__name__)

#: What each status means.
STATUSES = {
    "ok": "reached within the tolerances, inside the joint limits",
    "not_reached": "the closest pose the robot can take is farther than the tolerances",
    "at_limit": "farther than the tolerances with a joint on its limit: the target needs a configuration outside",
    "outside_limits": "the given configuration is outside the joint limits (the command itself is invalid)",
}
#: Default tolerance on the remaining position error [m].
POSITION_TOLERANCE = 1e-4
#: Default tolerance on the remaining rotation error [rad].
ROTATION_TOLERANCE = 1e-3
#: Extra starts of the nominal inverse kinematics of a Cartesian target without a given start.
RESTARTS = 8
#: Solves of a target stopped at a limit, within the limits moved by its sag (compliances), at most.
SAG_PASSES = 8
#: Failed targets named one by one in the log (the rest are counted).
LOGGED_FAILURES = 10
#: A revolute command beyond this [rad] (2 pi and a margin) looks like degrees.
DEGREES_HINT = 6.3
#: Extra columns of the output after the joints (DESIGN, "Compensation"), then the filtered target.
ERROR_COLUMNS, FILTERED_COLUMNS = COMPENSATION_COLUMNS[:4], COMPENSATION_COLUMNS[4:]


class Calibrated(Protocol):
    """What compensation needs of a calibration (a ``CalibrationResult`` or a loaded result JSON)."""

    @property
    def model(self) -> CalibrationModel: ...  # noqa: D102

    @property
    def nominal(self) -> np.ndarray: ...  # noqa: D102

    @property
    def values(self) -> np.ndarray: ...  # noqa: D102


@dataclass(frozen=True, eq=False)
class Compensation:
    """Corrected commands, one per target, in the order given.

    Attributes:
        mode: ``joints`` (configurations given) or ``poses`` (Cartesian targets given).
        joint_names: The robot's independent joints, in column order.
        labels: The targets' labels (the input's ``config`` column).
        q: Corrected configurations, shape ``(n, nq)`` [rad or m].
        start: Nominal solutions the solves started from (``joints``: the given
            configurations), shape ``(n, nq)``.
        position_error: Remaining ``|p_t - p(q)|`` under the calibrated model, shape ``(n,)`` [m].
        rotation_error: Remaining ``|log3(R(q)^T R_t)|``, shape ``(n,)`` [rad], or None
            (position only).
        iterations: Damped least-squares steps of each corrected solve, shape ``(n,)``.
        status: One of :data:`STATUSES` per target.
        notes: Why a target failed (joints on or beyond a limit), ``""`` when it did not.
        target_position: Target positions ``p_ref_ee``, shape ``(n, 3)`` [m].
        target_rotation: Target rotations, shape ``(n, 3, 3)``, or None (position only).
        filtered_position: ``poses``: filtered target positions, shape ``(n, 3)`` [m]; else None.
        filtered_rotation: ``poses`` with orientations: filtered rotations ``(n, 3, 3)``; else None.
        position_tolerance: Tolerance on the position error [m].
        rotation_tolerance: Tolerance on the rotation error [rad].
    """

    mode: str
    joint_names: tuple[str, ...]
    labels: tuple[str, ...]
    q: np.ndarray
    start: np.ndarray
    position_error: np.ndarray
    rotation_error: np.ndarray | None
    iterations: np.ndarray
    status: tuple[str, ...]
    notes: tuple[str, ...]
    target_position: np.ndarray
    target_rotation: np.ndarray | None
    filtered_position: np.ndarray | None = None
    filtered_rotation: np.ndarray | None = None
    position_tolerance: float = POSITION_TOLERANCE
    rotation_tolerance: float = ROTATION_TOLERANCE

    def __post_init__(self) -> None:
        for name in (
            "q",
            "start",
            "position_error",
            "rotation_error",
            "iterations",
            "target_position",
            "target_rotation",
            "filtered_position",
            "filtered_rotation",
        ):
            value = getattr(self, name)
            if value is not None:
                arr = np.array(value)
                arr.setflags(write=False)
                object.__setattr__(self, name, arr)

    def __len__(self) -> int:
        return len(self.labels)

    def __repr__(self) -> str:
        return f"Compensation({len(self)} {self.mode} targets, {len(self.failed)} failed)"

    @property
    def failed(self) -> tuple[str, ...]:
        """Labels of the targets whose status is not ``ok``."""
        return tuple(label for label, s in zip(self.labels, self.status, strict=True) if s != "ok")

    @property
    def configurations(self) -> ConfigurationSet:
        """The corrected configurations as a configuration set (same labels, same order)."""
        return ConfigurationSet(self.joint_names, self.labels, self.q)

    def summary(self) -> str:
        """Counts per status and the remaining errors, in a few lines (mm, mrad)."""
        counts = {s: self.status.count(s) for s in STATUSES if s in self.status}
        lines = [
            f"compensated {len(self)} {'configuration' if self.mode == 'joints' else 'Cartesian target'}"
            + ("s: " if len(self) != 1 else ": ")
            + ", ".join(f"{k} {s}" for s, k in counts.items())
            + f" (tolerances {self.position_tolerance * 1e3:g} mm, {self.rotation_tolerance * 1e3:g} mrad)"
        ]
        pe = self.position_error * 1e3
        text = f"remaining position error median {np.median(pe):.4f} mm, max {pe.max():.4f} mm"
        if self.rotation_error is not None:
            re = self.rotation_error * 1e3
            text += f"; rotation median {np.median(re):.4f} mrad, max {re.max():.4f} mrad"
        lines.append(text + f"; at most {int(self.iterations.max())} iterations")
        if self.failed:
            shown = ", ".join(self.failed[:LOGGED_FAILURES])
            more = f" and {len(self.failed) - LOGGED_FAILURES} more" if len(self.failed) > LOGGED_FAILURES else ""
            lines.append(f"not reached: {shown}{more} (see the status column)")
        return "\n".join(lines)


def _check_tolerance(value: float, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0 or not math.isfinite(value):
        raise UsageError(f"{what} tolerance must be a finite number > 0, got {value!r}")
    return float(value)


def _calibration(result: Calibrated | str | Path) -> Calibrated:
    if isinstance(result, (str, Path)):
        from pincal.calibration.result_file import load_result

        return load_result(result)
    for name in ("model", "nominal", "values"):
        if not hasattr(result, name):
            raise UsageError(
                f"compensate needs a calibration result (pincal.calibrate, load_result or a result JSON path); "
                f"got {type(result).__name__} without .{name}"
            )
    return result


def _configurations(configurations: ConfigurationSet | np.ndarray | str | Path, robot: Robot) -> ConfigurationSet:
    """The given configurations with the robot's joint columns, in its order."""
    if isinstance(configurations, (str, Path)):
        return read_configurations(configurations, robot.joint_names)
    if not isinstance(configurations, ConfigurationSet):
        q = np.atleast_2d(np.asarray(configurations, dtype=float))
        if q.ndim != 2 or q.shape[1] != robot.nq:
            joints = ", ".join(robot.joint_names)
            raise DataError(f"configurations have shape {q.shape}, expected (n, {robot.nq}) for joints {joints}")
        return ConfigurationSet.of(robot.joint_names, q)
    missing = [j for j in robot.joint_names if j not in configurations.joint_names]
    if missing:
        raise DataError(
            f"configurations lack the joints {', '.join(missing)} of robot {robot.name}; "
            f"they have {', '.join(configurations.joint_names)}",
            configurations.source,
        )
    idx = [configurations.joint_names.index(j) for j in robot.joint_names]
    return ConfigurationSet(robot.joint_names, configurations.labels, configurations.q[:, idx], configurations.source)


def _commands(configurations: ConfigurationSet | np.ndarray | str | Path, robot: Robot) -> ConfigurationSet:
    """:func:`_configurations`, and a warning when they look like degrees (:func:`_say_degrees`)."""
    cs = _configurations(configurations, robot)
    _say_degrees(robot, np.asarray(cs.q), cs.source)
    return cs


def _targets(poses: object) -> TargetSet:
    if isinstance(poses, (str, Path)):
        return read_targets(poses)
    if isinstance(poses, PoseSet):
        return TargetSet.from_pose_set(poses)
    if not isinstance(poses, TargetSet):
        raise UsageError(f"poses must be a TargetSet, a PoseSet or a targets CSV path; got {type(poses).__name__}")
    return poses


def _seeds(targets: TargetSet, robot: Robot) -> np.ndarray | None:
    """The targets' starting configurations in the robot's joint order, or None."""
    if targets.seeds is None:
        return None
    missing = [j for j in robot.joint_names if j not in targets.joint_names]
    unknown = [j for j in targets.joint_names if j not in robot.joint_names]
    if missing or unknown:
        raise DataError(
            f"target columns {', '.join(targets.joint_names)} are not the joints of robot {robot.name} "
            f"({', '.join(robot.joint_names)}); give all of them, or none, beside config,x,y,z[,qx,qy,qz,qw]",
            targets.source,
        )
    return targets.seeds[:, [targets.joint_names.index(j) for j in robot.joint_names]]


def _cost(sol: IKSolution, length: float) -> float:
    return sol.position_error**2 + (length * (sol.rotation_error or 0.0)) ** 2


def _nominal_solutions(
    ik: InverseKinematics, targets: TargetSet, rotation: np.ndarray | None, tol: tuple[float, float]
) -> np.ndarray:
    """The nominal model's configuration for each target: what the uncompensated controller commands.

    Each solve starts from the target's given configuration (then they are solved together,
    :func:`pincal.compensation.batch.solve_batch`), else from the previous target's solution (a
    program moves on: one after the other), the first from the middle of the joint limits; without
    a given start, a solve that misses the tolerances is restarted from up to ``RESTARTS`` seeded
    configurations inside the limits: the first within the tolerances, else the closest, is kept.
    """
    seeds = _seeds(targets, ik.robot)
    if seeds is not None:  # independent solves from the given starts (no restarts): all at once
        return solve_batch(ik, seeds, targets.position, rotation).q
    rng = np.random.default_rng(0)
    lo = np.where(np.isfinite(ik.lower), ik.lower, -math.pi)
    hi = np.where(np.isfinite(ik.upper), ik.upper, math.pi)
    previous = 0.5 * (lo + hi)
    out = np.empty((len(targets), ik.robot.nq))
    for i in range(len(targets)):
        R = None if rotation is None else rotation[i]
        start = previous if seeds is None else seeds[i]
        best = ik.solve(start, targets.position[i], R)
        if seeds is None and not best.within(*tol):
            for q0 in rng.uniform(lo, hi, size=(RESTARTS, lo.size)):
                sol = ik.solve(q0, targets.position[i], R)
                if _cost(sol, ik.length) < _cost(best, ik.length):
                    best = sol
                if best.within(*tol):
                    break
        out[i] = previous = best.q
    return out


def _status(sols: BatchSolution, k: int, outside: tuple[str, ...], within: bool, deficit: str = "") -> tuple[str, str]:
    """Status and note of corrected command ``k`` (see :data:`STATUSES`); ``deficit`` explains a closest pose."""
    if outside:
        return "outside_limits", "; ".join(outside)
    if within:
        return "ok", ""
    if sols.at_limit[k]:
        return "at_limit", "; ".join(sols.at_limit[k])
    if not sols.converged[k]:
        return "not_reached", "the solver did not converge"
    if sols.singular[k]:
        return (
            "not_reached",
            "near-singular configuration: not reachable near this command (workspace edge or a singularity)",
        )
    return "not_reached", deficit


def _log_failures(comp: Compensation) -> None:
    failed = [i for i, s in enumerate(comp.status) if s != "ok"]
    for i in failed[:LOGGED_FAILURES]:
        rot = "" if comp.rotation_error is None else f", {comp.rotation_error[i] * 1e3:.3f} mrad"
        note = f" ({comp.notes[i]})" if comp.notes[i] else ""
        log.warning(
            "target %d (%s): %s: %.4f mm%s from the target%s",
            i + 1,
            comp.labels[i],
            comp.status[i],
            comp.position_error[i] * 1e3,
            rot,
            note,
        )
    if len(failed) > LOGGED_FAILURES:
        log.warning("... and %d more targets not reached (see the status column)", len(failed) - LOGGED_FAILURES)


def compensate(
    result: Calibrated | str | Path,
    configurations: ConfigurationSet | np.ndarray | str | Path | None = None,
    poses: TargetSet | PoseSet | str | Path | None = None,
    *,
    position_only: bool = False,
    position_tolerance: float = POSITION_TOLERANCE,
    rotation_tolerance: float = ROTATION_TOLERANCE,
    max_iterations: int = MAX_ITERATIONS,
) -> Compensation:
    """Corrected commands for a controller with the nominal kinematics (see the module docstring).

    Args:
        result: The calibration: a ``CalibrationResult``, a loaded result
            (:func:`pincal.calibration.result_file.load_result`) or the path of a result JSON.
        configurations: Joint configurations commanded with the nominal model: a configuration
            set, an array ``(n, nq)`` in the robot's joint order, or a configurations CSV.
        poses: Cartesian targets of the measured frame in ``ref``: a target set, a pose set (its
            measurements are the targets, its joint readings their starts) or a targets CSV.
        position_only: Match the position of the measured frame only (orientations ignored).
        position_tolerance: A target is reached when the remaining position error is at most
            this [m] ...
        rotation_tolerance: ... and the remaining rotation error at most this [rad].
        max_iterations: Solver iterations per target.

    Returns:
        The corrected commands, their remaining errors and a status per target. Targets not
        reached are also logged (at WARNING, the first ``LOGGED_FAILURES`` by name).

    Raises:
        UsageError: Neither or both of ``configurations`` and ``poses``; a tolerance <= 0.
        DataError: Configurations or targets that do not fit the result's robot.
    """
    if (configurations is None) == (poses is None):
        raise UsageError("give either configurations (joints) or poses (Cartesian targets), not both or neither")
    tol = (_check_tolerance(position_tolerance, "position"), _check_tolerance(rotation_tolerance, "rotation"))
    calib = _calibration(result)
    model, position_only = calib.model, position_only or _points_only(calib)
    nominal = InverseKinematics(model, calib.nominal, max_iterations)
    calibrated = InverseKinematics(model, geometry_only(model, calib.values), max_iterations)  # (sag: after)
    robot = model.robot
    R_t: np.ndarray | None
    if configurations is not None:
        cs = _commands(configurations, robot)
        labels, start = cs.labels, np.array(cs.q)
        R_t, p_t = nominal.poses(start)
        outside = list(limits_batch(nominal, start, outside=True))
    else:
        targets = _targets(poses)
        labels, p_t, R_t = targets.labels, np.array(targets.position), targets.rotation
        start = _nominal_solutions(nominal, targets, None if position_only else R_t, tol)
        outside = [() for _ in labels]
    aim = None if position_only else R_t
    sols = solve_batch(calibrated, start, p_t, aim)  # every target at once: the loop's answers
    sols, q, settled = _with_sag(calib, calibrated, sols, p_t, aim)
    deficit = "" if aim is None or robot.nq >= 6 else f"closest pose: {robot.nq} joints cannot set a 6-D pose"
    within = sols.within(*tol)
    status, notes = zip(*(_status(sols, k, o, bool(within[k]), deficit) for k, o in enumerate(outside)), strict=True)
    status, notes = _sag_limits(calibrated, q, settled, status, notes)
    filtered = None if configurations is not None else nominal.poses(q)
    comp = Compensation(
        mode="joints" if configurations is not None else "poses",
        joint_names=robot.joint_names,
        labels=tuple(labels),
        q=q,
        start=start,
        position_error=sols.position_error,
        rotation_error=sols.rotation_error,
        iterations=sols.iterations,
        status=tuple(status),
        notes=tuple(notes),
        target_position=p_t,
        target_rotation=R_t,
        filtered_position=None if filtered is None else filtered[1],
        filtered_rotation=None if filtered is None or R_t is None else filtered[0],
        position_tolerance=tol[0],
        rotation_tolerance=tol[1],
    )
    _log_failures(comp)
    return comp


def _say_degrees(robot: Robot, q: np.ndarray, source: str | None) -> None:
    """A warning when a revolute joint's command is beyond 2 pi: the file is most likely in degrees."""
    shortname = [robot.model.joints[robot.model.getJointId(j)].shortname() for j in robot.joint_names]
    revolute = [k for k, name in enumerate(shortname) if name.startswith("JointModelR")]
    if not revolute or not len(q):
        return
    big = np.abs(q[:, revolute]) > DEGREES_HINT
    if big.any():
        row, col = np.argwhere(big)[0]
        joint = robot.joint_names[revolute[col]]
        log.warning(
            "%sconfiguration %d, joint %s: %.6g rad; %d commands are beyond 2 pi: they look like degrees "
            "(the joint columns are in radians, metres for prismatic joints)",
            f"{source}: " if source else "",
            row + 1,
            joint,
            q[row, revolute[col]],
            int(big.sum()),
        )


def _points_only(calib: Calibrated) -> bool:
    """Whether the calibration saw positions only (points): its rotations are not calibrated, so not matched."""
    ident = getattr(calib, "identification", None)
    points = ident is not None and ident[1].rotation is None
    if points:
        log.info("the calibration measured positions only: the targets' positions are matched, not their rotations")
    return points


def _with_sag(
    calib: Calibrated, ik: InverseKinematics, sols: BatchSolution, p_t: np.ndarray, R_t: np.ndarray | None
) -> tuple[BatchSolution, np.ndarray, np.ndarray]:
    """The commands whose sag under gravity lands on the geometry's solutions; each settled or not.

    The joint limits bound the commands, not where the joints sit: a solve stopped at a limit is
    solved again within the limits moved by its sag, until that sag settles (it changes with the
    command; :data:`SAG_PASSES` at most). Without compliances: the solutions themselves.
    """
    q = sols.q.reshape(len(sols.q), -1)
    sagging = compliances_of(calib.model, calib.values)
    if not len(sagging):
        return sols, q, np.ones(len(q), dtype=bool)
    q, settled = commands(calib.model, sagging, q)
    stopped = [k for k, joints in enumerate(sols.at_limit) if joints]
    if not stopped:
        return sols, q, settled
    fields = {
        name: np.array(getattr(sols, name), copy=True)
        for name in ("q", "position_error", "rotation_error", "iterations", "converged", "singular")
        if getattr(sols, name) is not None
    }
    at_limit = list(sols.at_limit)
    moved = copy.copy(ik)
    for k in stopped:
        shift = np.zeros(q.shape[1])
        for _ in range(SAG_PASSES):
            previous, shift = shift, sag(calib.model, sagging, q[k : k + 1])[0]
            moved.lower, moved.upper = ik.lower - shift, ik.upper - shift
            sol = moved.solve(fields["q"][k], p_t[k], None if R_t is None else R_t[k])
            fields["q"][k] = sol.q
            q[k : k + 1], settled[k : k + 1] = commands(calib.model, sagging, sol.q[None, :])
            if np.abs(shift - previous).max() <= 1e-12:
                break
        # the last pass's sag is a hair from the one before: the command on its limit, its error there
        q[k] = np.clip(q[k], ik.lower, ik.upper)
        fields["q"][k] = q[k] - sag(calib.model, sagging, q[k : k + 1])[0]
        r, _ = ik.residual(fields["q"][k], p_t[k], None if R_t is None else R_t[k], jacobian=False)
        fields["position_error"][k], fields["iterations"][k] = float(np.linalg.norm(r[:3])), sol.iterations
        fields["converged"][k], fields["singular"][k] = sol.converged, sol.singular
        if R_t is not None:
            fields["rotation_error"][k] = float(np.linalg.norm(r[3:])) / ik.length
        at_limit[k] = ik.limits(q[k])
    return replace(sols, at_limit=tuple(at_limit), **fields), q, settled


def _sag_limits(
    ik: InverseKinematics, q: np.ndarray, settled: np.ndarray, status: tuple[str, ...], notes: tuple[str, ...]
) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Targets whose sag-corrected command leaves the joint limits are ``at_limit``; unsettled ones ``not_reached``."""
    beyond = limits_batch(ik, q, outside=True)
    out_s, out_n = list(status), list(notes)
    for k, joints in enumerate(beyond):
        if not settled[k]:
            out_s[k] = "not_reached"
            out_n[k] = "the command that makes up for the sag under gravity did not settle (compliances too large?)"
        elif joints and out_s[k] == "ok":
            out_s[k] = "at_limit"
            out_n[k] = f"the command that makes up for the sag under gravity is outside the limits: {', '.join(joints)}"
    return tuple(out_s), tuple(out_n)


def compensation_csv(comp: Compensation) -> str:
    """The output CSV (DESIGN): the configurations CSV with the error columns (and the filtered target).

    ``config,<joints>,position_error_m,rotation_error_rad,iterations,status`` then, for
    Cartesian targets, ``fx,fy,fz`` and, when the targets have orientations, ``fqx,fqy,fqz,fqw``.
    ``rotation_error_rad`` is empty for position-only targets. Full precision.
    """
    fh = io.StringIO()
    w = CsvWriter(fh)
    header = ["config", *comp.joint_names, *ERROR_COLUMNS]
    quat = None
    if comp.filtered_position is not None:
        header += FILTERED_COLUMNS[:3]
        if comp.filtered_rotation is not None:
            header += FILTERED_COLUMNS[3:]
            quat = matrix_to_quat(comp.filtered_rotation)
    w.writerow(header)
    # the numbers as the csv module writes them (repr), a row joined at once
    n = len(comp)
    rot = [""] * n if comp.rotation_error is None else list(map(repr, comp.rotation_error.tolist()))
    extra = [""] * n
    if comp.filtered_position is not None:
        cols = [comp.filtered_position] + ([quat] if quat is not None else [])
        extra = ["," + ",".join(map(repr, row)) for row in np.hstack(cols).tolist()]
    nq = comp.q.shape[1]
    numbers = list(map(repr, comp.q.ravel().tolist()))
    q_text = [",".join(numbers[i : i + nq]) for i in range(0, n * nq, nq)]
    pos = list(map(repr, comp.position_error.tolist()))
    its = list(map(str, comp.iterations.tolist()))
    labels = map(csv_cell, comp.labels)
    fh.write("".join(
        f"{label},{qs},{p},{r},{k},{st}{ex}\n"
        for label, qs, p, r, k, st, ex in zip(labels, q_text, pos, rot, its, comp.status, extra, strict=True)
    ))  # fmt: skip
    return fh.getvalue()
