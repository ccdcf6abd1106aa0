"""Dense linear algebra of tall Jacobians without copies of them.

A Jacobian of 1,000,000 poses and 20 columns is 960 MB; a scaled copy and LAPACK's own copy
for a QR would triple it. Here the tall matrix is only ever read: the triangular factor one
chunk of rows at a time, the normal equations by two products with the scale applied after.

Where the normal equations are accurate enough (``cond(B) <= NORMAL_CONDITION``) the factor is
their Cholesky factor, ``B^T B = R^T R``: one GEMM over the rows (about ten times faster than
a QR here) and a Cholesky of ``n x n``; its singular values and right singular vectors are
``B``'s to a relative ``eps cond(B)^2 <= 2e-8``. A worse-conditioned or rank-deficient ``B``
(the identifiability analysis of a preset with unidentifiable parameters) is factored by QR.

The QR of a tall, narrow chunk runs on one BLAS thread: OpenBLAS's threaded ``dgeqrf`` on such
shapes is many times slower than its serial one (a 36,000 x 20 QR: 189 ms with two threads,
14.9 ms with one, ``docs/benchmarks.md``), and the factor is needed on every calibration.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Iterator
from functools import lru_cache
from typing import Any, TypeVar

import numpy as np

#: Rows per chunk of the QR: 0.8 MB of a 24-column Jacobian (cache-sized chunks were the
#: fastest here: 360,000 x 48 in 482 ms at 4,096 rows, 637 ms at 65,536).
CHUNK_ROWS = 4096

#: Largest condition number of ``B`` whose triangular factor comes from the normal equations.
NORMAL_CONDITION = 1e4


@lru_cache(maxsize=1)
def _controller() -> Any:
    from threadpoolctl import ThreadpoolController  # (inspects the loaded BLAS once)

    return ThreadpoolController()


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """Run the block on one BLAS thread (the previous limits are restored after)."""
    with _controller().limit(limits=1, user_api="blas"):
        yield


F = TypeVar("F", bound=Callable[..., Any])


def on_one_blas_thread(function: F) -> F:
    """``function`` run under :func:`one_blas_thread` (a calibration's matrices are all tall and narrow or small)."""

    @functools.wraps(function)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        with one_blas_thread():
            return function(*args, **kwargs)

    return wrapper  # type: ignore[return-value]


def triangular_factor(
    A: np.ndarray, scale: np.ndarray | None = None, columns: np.ndarray | None = None, rows: int = CHUNK_ROWS
) -> np.ndarray:
    """The ``n x n`` (or ``m x n`` when ``m < n``) triangular factor ``R`` of ``B = Q R``.

    ``B = A[:, columns] * scale`` (each optional) is never formed. Well-conditioned (module
    docstring): the Cholesky factor of ``B^T B``. Otherwise ``R`` is updated chunk by chunk,
    ``R <- qr([R; B_chunk])``, which gives the factor of the whole ``B`` up to the signs of its
    rows (column norms, inner products, singular values and ``R^T R = B^T B`` are those of
    ``B``; they agree with a one-piece QR to rounding).
    """
    m = A.shape[0]
    n = A.shape[1] if columns is None else int(np.count_nonzero(columns) if columns.dtype == bool else len(columns))
    if m >= n > 0:
        R = _normal_factor(A, scale, columns)
        if R is not None:
            return R
    R = None
    for start in range(0, max(m, 1), rows):
        chunk = A[start : start + rows]
        if columns is not None:
            chunk = chunk[:, columns]
        if scale is not None:
            chunk = chunk * scale[None, :]
        with one_blas_thread():
            R = np.asarray(np.linalg.qr(chunk if R is None else np.vstack([R, chunk]), mode="r"))
    assert R is not None
    return R


def _normal_factor(A: np.ndarray, scale: np.ndarray | None, columns: np.ndarray | None) -> np.ndarray | None:
    """The Cholesky factor of ``B^T B`` when ``cond(B) <= NORMAL_CONDITION``, else None."""
    with one_blas_thread():
        G = A.T @ A if columns is None else _columns_gram(A, columns)
    if scale is not None:
        G = G * np.outer(scale, scale)
    if not np.all(np.isfinite(G)):
        return None
    try:
        L = np.linalg.cholesky(G)
    except np.linalg.LinAlgError:  # not positive definite to rounding: rank deficient
        return None
    s = np.linalg.svd(L, compute_uv=False)
    if not (s[-1] > 0 and s[0] <= NORMAL_CONDITION * s[-1]):
        return None
    return np.ascontiguousarray(L.T)


def _columns_gram(A: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """``A[:, columns]^T A[:, columns]`` from the whole product (no copy of the selected columns)."""
    idx = np.flatnonzero(columns) if columns.dtype == bool else np.asarray(columns)
    return (A.T @ A)[np.ix_(idx, idx)]


def gram(A: np.ndarray, r: np.ndarray, scale: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(B^T B, B^T r)`` of ``B = A * scale`` without forming ``B`` (one product each)."""
    AtA = A.T @ A
    Atr = A.T @ r
    if scale is None:
        return AtA, Atr
    return AtA * np.outer(scale, scale), Atr * scale
