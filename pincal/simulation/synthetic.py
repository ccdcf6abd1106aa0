"""Synthetic pose sets drawn from a known ("true") model, for tests, benchmarks and the demo.

Poses are drawn uniformly inside the joint limits; measurements are the true predictions
``T_ref_ee`` perturbed by isotropic Gaussian noise: ``p + N(0, sigma_t^2 I)`` and
``R exp3(N(0, sigma_r^2 I))``. The raw-log testbed (encoders, tracker) is
:mod:`pincal.simulation.testbed`.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from pincal.exceptions import UsageError
from pincal.geometry.rigid import matrix_to_quat
from pincal.kinds.pose_set import PoseSet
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
            truth[i] += rng.normal(scale=translation_std if p.unit == "m" else rotation_std)
    return truth


def simulate_pose_set(
    model: CalibrationModel,
    theta: np.ndarray,
    q: np.ndarray,
    rng: np.random.Generator | None = None,
    sigma_t: float = 0.0,
    sigma_r: float = 0.0,
    position_only: bool = False,
    prefix: str = "p",
) -> PoseSet:
    """Measurements of the configurations ``q`` under the true parameters ``theta``.

    Args:
        model: Calibration model (robot + parameter set).
        theta: True parameter values [m, rad].
        q: Configurations, shape ``(m, nq)`` [rad or m].
        rng: Random generator (needed when a noise level is > 0).
        sigma_t: Position noise per axis [m].
        sigma_r: Orientation noise per axis [rad].
        position_only: Produce a position-only pose set.
        prefix: Pose label prefix.
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    m = q.shape[0]
    labels = tuple(f"{prefix}{i + 1:03d}" for i in range(m))
    R, p = model.predict(theta, q)
    if sigma_t > 0 or sigma_r > 0:
        if rng is None:
            raise UsageError("a random generator is needed for noisy measurements")
        p = p + rng.normal(scale=sigma_t, size=p.shape)
        if sigma_r > 0 and not position_only:
            R = R @ np.array([pin.exp3(v) for v in rng.normal(scale=sigma_r, size=(m, 3))])
    quat = None if position_only else matrix_to_quat(R)
    return PoseSet(model.robot.joint_names, labels, q, p, quat)
