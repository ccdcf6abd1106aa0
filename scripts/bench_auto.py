"""``--preset auto`` measured: the model chosen from the identification data against every candidate.

Simulated ur5 and panda (example-robot-data): per seed a true robot with 1 mm / 2 mrad errors
on every joint placement, base and tool ("placements errors"), or on the base and tool only
("base and tool errors": the joints as in the URDF); a marker body 80 mm beyond the flange,
0.1 mm / 1 mrad noise, 60 identification and 60 verification poses uniform in the joint limits
(5 % margin).
Real TIAGo (FIGAROH's mocap data, ``shared/data/tiago``): training day 2021-11-30, validation day
2021-11-26, point 1 (position only) and the four points (full pose). For each problem: the
verification RMS of every candidate of ``pincal.calibration.selection.CANDIDATES``, the one ``--preset auto``
chose (from the identification poses alone) and its wall time.

Usage::

    python scripts/bench_auto.py [--seeds 5] [--robots ur5,panda,tiago] [--kinds placements,base-and-tool]
"""

from __future__ import annotations

import argparse
import logging
import platform
import time
from pathlib import Path

import numpy as np

from pincal.calibration.pipeline import run_calibration
from pincal.calibration.selection import CANDIDATES
from pincal.estimation.options import WorkspaceOptions
from pincal.kinds.pose_set import PoseSet, simulate_pose_set
from pincal.measurement.mocap import read_mocap_csv, to_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.presets import make_preset
from pincal.model.robot import load_robot
from pincal.simulation.synthetic import perturb_parameters, sample_configurations

TIAGO = Path(__file__).resolve().parents[2] / "shared" / "data" / "tiago"


def _simulated(name: str, seed: int, kind: str) -> tuple[PoseSet, PoseSet]:
    robot = load_robot(name)
    model = CalibrationModel(robot, make_preset("placements", robot))
    ps = model.parameters
    rng = np.random.default_rng(seed)
    truth = perturb_parameters(ps, rng, 1e-3, 2e-3)
    if kind == "base and tool":  # the joints exactly as in the URDF
        truth = np.where([p.kind.value in ("base", "tool") for p in ps], truth, ps.nominal)
    truth[ps.index("tool.z")] += 0.08
    sets = [simulate_pose_set(model, truth, sample_configurations(model, 60, rng), rng, 1e-4, 1e-3) for _ in "iv"]
    return sets[0], sets[1]


def _problems(robots: list[str], seeds: int, kinds: list[str]):
    for name in robots:
        if name == "tiago":
            if not TIAGO.is_dir():
                print(f"(TIAGo data not found in {TIAGO}: skipped)")
                continue
            for points in ((1,), (1, 2, 3, 4)):
                days = [
                    to_pose_set(
                        read_mocap_csv(TIAGO / f"qualisys_2021-11-{d}_static_postures.csv"), points
                    ).with_covariance(None)
                    for d in ("30", "26")
                ]
                robot = load_robot(TIAGO / "tiago_48_schunk.urdf", "arm_7_link")
                yield f"TIAGo, {'point 1' if len(points) == 1 else '4 points'}", robot, days[0], days[1]
        else:
            for kind in kinds:
                for seed in range(seeds):
                    yield f"{name}, {kind} errors, seed {seed}", name, *_simulated(name, seed, kind)


def _cell(res) -> str:
    b, a = res.verification
    rot = "" if a.rms_rotation is None else f" / {a.rms_rotation * 1e3:.2f}"
    return f"{a.rms_translation * 1e3:.3f}{rot}"


def main() -> int:
    """Print one Markdown row per problem."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--robots", default="ur5,panda,tiago")
    parser.add_argument("--kinds", default="placements,base-and-tool", help="true errors of the simulated robots")
    args = parser.parse_args()
    logging.getLogger("pincal").setLevel(logging.ERROR)
    print(f"machine: {platform.machine()}, Python {platform.python_version()}")
    labels = [p + (" + workspace prior" if w else "") for p, w in CANDIDATES]
    print("verification RMS [mm / mrad] of each candidate; auto = the one chosen on the identification poses")
    print("| problem | nominal | " + " | ".join(labels) + " | auto chose | auto [s] | best on verification |")
    print("|---|---:|" + "---:|" * len(labels) + "---|---:|---|")
    kinds = args.kinds.replace("-", " ").split(",")
    for name, robot, ident, verify in _problems(args.robots.split(","), args.seeds, kinds):
        t0 = time.perf_counter()
        auto = run_calibration(ident, verify, robot=robot)
        seconds = time.perf_counter() - t0
        cells, scores = [], []
        for preset, prior in CANDIDATES:
            res = run_calibration(
                ident, verify, robot=robot, preset=preset, workspace=WorkspaceOptions() if prior else None
            )
            cells.append(_cell(res.result))
            scores.append(res.result.verification[1].rms_translation)
        b = auto.result.verification[0]
        nominal = f"{b.rms_translation * 1e3:.3f}" + (
            "" if b.rms_rotation is None else f" / {b.rms_rotation * 1e3:.2f}"
        )
        chosen = auto.choice.chosen + (" + prior" if auto.choice.regularize == "workspace" else "")
        best = labels[int(np.argmin(scores))]
        print(f"| {name} | {nominal} | " + " | ".join(cells) + f" | {chosen} | {seconds:.2f} | {best} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
