"""Compensation under a known truth: nominal commands versus compensated ones, on the true robot.

Per robot and seed, a true robot, a calibration from simulated measurements, then held-out
targets in the workspace (configurations uniform in the joint limits, 10 % margin) commanded
two ways and scored under the *true* robot:

* ``linkage``: the virtual testbed (``pincal demo``: Table 4 "Updated" truth, raw encoder and
  tracker logs with 0.35 mm marker noise, prepared, base frame from Table 2, paper preset with
  its bounds); the result JSON is read back with ``load_result`` as ``pincal compensate`` does.
* ``ur5``, ``panda``: the ``placements`` truth with 1 mm / 2 mrad placement errors and 0.01 rad
  joint offsets (:func:`pincal.simulation.synthetic.perturb_parameters`), 60 identification and 49
  verification poses with 0.1 mm / 1 mrad noise per axis, ``run_calibration(preset="placements")``
  (base and tool registered onto the data).

Modes (``pincal.compensate``): ``joints`` -- the nominal pose of each held-out configuration is
the target; nominal command = the configuration itself. ``poses`` -- the target is the pose the
true robot takes at the held-out configuration (given as the start: the program's branch);
nominal command = the nominal model's inverse kinematics. ``joints, position`` -- the linkage
(4 joints) with ``position_only``: its nominal orientations are out of its reach.

Prints one Markdown row per robot and mode: errors under the truth (median and 95th
percentile over every target of every seed) of the nominal and compensated commands, the
calibration's verification RMS after (measurement noise included) and its model error (RMS of
``T_true - T_calibrated`` over the targets, no noise), and how many targets were ``ok``.
``--plot DIR`` writes ``compensation.png`` (per-target errors, first seed). Exits with status
1 if in any row the compensated median position error is not below the nominal one.

Usage::

    python scripts/compensation_study.py [--seeds 3] [--targets 100] [--seed 0] [--plot docs]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import logging
import os
import platform
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from pincal.calibration.pipeline import run_calibration
from pincal.calibration.result_file import load_result
from pincal.compensation.compensate import compensate
from pincal.compensation.targets import TargetSet
from pincal.demo import run_demo
from pincal.geometry.rigid import log3, matrix_to_quat
from pincal.kinds.pose_set import simulate_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.presets import placements_preset
from pincal.model.robot import load_robot
from pincal.simulation.synthetic import perturb_parameters, sample_configurations


@dataclass(frozen=True)
class Case:
    """One calibrated robot with its truth.

    Attributes:
        calibration: What ``compensate`` takes (``.model``, ``.nominal``, ``.values``).
        truth_model: Model in which ``truth`` is expressed (same ``ref`` as the calibration).
        truth: True parameter values [m, rad].
        verification: RMS after on the verification poses (translation [m], rotation [rad]).
    """

    calibration: object
    truth_model: CalibrationModel
    truth: np.ndarray
    verification: tuple[float, float]


def _linkage(seed: int, poses: int, verify: int) -> Case:
    """The virtual testbed through ``pincal demo``, its result JSON read back."""
    with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stdout(io.StringIO()):
        out = Path(tmp)
        run_demo(out, seed=seed, n_poses=poses, n_verify=verify, viewer=False)
        loaded = load_result(out / "result.json")
        record = json.loads((out / "raw" / "truth.json").read_text())
    model = loaded.model
    assert loaded.verification is not None
    after = loaded.verification[1]
    truth = model.parameters.values(record["parameters"])
    return Case(loaded, model, truth, (after.rms_translation, after.rms_rotation))


def _serial(name: str, seed: int, poses: int, verify: int) -> Case:
    """Placement errors and joint offsets on a serial robot, calibrated from simulated poses."""
    robot = load_robot(name)
    ps = placements_preset(robot)
    model = CalibrationModel(robot, ps)
    rng = np.random.default_rng(seed)
    truth = perturb_parameters(ps, rng, 1e-3, 2e-3)
    for j in robot.joint_names:  # joint offsets: the rotation about each joint's own axis
        axis = robot.twin.joints[robot.twin_joint_id(j)].shortname()[-2:].lower()
        truth[ps.index(f"{j}.{axis}")] += rng.normal(scale=0.01)
    noise = {"sigma_t": 1e-4, "sigma_r": 1e-3}
    ident = simulate_pose_set(model, truth, sample_configurations(model, poses, rng), rng, **noise)
    check = simulate_pose_set(model, truth, sample_configurations(model, verify, rng), rng, prefix="v", **noise)
    result = run_calibration(ident, check, robot=robot, preset="placements").result
    after = result.verification[1] if result.verification else None
    assert after is not None and after.rms_rotation is not None
    return Case(result, model, truth, (after.rms_translation, after.rms_rotation))


def _errors(case: Case, q: np.ndarray, R_t: np.ndarray, p_t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position [m] and rotation [rad] errors of the true robot at ``q`` from the targets."""
    R, p = case.truth_model.predict(case.truth, q)
    return np.linalg.norm(p - p_t, axis=1), np.linalg.norm(log3(np.transpose(R, (0, 2, 1)) @ R_t), axis=1)


