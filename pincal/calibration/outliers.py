"""Outliers: observations the noise cannot explain, found on the whitened residuals and down-weighted.

After the least-squares fit, each measurement block's residual rows (whitened by its noise, or
in metres for a pose set alone) get a robust scale ``s``: the rows' standard deviation that the
observations' median energy ``median |r_i|^2`` gives for a chi-square law of ``k`` degrees of
freedom (unmoved by a minority of gross errors). An observation of ``k`` rows
is an outlier when ``|r_i|^2 / s^2`` exceeds the chi-square quantile of ``k`` degrees of freedom
at a tail of ``TAIL / n`` (n observations: a clean set of any size keeps every observation with
probability about ``1 - TAIL``) and ``|r_i| / s`` exceeds :data:`GROSS` (noise differs between
poses more than a chi-square allows).

With the default loss (``auto``) a set with outliers is solved again with the Cauchy loss at the
scale ``s``, from the least-squares fit, and the outliers are named (worst first: the notes,
the tables, the result JSON); a clean set keeps its least-squares result exactly. The
uncertainty leaves the outliers' rows out. ``--loss linear`` keeps plain least squares (the
outliers are still named).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pincal.kinds.base import MeasurementBlock

#: Probability that a clean set of any size has an observation flagged.
TAIL = 1e-3

#: Smallest ``|r_i| / s`` of an outlier: measured noise is rarely the same for every pose (a
#: tracker's rotation noise times a lever arm of 0.1-1.2 m makes the linkage's translation noise
#: vary tenfold), so only residuals far beyond that count: a 5 cm error under 0.35 mm of noise is
#: at about 140.
GROSS = 10.0

#: The robust loss a set with outliers is solved with (``auto``).
ROBUST_LOSS = "cauchy"


@dataclass(frozen=True)
class Outlier:
    """One observation the noise cannot explain.

    Attributes:
        block: The measurement block's name.
        index: The observation's index in its block.
        label: Where it is, for people (pose label and file row, or configuration).
        size: Its residual's norm, unweighted [m or px; a pose's position and rotation * L].
        ratio: ``|r_i| / s``: its whitened residual in robust standard deviations.
    """

    block: str
    index: int
    label: str
    size: float
    ratio: float


@dataclass(frozen=True)
class Outliers:
    """What the outlier check found.

    Attributes:
        found: The outliers, worst first.
        observations: Observations checked.
        robust: The loss the set was solved with because of them (``cauchy``), or None.
        scale: The robust scale ``f_scale`` of that solve (rows' unit), or None.
    """

    found: tuple[Outlier, ...]
    observations: int
    robust: str | None = None
    scale: float | None = None

    def note(self) -> str | None:
        """The note for people, or None without outliers."""
        if not self.found:
            return None
        worst = ", ".join(f"{o.label} ({o.ratio:.0f} sigma)" for o in self.found[:3])
        text = (
            f"{len(self.found)} of {self.observations} observations look like outliers "
            f"(more than the noise can explain; worst: {worst})"
        )
        if self.robust:
            text += f": solved again with the {self.robust} loss, which down-weights them"
            text += " (--loss linear: plain least squares)"
        else:
            text += ": kept in the plain least-squares fit (--loss auto down-weights them)"
        return text

    def to_dict(self) -> dict:
        """JSON-ready (the result JSON's ``outliers``)."""
        return {
            "observations": self.observations,
            "robust_loss": self.robust,
            "f_scale": self.scale,
            "found": [
                {"block": o.block, "index": o.index, "label": o.label, "size": o.size, "ratio": o.ratio}
                for o in self.found
            ],
        }

    @classmethod
    def from_dict(cls, data: dict) -> Outliers:
        """Inverse of :meth:`to_dict`."""
        found = tuple(
            Outlier(str(o["block"]), int(o["index"]), str(o["label"]), float(o["size"]), float(o["ratio"]))
            for o in data.get("found", ())
        )
        scale = data.get("f_scale")
        return cls(
            found, int(data.get("observations", 0)), data.get("robust_loss"), None if scale is None else float(scale)
        )


def chi2_survival(k: int, x: float) -> float:
    """``P(X > x)`` for a chi-square ``X`` of integer ``k`` degrees of freedom (closed form)."""
    if x <= 0:
        return 1.0
    h = x / 2.0
    if k % 2 == 0:  # e^-h sum_{j < k/2} h^j / j!
        term, total = 1.0, 1.0
        for j in range(1, k // 2):
            term *= h / j
            total += term
        return math.exp(-h) * total
    total, term = math.erfc(math.sqrt(h)), math.sqrt(h) * 2.0 / math.sqrt(math.pi)
    for j in range(1, (k + 1) // 2):  # + e^-h sum over half-integer powers
        total += math.exp(-h) * term
        term *= h / (j + 0.5)
    return total


def chi2_quantile(k: int, tail: float) -> float:
    """Upper ``tail`` quantile of the chi-square law with integer ``k`` degrees of freedom.

    The closed-form survival function inverted by bisection (to 1e-12 relative; checked against
    scipy in the tests): no scipy.stats import (a tenth of a second) for one number.
    """
    lo, hi = 0.0, max(1.0, 2.0 * k)
    while chi2_survival(k, hi) > tail:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if chi2_survival(k, mid) > tail:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12 * hi:
            break
    return 0.5 * (lo + hi)


def find_outliers(blocks: Sequence[MeasurementBlock], theta: np.ndarray) -> tuple[tuple[Outlier, ...], float, int]:
    """The outliers of ``blocks`` at ``theta`` (worst first), the robust scale and the observations checked.

    The scale is the median of the blocks' robust scales, in their rows' unit (metres for a pose
    set alone, noise units for whitened rows).
    """
    found: list[Outlier] = []
    scales: list[float] = []
    total = 0
    empty = np.zeros(0, dtype=int)
    for block in blocks:
        n = len(block)
        if n == 0:
            continue
        rows = block.evaluate(theta, empty, jacobian=False).residual
        r = rows.reshape(n, -1)
        k = r.shape[1]
        energy = np.sum(r * r, axis=1)
        # the rows' standard deviation from the observations' median energy (a chi-square of k)
        s = math.sqrt(float(np.median(energy)) / (k * (1.0 - 2.0 / (9.0 * k)) ** 3))
        total += n
        if not s > 0:
            continue
        scales.append(s)
        d2 = energy / s**2
        limit = max(chi2_quantile(k, TAIL / n), GROSS**2)
        sizes = np.linalg.norm(np.asarray(block.errors(theta))[:, :3], axis=1)  # a pose's: its position error
        data = getattr(block, "data", None)
        for i in np.flatnonzero(d2 > limit):
            found.append(Outlier(block.name, int(i), _label(data, int(i)), float(sizes[i]), float(math.sqrt(d2[i]))))
    found.sort(key=lambda o: -o.ratio)
    return tuple(found), (float(np.median(scales)) if scales else 0.0), total


def outlier_rows(blocks: Sequence[MeasurementBlock], found: Sequence[Outlier]) -> np.ndarray:
    """A mask over the stacked rows of ``blocks`` (priors after them excluded): True on outliers' rows."""
    masks = []
    by_block: dict[str, set[int]] = {}
    for o in found:
        by_block.setdefault(o.block, set()).add(o.index)
    for block in blocks:
        n = len(block)
        width = block.rows // n if n else 0
        m = np.zeros((n, width), dtype=bool)
        for i in by_block.get(block.name, ()):
            m[i] = True
        masks.append(m.ravel())
    return np.concatenate(masks) if masks else np.zeros(0, dtype=bool)


def _label(data: object, i: int) -> str:
    """Observation ``i`` for people: a pose (label, row) or an observation of a configuration."""
    config = getattr(data, "config", None)
    where = getattr(data, "where", None)
    if config is not None and where is not None:
        return f"observation {i + 1} of {where(int(config[i]))}"
    if where is not None:
        return str(where(i))
    return f"observation {i + 1}"
