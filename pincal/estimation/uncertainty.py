"""Parameter uncertainty from the residual variance and the inverse normal matrix.

On the identifiable parameters that are not at a bound (an active bound fixes a parameter),
with ``J`` the Jacobian at the solution, ``r`` the residual, ``m`` residual rows and ``p``
parameters::

    sigma^2 = |r|^2 / (m - p),     Cov = sigma^2 (J^T J)^-1,

computed through the SVD of ``J`` for numerical safety. ``std = sqrt(diag(Cov))``, the
correlation is ``Cov_ij / (std_i std_j)``, and pairs with ``|corr| > 0.9`` are listed.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np

from pincal.geometry.linalg import Normal, triangular_factor
from pincal.io.display import html_repr, short_repr

CORRELATION_LIMIT = 0.9


@dataclass(frozen=True)
class Uncertainty:
    """Standard deviations and correlations.

    Attributes:
        names: Parameters covered.
        std: Standard deviations [m or rad].
        covariance: Covariance matrix.
        correlation: Correlation matrix.
        sigma: Residual standard deviation [m].
        dof: Degrees of freedom ``m - p``.
        high_pairs: ``(a, b, corr)`` with ``|corr| > 0.9``.
    """

    __repr__ = short_repr
    _repr_html_ = html_repr

    names: tuple[str, ...]
    std: np.ndarray
    covariance: np.ndarray
    correlation: np.ndarray
    sigma: float
    dof: int
    high_pairs: tuple[tuple[str, str, float], ...]


def estimate(
    J: np.ndarray | Normal, r: np.ndarray, names: tuple[str, ...], columns: np.ndarray | None = None
) -> Uncertainty:
    """Covariance of the parameters whose Jacobian columns are ``J`` (or ``J[:, columns]``).

    ``J`` may be the streamed reductions of the rows (:class:`~pincal.geometry.linalg.Normal`):
    :class:`~pincal.geometry.linalg.NeedsRows` when they are too ill-conditioned for their
    Cholesky factor and carry no QR factor.
    """
    m = J.shape[0]
    p = J.shape[1] if columns is None else int(np.count_nonzero(columns) if columns.dtype == bool else columns.size)
    dof = m - p
    sigma2 = float(r @ r) / dof if dof > 0 else float("nan")
    if p == 0:
        empty = np.zeros((0, 0))
        return Uncertainty(names, np.zeros(0), empty, empty, float(np.sqrt(sigma2)), dof, ())
    # s and V of J are those of its triangular factor (J = Q R): no m x p U is formed.
    # (built chunk by chunk, without a copy of the selected columns)
    if m > p:
        R = triangular_factor(J, columns=columns)
    else:
        assert isinstance(J, np.ndarray)
        R = J if columns is None else J[:, columns]
    _, s, Vt = np.linalg.svd(R, full_matrices=False)
    inv = np.where(s > s[0] * 1e-14, 1.0 / np.where(s > 0, s, 1.0) ** 2, 0.0)
    cov = sigma2 * (Vt.T * inv) @ Vt
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    with np.errstate(divide="ignore", invalid="ignore"):
        corr = cov / np.outer(std, std)
    upper_i, upper_j = _upper_pairs(p)  # (i, j), i < j, row by row
    high = np.flatnonzero(np.abs(corr[upper_i, upper_j]) > CORRELATION_LIMIT)
    pairs = [(names[upper_i[k]], names[upper_j[k]], float(corr[upper_i[k], upper_j[k]])) for k in high]
    for a in (std, cov, corr):
        a.setflags(write=False)
    return Uncertainty(names, std, cov, corr, float(np.sqrt(sigma2)), dof, tuple(pairs))


@cache
def _upper_pairs(p: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.triu_indices(p, 1)``, read-only (made once per size)."""
    i, j = np.triu_indices(p, 1)
    i.setflags(write=False)
    j.setflags(write=False)
    return i, j
