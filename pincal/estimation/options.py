"""Options of a calibration, checked once at the door (scipy's ``check_x_scale`` pattern).

:func:`pincal.calibrate` takes these small frozen dataclasses instead of a long list of
keyword arguments; each validates its values when it is built and says what would be valid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pincal.estimation.identifiability import DEFAULT_RTOL
from pincal.estimation.priors import DEFAULT_PRIOR_NOISE, DEFAULT_TOLERANCE
from pincal.estimation.solvers import LOSSES
from pincal.estimation.solvers import METHODS as _SOLVER_METHODS
from pincal.exceptions import DataError, UsageError

#: Solver methods: ``auto`` picks LM for the plain loss and trf for a robust one.
METHODS = ("auto", *_SOLVER_METHODS)

#: Default number of workspace configurations and their seed.
DEFAULT_SAMPLES = 1000
DEFAULT_SEED = 0


def _positive(value: object, what: str, integer: bool = False) -> None:
    ok = not isinstance(value, bool) and isinstance(value, (int, np.integer) if integer else (int, float, np.number))
    if not ok or not math.isfinite(float(value)) or not float(value) > 0:  # type: ignore[arg-type]
        kind = "a whole number" if integer else "a finite number"
        raise UsageError(f"{what} must be {kind} > 0, got {value!r}")


@dataclass(frozen=True)
class SolverOptions:
    """How the least-squares problem is solved.

    Attributes:
        method: ``auto`` (LM for the plain loss, trf for a robust one), ``lm`` or ``trf``.
        loss: ``auto`` (least squares, solved again with the Cauchy loss when the fit finds
            outliers: :mod:`pincal.calibration.outliers`), ``linear`` (plain least squares) or
            a robust loss (``huber``, ``soft_l1``, ``cauchy``; needs ``trf``).
        f_scale: Residual scale of the robust loss [m], > 0.
        max_iterations: Iteration (LM) or evaluation (trf) cap, >= 1.
    """

    method: str = "auto"
    loss: str = "auto"
    f_scale: float = 1e-3
    max_iterations: int = 200

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise UsageError(f"unknown method {self.method!r}: expected one of {', '.join(METHODS)}")
        if self.loss not in ("auto", *LOSSES):
            raise UsageError(f"unknown loss {self.loss!r}: expected auto or one of {', '.join(LOSSES)}")
        if self.method == "lm" and self.loss not in ("auto", "linear"):
            raise UsageError(f"loss {self.loss!r} needs method 'trf'; 'lm' minimises plain squares")
        _positive(self.f_scale, "the robust loss scale f_scale [m]")
        _positive(self.max_iterations, "max_iterations", integer=True)


@dataclass(frozen=True)
class AnalysisOptions:
    """How identifiability is decided.

    Attributes:
        strict: Refuse a rank-deficient free set instead of fixing a minimal subset.
        rtol: Relative singular-value threshold of the numerical rank, in (0, 1).
        tolerance: The nominal-tolerance prior ``(length [m], angle [rad])`` applied when the
            data cannot determine the result (:mod:`pincal.calibration.excitation`); None: never.
    """

    strict: bool = False
    rtol: float = DEFAULT_RTOL
    tolerance: tuple[float, float] | None = DEFAULT_TOLERANCE

    def __post_init__(self) -> None:
        _positive(self.rtol, "the rank threshold rtol")
        if self.tolerance is not None:
            if len(self.tolerance) != 2:
                raise UsageError(f"the nominal tolerance is (length [m], angle [rad]), got {self.tolerance!r}")
            _positive(self.tolerance[0], "the length tolerance")
            _positive(self.tolerance[1], "the angle tolerance")
        if not self.rtol < 1:
            raise UsageError(f"the rank threshold rtol must be < 1, got {self.rtol!r}")


@dataclass(frozen=True)
class PriorOptions:
    """How Gaussian priors of the parameter set weigh.

    Attributes:
        noise: Measurement noise giving the priors their weight [m], > 0.
    """

    noise: float = DEFAULT_PRIOR_NOISE

    def __post_init__(self) -> None:
        _positive(self.noise, "the prior noise [m]")


@dataclass(frozen=True, eq=False)
class WorkspaceOptions:
    """The empirical-Bayes workspace prior (:mod:`pincal.calibration.workspace_prior`).

    Attributes:
        samples: Configurations drawn uniformly in the joint limits, >= 1.
        seed: Their seed, >= 0.
        configurations: The workspace as given configurations ``(n, nq)`` [rad or m] (where
            the robot will work) instead of samples drawn in the joint limits.
        flat_nuisance: Leave base and tool parameters out of the prior (a flat prior on them,
            profiled out). Not the default: on FIGAROH's TIAGo data the training-only
            cross-validation prefers the prior on every identifiable parameter.
    """

    samples: int = DEFAULT_SAMPLES
    seed: int = DEFAULT_SEED
    configurations: np.ndarray | None = None
    flat_nuisance: bool = False

    def __post_init__(self) -> None:
        _positive(self.samples, "the number of workspace samples", integer=True)
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise UsageError(f"the workspace seed must be a whole number >= 0, got {self.seed!r}")
        if self.configurations is not None:
            try:
                q = np.array(self.configurations, dtype=float)
            except (TypeError, ValueError):
                raise DataError("workspace configurations must be an (n, nq) array of numbers") from None
            q.setflags(write=False)
            object.__setattr__(self, "configurations", q)
