"""What each measurement kind identifies, and how accurate the robot it calibrates is (docs/measurement-kinds.md).

For each robot (ur5, panda) and seed: a true robot with placement errors (1 mm, 2 mrad per axis,
joint offsets 0.01 rad; :mod:`pincal.simulation.experiment`), then each kind alone and some combinations,
at realistic noise (tracker 0.05 mm and 0.5 mrad, mocap 0.3 mm, probe 0.02 mm, camera 0.3 px),
identified with the ``placements`` preset (the analysis fixes what the kind cannot see). The
yardstick is the same for every kind: 30 held-out configurations measured as poses by a perfect
tracker (the true poses: a 0.05 mm tracker would put a 0.087 mm floor under every kind), scored
after registering the base frame and tool onto them (:func:`pincal.calibration.setup.registered_errors`), so
that kinds without a tracker frame compare with the pose tracker on the same configurations.
Medians over seeds.

    python scripts/kinds_study.py --seeds 5 --plot docs/measurement-kinds.png
"""

from __future__ import annotations

import argparse
import logging
import time

import numpy as np

from pincal.calibration.identify import calibrate
from pincal.calibration.setup import measurement_setup, registered_errors
from pincal.kinds.pose_set import simulate_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.parameters import Kind, base_values
from pincal.model.presets import make_preset
from pincal.model.robot import load_robot
from pincal.simulation.experiment import TRACKER, SimulationOptions, simulate_experiment

#: What is calibrated together: a name and the kinds (pixels-in = eye-in-hand).
STUDIES = {
    "pose (tracker)": ("pose",),
    "point (tracker)": ("point",),
    "points (mocap)": ("points",),
    "plane (probe)": ("plane",),
    "sphere (ball bar)": ("sphere",),
    "pixels eye-to-hand": ("pixels",),
    "pixels eye-in-hand": ("pixels-in",),
    "plane + sphere": ("plane", "sphere"),
    "plane + pixels": ("plane", "pixels"),
    "points + plane": ("points", "plane"),
}
QUICK = ("pose (tracker)", "plane (probe)", "plane + pixels")


def _experiment(robot, kind: str, n: int, seed: int):
    eye = "in-hand" if kind == "pixels-in" else "to-hand"
    opts = SimulationOptions(kind="pixels" if kind == "pixels-in" else kind, poses=n, verify=30, eye=eye)
    return simulate_experiment(robot, opts, np.random.default_rng(seed))


def true_poses(robot, experiment):
    """The held-out configurations' true poses (a perfect tracker): the yardstick is the robot, not the noise."""
    truth = experiment.truth
    ps = make_preset(truth["preset"], robot, position_only=False).with_nominal(base_values(TRACKER))
    theta = np.array([truth["parameters"][n] for n in ps.names])
    return simulate_pose_set(CalibrationModel(robot, ps), theta, experiment.verification_poses.q, prefix="h")


def run_one(robot, kinds: tuple[str, ...], experiments: dict, held, preset: str, bounds=None) -> dict:
    """Calibrate from ``kinds`` and score on the held-out poses."""
    sets = [experiments[k].identification for k in kinds]
    ps = make_preset(preset, robot, position_only="pose" not in kinds)
    if bounds:
        # link lengths are known to millimetres: without bounds, kinds that do not fix the scale
        # (planes) let the solver shrink the arm until every contact fits (a far, degenerate basin)
        ps = ps.with_bounds(bounds[0], bounds[1], {Kind.PLACEMENT, Kind.OFFSET, Kind.DH, Kind.HAYATI})
    setup = measurement_setup(robot, ps, sets)
    t0 = time.perf_counter()
    res = calibrate(setup.model, list(setup.blocks))
    before = registered_errors(setup.model, res.nominal, held).rms_translation
    after = registered_errors(setup.model, res.values, held).rms_translation
    robot_free = [n for n in res.identifiability.names if res.parameters[n].kind.value != "nuisance"]
    robot_kept = [n for n in res.identifiability.identifiable if n in robot_free]
    return {
        "rank": res.identifiability.rank,
        "free": len(res.identifiability.names),
        "robot": f"{len(robot_kept)}/{len(robot_free)}",
        "before_mm": before * 1e3,
        "after_mm": after * 1e3,
        "seconds": time.perf_counter() - t0,
        "converged": res.solver.converged,
    }


