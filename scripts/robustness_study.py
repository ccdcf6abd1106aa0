"""Data that would fool plain least squares, before and after: outliers, clustered poses, a frozen joint, planes alone.

Each case is simulated (a true robot with 1 mm / 2 mrad placement errors, seeded) and
calibrated twice through ``run_calibration``: *before* is plain least squares with no
tolerance prior (``--loss linear``, ``AnalysisOptions(tolerance=None)``: what pincal did before
issue 24), *after* is the default (``--loss auto``: outliers found and down-weighted; the
excitation check and the nominal-tolerance prior). The verification poses are measured by a
tracker at random configurations; "nominal" is the uncalibrated model on them (the base and tool
registered onto the data in both cases). The table says what each gives and what it says.

    python scripts/robustness_study.py
"""

from __future__ import annotations

import argparse
import logging

import numpy as np

from pincal.calibration.pipeline import run_calibration
from pincal.estimation.options import AnalysisOptions, SolverOptions
from pincal.kinds.pose_set import PoseSet, simulate_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.presets import make_preset
from pincal.model.robot import load_robot
from pincal.simulation.experiment import SimulationOptions, simulate_experiment
from pincal.simulation.synthetic import perturb_parameters, sample_configurations


def _truth(robot_name: str, preset: str, rng: np.random.Generator):  # type: ignore[no-untyped-def]
    robot = load_robot(robot_name)
    model = CalibrationModel(robot, make_preset(preset, robot))
    return robot, model, perturb_parameters(model.parameters, rng, 1e-3, 2e-3)


def outliers(robot_name: str, preset: str, rng: np.random.Generator):  # type: ignore[no-untyped-def]
    """60 poses, 3 (5 %) moved by 5 cm in a random direction."""
    robot, model, truth = _truth(robot_name, preset, rng)
    sig = (1e-4, 1e-3)
    q, qv = sample_configurations(model, 60, rng), sample_configurations(model, 49, rng)
    clean = simulate_pose_set(model, truth, q, rng, *sig)
    pos = np.array(clean.position)
    k = rng.choice(60, size=3, replace=False)
    d = rng.normal(size=(3, 3))
    pos[k] += 0.05 * d / np.linalg.norm(d, axis=1, keepdims=True)
    dirty = PoseSet(clean.joint_names, clean.labels, clean.q, pos, clean.quaternion)
    return robot, preset, dirty, simulate_pose_set(model, truth, qv, rng, *sig)


def _measured(robot, model, truth, q, rng):  # type: ignore[no-untyped-def]
    """The case: ``q`` measured for identification, 49 random configurations for verification (0.1 mm, 1 mrad)."""
    qv = sample_configurations(model, 49, rng)
    return (
        robot,
        "placements",
        simulate_pose_set(model, truth, q, rng, 1e-4, 1e-3),
        simulate_pose_set(model, truth, qv, rng, 1e-4, 1e-3),
    )


def clustered(rng: np.random.Generator):  # type: ignore[no-untyped-def]
    """60 UR5 poses within 0.005 rad of one configuration."""
    robot, model, truth = _truth("ur5", "placements", rng)
    centre = sample_configurations(model, 1, rng)[0]
    q = centre + rng.uniform(-0.005, 0.005, size=(60, robot.nq))
    return _measured(robot, model, truth, q, rng)


def frozen(rng: np.random.Generator):  # type: ignore[no-untyped-def]
    """60 UR5 poses whose wrist_1 joint never moves."""
    robot, model, truth = _truth("ur5", "placements", rng)
    q = sample_configurations(model, 60, rng)
    q[:, robot.joint_names.index("wrist_1_joint")] = 0.3
    return _measured(robot, model, truth, q, rng)


def planes(rng: np.random.Generator):  # type: ignore[no-untyped-def]
    """Probe contacts on three planes, full placements (no plane sees the scale)."""
    robot = load_robot("ur5")
    exp = simulate_experiment(robot, SimulationOptions(kind="plane", poses=60, verify=30), rng)
    return robot, "placements", exp.identification, exp.verification_poses


def run_case(name: str, robot, preset: str, ident, verify) -> list[str]:  # type: ignore[no-untyped-def]
    out = []
    for label, solver, analysis in (
        ("before", SolverOptions(loss="linear"), AnalysisOptions(tolerance=None)),
        ("after", SolverOptions(), AnalysisOptions()),
    ):
        run = run_calibration(ident, verify, robot=robot, preset=preset, solver=solver, analysis=analysis)
        r = run.result
        nominal, after = (s.rms_translation * 1e3 for s in r.verification)
        said = []
        if r.outliers is not None and r.outliers.found:
            said.append(
                f"{len(r.outliers.found)} outliers named" + (f", {r.outliers.robust} loss" if r.outliers.robust else "")
            )
        if r.excitation is not None and r.excitation.still:
            said.append(f"joint {', '.join(j for j, _ in r.excitation.still)} never moves")
        if r.excitation is not None and r.excitation.undetermined:
            said.append(f"UNDETERMINED (ratio {r.excitation.ratio:.3g})")
        concerns = r.concerns()
        if any("did not help" in c or "worse" in c for c in concerns):
            said.append("DID NOT HELP")
        out.append(f"| {name} | {label} | {nominal:.3f} | {after:.3f} | {'; '.join(said) or '-'} |")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--cases", nargs="+", default=["outliers-ur5", "outliers-linkage", "clustered", "frozen", "planes"])
    args = ap.parse_args()
    logging.getLogger("pincal").setLevel(logging.ERROR)
    cases = {
        "outliers-ur5": lambda rng: outliers("ur5", "placements", rng),
        "outliers-linkage": lambda rng: outliers("linkage", "paper", rng),
        "clustered": clustered,
        "frozen": frozen,
        "planes": planes,
    }
    print("| case | fit | nominal verification [mm] | calibrated verification [mm] | what pincal says |")
    print("|---|---|---:|---:|---|")
    for name in args.cases:
        rng = np.random.default_rng(args.seed)
        for line in run_case(name, *cases[name](rng)):
            print(line, flush=True)


if __name__ == "__main__":
    main()
