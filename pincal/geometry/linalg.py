"""Dense linear algebra of tall Jacobians without copies of them.

A Jacobian of 1,000,000 poses and 20 columns is 960 MB; a scaled copy and LAPACK's own copy
for a QR would triple it. Here the tall matrix is only ever read: the triangular factor one
chunk of rows at a time, the normal equations by two products with the scale applied after.

The QR of a tall, narrow chunk runs on one BLAS thread: OpenBLAS's threaded ``dgeqrf`` on such
shapes is many times slower than its serial one (a 36,000 x 20 QR: 189 ms with two threads,
14.9 ms with one, ``docs/benchmarks.md``), and the factor is needed on every calibration.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from functools import lru_cache
from typing import Any

import numpy as np

#: Rows per chunk: 10 MB of a 20-column Jacobian.
CHUNK_ROWS = 65536


@lru_cache(maxsize=1)
def _controller() -> Any:
    from threadpoolctl import ThreadpoolController  # (inspects the loaded BLAS once)

    return ThreadpoolController()


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """Run the block on one BLAS thread (the previous limits are restored after)."""
    with _controller().limit(limits=1, user_api="blas"):
        yield


def triangular_factor(
    A: np.ndarray, scale: np.ndarray | None = None, columns: np.ndarray | None = None, rows: int = CHUNK_ROWS
) -> np.ndarray:
    """The ``n x n`` (or ``m x n`` when ``m < n``) triangular factor ``R`` of ``B = Q R``.

    ``B = A[:, columns] * scale`` (each optional) is never formed: ``R`` is updated chunk by
    chunk, ``R <- qr([R; B_chunk])``, which gives the factor of the whole ``B`` up to the signs
    of its rows (column norms, inner products, singular values and ``R^T R = B^T B`` are those
    of ``B``; they agree with a one-piece QR to rounding).
    """
    m = A.shape[0]
    R: np.ndarray | None = None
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


def gram(A: np.ndarray, r: np.ndarray, scale: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(B^T B, B^T r)`` of ``B = A * scale`` without forming ``B`` (one product each)."""
    AtA = A.T @ A
    Atr = A.T @ r
    if scale is None:
        return AtA, Atr
    return AtA * np.outer(scale, scale), Atr * scale
