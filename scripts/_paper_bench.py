"""What the paper-problem benchmarks share: the machine line and the problem itself.

The paper preset on the linkage (20 free parameters, 18 identifiable), truth = Table 4
"Updated", poses uniform in the joint limits with the benchmark noise of docs/benchmarks.md
(0.35 mm / 3.5 mrad per axis). Imported by the ``bench_*.py`` scripts beside it (a script's own
folder is on ``sys.path`` when it is run as ``python scripts/NAME.py``).
"""

from __future__ import annotations

import os
import platform

import numpy as np
import pinocchio as pin

from pincal.kinds.pose_set import PoseSet, simulate_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.paper_data import PAPER_UPDATED
from pincal.model.presets import paper_preset
from pincal.model.robot import load_linkage
from pincal.simulation.synthetic import sample_configurations

#: Benchmark noise per axis: position [m], rotation [rad].
NOISE = (0.35e-3, 3.5e-3)


def machine() -> str:
    """One line naming the machine and the libraries the figures depend on."""
    return (
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"Pinocchio {pin.__version__}, numpy {np.__version__}, {platform.platform()}"
    )


class PaperProblem:
    """The linkage, its paper-preset calibration model, the true values and a seeded generator."""

    def __init__(self, seed: int):
        self.robot = load_linkage()
        self.model = CalibrationModel(self.robot, paper_preset(self.robot))
        self.truth = self.model.parameters.values(PAPER_UPDATED)
        self.rng = np.random.default_rng(seed)

    def poses(self, n: int) -> PoseSet:
        """``n`` simulated poses (the next draws of the generator)."""
        q = sample_configurations(self.model, n, self.rng)
        return simulate_pose_set(self.model, self.truth, q, self.rng, *NOISE)