def _model_error(case: Case, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """How far the calibrated model's frame is from the true one at ``q`` (the calibration's residual)."""
    R, p = case.calibration.model.predict(case.calibration.values, q)  # type: ignore[attr-defined]
    return _errors(case, q, R, p)


def _modes(case: Case, q: np.ndarray) -> dict[str, dict[str, np.ndarray]]:
    """Errors under the truth of the nominal and compensated commands, per mode."""
    cal = case.calibration
    model = cal.model  # type: ignore[attr-defined]
    out = {}
    R_n, p_n = model.predict(cal.nominal, q)  # type: ignore[attr-defined]
    position = [True] if model.robot.name == "linkage" else []
    for position_only in [False, *position]:
        comp = compensate(cal, configurations=q, position_only=position_only)  # type: ignore[arg-type]
        key = "joints, position" if position_only else "joints"
        out[key] = _row(case, q, comp, R_n, p_n)
    R_t, p_t = case.truth_model.predict(case.truth, q)
    targets = TargetSet(tuple(f"t{i:03d}" for i in range(len(q))), p_t, matrix_to_quat(R_t), model.robot.joint_names, q)
    comp = compensate(cal, poses=targets)  # type: ignore[arg-type]
    out["poses"] = _row(case, comp.start, comp, R_t, p_t)
    return out


def _row(case: Case, nominal_q: np.ndarray, comp, R_t: np.ndarray, p_t: np.ndarray) -> dict[str, np.ndarray]:
    nom_p, nom_r = _errors(case, nominal_q, R_t, p_t)
    com_p, com_r = _errors(case, comp.q, R_t, p_t)
    mod_p, mod_r = _model_error(case, comp.q)
    ok = np.array(comp.status) == "ok"
    return {
        "nom_p": nom_p,
        "nom_r": nom_r,
        "com_p": com_p,
        "com_r": com_r,
        "mod_p": mod_p,
        "mod_r": mod_r,
        "ok": ok,
        "ver": np.array([case.verification]),
    }


def _stats(x: np.ndarray, scale: float) -> str:
    return f"{np.median(x) * scale:.3f} / {np.percentile(x, 95) * scale:.3f}"


def _print_table(rows: dict[tuple[str, str], dict[str, np.ndarray]]) -> None:
    print(
        "| robot | mode | targets | nominal [mm] | compensated [mm] | nominal [mrad] | compensated [mrad] "
        "| verification RMS after [mm, mrad] | model error RMS [mm, mrad] | ok |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for (robot, mode), r in rows.items():
        ver = np.median(r["ver"], axis=0)
        rot = "-" if mode.endswith("position") else None
        print(
            f"| {robot} | {mode} | {r['ok'].size} | {_stats(r['nom_p'], 1e3)} | {_stats(r['com_p'], 1e3)} "
            f"| {_stats(r['nom_r'], 1e3)} | {rot or _stats(r['com_r'], 1e3)} "
            f"| {ver[0] * 1e3:.3f}, {ver[1] * 1e3:.2f} "
            f"| {np.sqrt(np.mean(r['mod_p'] ** 2)) * 1e3:.3f}, {np.sqrt(np.mean(r['mod_r'] ** 2)) * 1e3:.2f} "
            f"| {int(r['ok'].sum())}/{r['ok'].size} |"
        )


def _plot(first: dict[tuple[str, str], dict[str, np.ndarray]], folder: Path) -> Path:
    """Per-target errors under the truth, nominal vs compensated, first seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    robots = list(dict.fromkeys(robot for robot, _ in first))
    fig, axes = plt.subplots(2, len(robots), figsize=(4.0 * len(robots), 5.6), squeeze=False)
    for col, robot in enumerate(robots):
        for row, (key, unit) in enumerate((("p", "position error [mm]"), ("r", "rotation error [mrad]"))):
            ax = axes[row][col]
            for mode, marker in (("joints", "o"), ("poses", "s"), ("joints, position", "^")):
                r = first.get((robot, mode))
                if r is None or (key == "r" and mode.endswith("position")):
                    continue
                order = np.argsort(r[f"nom_{key}"])
                x = np.arange(order.size)
                ax.semilogy(x, r[f"nom_{key}"][order] * 1e3, marker, ms=3, mfc="none", color="0.6")
                com = np.maximum(r[f"com_{key}"][order] * 1e3, 1e-4)
                ax.semilogy(x, com, marker, ms=3, label=mode)
                bad = ~r["ok"][order]
                ax.semilogy(x[bad], com[bad], "x", ms=4, mew=0.7, color="k")
            ver = first[(robot, "joints")]["ver"][0][0 if key == "p" else 1] * 1e3
            ax.axhline(ver, color="k", ls="--", lw=0.8, label="verification RMS after")
            ax.set_title(robot if row == 0 else "")
            ax.set_ylabel(unit if col == 0 else "")
            ax.set_xlabel("target (sorted by its nominal error)" if row == 1 else "")
            if row == 0:
                ax.legend(fontsize=7, loc="lower right")
    fig.suptitle(
        "Error under the true robot: nominal commands (grey, hollow) vs compensated (coloured; x: status not ok)",
        fontsize=10,
    )
    fig.tight_layout()
    path = folder / "compensation.png"
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def main() -> int:
    """Run the study and print the Markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=3, help="true robots per robot kind")
    parser.add_argument("--targets", type=int, default=100, help="held-out targets per seed")
    parser.add_argument("--seed", type=int, default=0, help="first seed")
    parser.add_argument("--robots", nargs="+", default=["linkage", "ur5", "panda"])
    parser.add_argument("--poses", type=int, default=60, help="identification poses")
    parser.add_argument("--verify", type=int, default=49, help="verification poses")
    parser.add_argument("--plot", type=Path, default=None, help="write compensation.png into this folder")
    args = parser.parse_args()
    logging.getLogger("pincal").setLevel(logging.ERROR)  # the paper preset's bound hits are expected
    t0 = time.perf_counter()
    rows: dict[tuple[str, str], dict[str, np.ndarray]] = {}
    first: dict[tuple[str, str], dict[str, np.ndarray]] = {}
    for robot in args.robots:
        for seed in range(args.seed, args.seed + args.seeds):
            if robot == "linkage":
                case = _linkage(2008 + seed, args.poses, args.verify)
            else:
                case = _serial(robot, seed, args.poses, args.verify)
            rng = np.random.default_rng(10_000 + seed)
            q = sample_configurations(case.truth_model, args.targets, rng, margin=0.1)
            for mode, r in _modes(case, q).items():
                first.setdefault((robot, mode), r)
                acc = rows.setdefault((robot, mode), {k: v[:0] for k, v in r.items()})
                for k, v in r.items():
                    acc[k] = np.concatenate([acc[k], v])
    _print_table(rows)
    if args.plot is not None:
        print(f"\nwrote {_plot(first, args.plot)}")
    print(
        f"\n{' '.join(['python', *sys.argv])}: {time.perf_counter() - t0:.0f} s; machine: {platform.machine()}, "
        f"{os.cpu_count()} cores, Python {platform.python_version()}, pinocchio {pin.__version__}, "
        f"numpy {np.__version__}"
    )
    worse = [
        f"{robot} {mode}" for (robot, mode), r in rows.items() if not np.median(r["com_p"]) < np.median(r["nom_p"])
    ]
    if worse:
        print(f"compensation did not reduce the median position error: {', '.join(worse)}", file=sys.stderr)
    return 1 if worse else 0


if __name__ == "__main__":
    raise SystemExit(main())
