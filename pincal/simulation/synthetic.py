"""A known ("true") robot and configurations to measure it at, for tests, benchmarks and the demo.

Configurations are drawn uniformly inside the joint limits; the true robot is the nominal one
with Gaussian errors on its free parameters. Its measurements are each kind's simulation
(:func:`pincal.kinds.pose_set.simulate_pose_set` for pose sets); the raw-log testbed (encoders,
tracker) is :mod:`pincal.simulation.testbed`.
"""

from __future__ import annotations

import numpy as np

from pincal.estimation.identifiability import REFERENCE_TORQUE
from pincal.model.calibration_model import CalibrationModel
from pincal.model.parameters import ParameterSet


def sample_configurations(
    model: CalibrationModel, n: int, rng: np.random.Generator, margin: float = 0.05
) -> np.ndarray:
    """``n`` configurations uniform in the joint limits shrunk by ``margin`` of each range."""
    return np.array([model.robot.random_configuration(rng, margin) for _ in range(n)])


def perturb_parameters(
    parameters: ParameterSet, rng: np.random.Generator, translation_std: float, rotation_std: float
) -> np.ndarray:
    """A "true robot": the nominal values plus Gaussian errors on the free parameters [m, rad]."""
    truth = parameters.nominal.copy()
    for i, p in enumerate(parameters):
        if p.free:
            std = translation_std if p.motion.is_translation else rotation_std
            if p.kind.value == "compliance":  # the deflection under the reference torque as large
                std /= REFERENCE_TORQUE
            truth[i] += rng.normal(scale=std)
    return truth
