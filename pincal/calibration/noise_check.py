"""Does the noise model agree with the residuals? The normalised chi-square of a whitened fit.

When every measurement row is whitened by its noise model (per-pose covariances, each kind's
``sigma``), the residuals at the solution should be ``N(0, I)`` up to the fitted directions:
``chi2 = |r|^2`` over the measurement rows (the outliers' rows left out) is chi-square with
``dof = rows - identified parameters`` degrees of freedom, and ``chi2 / dof`` near 1. A value
far outside the chi-square's central interval (two-sided tail ``TAIL``) says the noise model is
contradicted: too optimistic (the residuals are larger than the stated noise: a noise figure
too small, or an effect the model lacks, such as compliance) or too pessimistic (a noise
figure too large: the uncertainties are then too large as well). The uncertainty keeps its
a-posteriori scaling either way (``sigma^2 = chi2 / dof``), so it stays honest.

Rows in metres (a pose set alone under the uniform weighting) have no stated noise: the check
only reports the residuals' RMS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pincal.calibration.outliers import chi2_survival

#: Two-sided tail beyond which the noise model is said to be contradicted.
TAIL = 1e-3


def chi2_upper(dof: int, x: float) -> float:
    """``P(X > x)``, ``X`` chi-square with ``dof`` degrees of freedom (Wilson-Hilferty above 100)."""
    if dof < 100:
        return chi2_survival(dof, x)
    if x <= 0:
        return 1.0
    s = math.sqrt(2.0 / (9.0 * dof))
    z = ((x / dof) ** (1.0 / 3.0) - (1.0 - 2.0 / (9.0 * dof))) / s
    return 0.5 * math.erfc(z / math.sqrt(2.0))


@dataclass(frozen=True)
class NoiseCheck:
    """The noise model of a fit and what the residuals say of it.

    Attributes:
        model: The measurements' noise model, one description per block.
        whitened: Whether the rows are in units of their noise (the check below applies).
        chi2: ``|r|^2`` over the measurement rows at the solution (outliers left out).
        dof: Rows minus identified parameters.
    """

    model: tuple[str, ...]
    whitened: bool
    chi2: float
    dof: int

    @property
    def ratio(self) -> float:
        """``chi2 / dof`` (1 when the noise model is right)."""
        return self.chi2 / self.dof if self.dof > 0 else math.nan

    @property
    def upper(self) -> float:
        """``P(X > chi2)`` under the noise model."""
        return chi2_upper(self.dof, self.chi2) if self.dof > 0 else math.nan

    @property
    def verdict(self) -> str:
        """``consistent``, ``optimistic`` (residuals too large), ``pessimistic`` or ``unstated`` (rows in metres)."""
        if not self.whitened or self.dof <= 0:
            return "unstated"
        p = self.upper
        if p < TAIL / 2:
            return "optimistic"
        if p > 1 - TAIL / 2:
            return "pessimistic"
        return "consistent"

    def note(self) -> str | None:
        """A note when the residuals contradict the noise model, else None."""
        v = self.verdict
        if v not in ("optimistic", "pessimistic"):
            return None
        k = math.sqrt(self.ratio)
        if v == "optimistic":
            why = "the stated noise is too small, or the model lacks an effect (compliance, a joint's backlash)"
        else:
            why = "the stated noise is too large (the frames of a window averaged?); the uncertainties follow the data"
        return (
            f"the residuals are {k:.2f} times the noise model's ({'; '.join(self.model)}): chi-square per "
            f"degree of freedom {self.ratio:.3g} over {self.dof}, outside its {1 - TAIL:.1%} interval: {why}"
        )

    def to_dict(self) -> dict:
        """JSON-ready (the result JSON's ``noise``)."""
        return {
            "model": list(self.model),
            "whitened": self.whitened,
            "chi2": self.chi2,
            "dof": self.dof,
            "chi2_per_dof": None if math.isnan(self.ratio) or not self.whitened else self.ratio,
            "verdict": self.verdict,
        }

    @classmethod
    def from_dict(cls, data: dict) -> NoiseCheck:
        """Inverse of :meth:`to_dict`."""
        return cls(
            tuple(str(m) for m in data.get("model", ())), bool(data["whitened"]), float(data["chi2"]), int(data["dof"])
        )