def study(
    robot_name: str, seeds: int, n: int, names: tuple[str, ...], preset: str, bounds=None, first: int = 0
) -> dict[str, list[dict]]:
    """Every study of ``names`` on ``robot_name`` for each seed."""
    robot = load_robot(robot_name)
    out: dict[str, list[dict]] = {name: [] for name in names}
    for seed in range(first, first + seeds):
        needed = sorted({k for name in names for k in STUDIES[name]} | {"pose"})
        experiments = {k: _experiment(robot, k, n, seed) for k in needed}
        held = true_poses(robot, experiments["pose"])  # the same held-out configurations for all
        for name in names:
            out[name].append(run_one(robot, STUDIES[name], experiments, held, preset, bounds))
    return out


def table(results: dict[str, dict[str, list[dict]]]) -> str:
    """Medians over seeds, one row per robot and study."""
    lines = [
        "| robot | measured with | robot parameters identified | rank / free (with nuisance) "
        "| held-out position RMS nominal (mm) | calibrated (mm) | vs pose tracker |",
        "|---|---|---|---|---|---|---|",
    ]
    for robot, by in results.items():
        ref = float(np.median([r["after_mm"] for r in by.get("pose (tracker)", [])] or [np.nan]))
        for name, runs in by.items():
            after = float(np.median([r["after_mm"] for r in runs]))
            before = float(np.median([r["before_mm"] for r in runs]))
            rank = f"{int(np.median([r['rank'] for r in runs]))}/{runs[0]['free']}"
            ratio = f"x{after / ref:.2f}" if np.isfinite(ref) and ref > 0 else "-"
            lines.append(f"| {robot} | {name} | {runs[0]['robot']} | {rank} | {before:.3f} | {after:.3f} | {ratio} |")
    return "\n".join(lines)


def plot(results: dict, path: str) -> None:
    """Held-out RMS per study and robot (bars: median, ticks: each seed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    robots = list(results)
    names = list(next(iter(results.values())))
    fig, ax = plt.subplots(figsize=(7.5, 3.6), dpi=80)
    width = 0.8 / len(robots)
    for k, robot in enumerate(robots):
        x = np.arange(len(names)) + k * width
        med = [np.median([r["after_mm"] for r in results[robot][n]]) for n in names]
        ax.bar(x, med, width, label=robot)
        for xi, n in zip(x, names, strict=True):
            ax.plot([xi] * len(results[robot][n]), [r["after_mm"] for r in results[robot][n]], "k_", ms=6)
    ax.set_xticks(np.arange(len(names)) + 0.4 - width / 2, names, rotation=35, ha="right", fontsize=8)
    ax.set_ylabel("held-out position RMS (mm)")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    ax.set_title("calibrated accuracy by measurement kind (placements preset)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)


def main() -> int:
    """Run the study and print the table."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--robots", default="ur5,panda", help="comma-separated robots (default ur5,panda)")
    parser.add_argument("--seeds", type=int, default=5, help="seeds (truths) per robot")
    parser.add_argument("--seed", type=int, default=0, help="first seed (the others follow)")
    parser.add_argument("--configurations", type=int, default=120, help="configurations per kind (default 120)")
    parser.add_argument("--preset", default="placements", help="identified preset (default placements)")
    parser.add_argument(
        "--bounds",
        default="5e-3,0.05",
        help="bounds of the robot's parameters around nominal, translation [m],rotation [rad] "
        "(default 5e-3,0.05; 'none' for unbounded)",
    )
    parser.add_argument("--quick", action="store_true", help=f"only {', '.join(QUICK)}, on 60 configurations")
    parser.add_argument("--plot", default=None, help="write the figure here (PNG)")
    args = parser.parse_args()
    logging.getLogger("pincal").setLevel(logging.ERROR)
    names = QUICK if args.quick else tuple(STUDIES)
    bounds = None if args.bounds == "none" else tuple(float(x) for x in args.bounds.split(","))
    n = 60 if args.quick else args.configurations
    results = {}
    for robot in args.robots.split(","):
        runs = study(robot, args.seeds, n, names, args.preset, bounds, args.seed)
        results[robot] = {k: v for k, v in runs.items()}
    print(table(results))
    if args.plot:
        plot(results, args.plot)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
