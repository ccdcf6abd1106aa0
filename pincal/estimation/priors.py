"""Prior blocks: Gaussian priors on single parameters, and the workspace prior.

* :class:`GaussianPriorBlock`: a row ``sigma_noise * (theta_i - mean_i) / std_i`` per free
  parameter with a prior (a prior is worth ``(sigma_noise / std_i)^2`` of information).
* :class:`WorkspacePriorBlock`: the rows ``R dz`` of the empirical-Bayes workspace prior
  (:mod:`pincal.calibration.workspace_prior`), ``dz = (theta - nominal) / scale`` over its columns.
"""

from __future__ import annotations

import numpy as np

from pincal.estimation.identifiability import REFERENCE_TORQUE
from pincal.estimation.problem import Rows
from pincal.model.parameters import ParameterSet

#: Noise level turning priors into residual rows [m] (Polaris marker RMS).
DEFAULT_PRIOR_NOISE = 0.35e-3

#: Default nominal tolerance: the lengths [m] and angles [rad] a nominal model is known to
#: (a machined arm's drawings: millimetres and milliradians).
DEFAULT_TOLERANCE = (1e-3, 1e-3)


def _scatter(values: np.ndarray, at: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """Columns ``at`` of ``values`` (rows x len(at)) placed into a (rows x len(columns)) matrix."""
    J = np.zeros((values.shape[0], columns.size))
    pos = {int(c): k for k, c in enumerate(columns)}
    for k, c in enumerate(at):
        if int(c) in pos:
            J[:, pos[int(c)]] = values[:, k]
    return J


class _PriorBlock:
    """Rows ``W (theta[index] - mean)`` of a prior: linear, data-independent, Jacobian ``W``."""

    name = "prior"
    measurement = False
    index: np.ndarray
    mean: np.ndarray
    weights: np.ndarray  # (rows, len(index))

    def evaluate(
        self,
        theta: np.ndarray,
        columns: np.ndarray,
        jacobian: bool = True,
        kinematic: bool = False,  # noqa: ARG002 -- the protocol's; priors do not depend on data
    ) -> Rows:
        """The prior's rows and their Jacobian over ``columns``."""
        r = self._rows(np.asarray(theta)[self.index] - self.mean)
        return Rows(r, _scatter(self.weights, self.index, columns) if jacobian else None)

    def _rows(self, d: np.ndarray) -> np.ndarray:
        return self.weights @ d


class GaussianPriorBlock(_PriorBlock):
    """Gaussian priors of the free parameters of a set, as residual rows.

    Args:
        parameters: The parameter set (priors of free parameters are used).
        noise: Measurement noise giving the priors their weight [m], > 0.
    """

    name = "priors"

    def __init__(self, parameters: ParameterSet, noise: float = DEFAULT_PRIOR_NOISE):
        self.noise = float(noise)
        self.index = np.array([i for i, p in enumerate(parameters.parameters) if p.free and p.prior], dtype=int)
        priors = [parameters.parameters[i].prior for i in self.index]
        self.mean = np.array([p.mean for p in priors if p is not None])
        self.std = np.array([p.std for p in priors if p is not None])
        self.weights = np.diag(self.noise / self.std)

    def __len__(self) -> int:
        return int(self.index.size)

    def __repr__(self) -> str:
        return f"GaussianPriorBlock({len(self)} priors, noise={self.noise} m)"

    def _rows(self, d: np.ndarray) -> np.ndarray:
        # noise * (theta - mean) / std, in that order (bit-identical to the rows before blocks)
        return self.noise * d / self.std


class WorkspacePriorBlock(_PriorBlock):
    """The workspace prior's rows ``R dz`` over its columns.

    Args:
        rows: ``R``, shape ``(k, len(columns))`` [m].
        columns: Parameter indices of ``dz``.
        nominal: Prior mean of every parameter (the nominal values) [m, rad].
        scale: Column scale of ``dz`` (:func:`pincal.estimation.identifiability.scale_columns`).
    """

    name = "workspace prior"

    def __init__(self, rows: np.ndarray, columns: np.ndarray, nominal: np.ndarray, scale: np.ndarray):
        self.index = np.asarray(columns, dtype=int)
        self.weights = np.asarray(rows) / np.asarray(scale)[None, :]
        self.mean = np.asarray(nominal, dtype=float)[self.index]

    def __repr__(self) -> str:
        return f"WorkspacePriorBlock({self.weights.shape[0]} rows over {self.index.size} parameters)"


class TolerancePriorBlock(_PriorBlock):
    """The nominal-tolerance prior: the robot's parameters known to a length and an angle.

    A row ``noise * (theta_i - nominal_i) / std_i`` per parameter of ``columns`` that describes
    the robot (not a measured object) and has no Gaussian prior of its own, ``std_i`` the length
    tolerance for metres and the angle tolerance for radians. What keeps directions the data
    cannot see from running away (:mod:`pincal.calibration.excitation`).

    Args:
        parameters: The parameter set (nominal values are the prior's means).
        columns: The parameters solved for.
        length: Length tolerance [m], > 0.
        angle: Angle tolerance [rad], > 0.
        noise: Measurement noise giving the rows their weight [m] (1 for whitened rows).
    """

    name = "nominal tolerance"

    def __init__(
        self,
        parameters: ParameterSet,
        columns: np.ndarray,
        length: float,
        angle: float,
        noise: float = DEFAULT_PRIOR_NOISE,
    ):
        if not (length > 0 and angle > 0):
            raise ValueError(f"tolerances must be > 0, got {length} m, {angle} rad")
        ps = parameters.parameters
        keep = [int(i) for i in columns if ps[int(i)].kind.value != "nuisance" and ps[int(i)].prior is None]
        self.index = np.array(keep, dtype=int)
        self.mean = np.array([ps[i].nominal for i in keep])
        std = []
        for i in keep:
            p = ps[i]
            t = length if p.motion.is_translation else angle
            std.append(t / REFERENCE_TORQUE if p.kind.value == "compliance" else t)
        self.std = np.array(std)
        self.noise = float(noise)
        self.weights = np.diag(self.noise / self.std) if keep else np.zeros((0, 0))

    def __len__(self) -> int:
        return int(self.index.size)

    def __repr__(self) -> str:
        return f"TolerancePriorBlock({len(self)} parameters)"
