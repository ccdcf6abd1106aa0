"""Simulate a large UR5 pose set as ``pincal simulate --robot ur5 --kind pose`` does, above its size cap.

``pincal simulate`` refuses more than 100,000 poses (its raw-log testbed's budget); the benchmarks
of large sets need a million. This writes the same experiment's files (identification,
verification, truth) through :func:`pincal.simulation.experiment.write_experiment`.

    python scripts/make_large_set.py OUT_FOLDER [--poses 1000000] [--seed 1]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from pincal.model.robot import load_robot
from pincal.simulation.experiment import SimulationOptions, simulate_experiment, write_experiment


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--poses", type=int, default=1_000_000)
    parser.add_argument("--verify", type=int, default=30)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    exp = simulate_experiment(
        load_robot("ur5"), SimulationOptions("pose", args.poses, args.verify), np.random.default_rng(args.seed)
    )
    for path in write_experiment(args.out, exp):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
