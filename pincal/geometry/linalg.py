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
from concurrent.futures import Future, ThreadPoolExecutor
from functools import lru_cache
from typing import Any, TypeVar

import numpy as np

#: Rows per chunk of the QR: 0.8 MB of a 24-column Jacobian (cache-sized chunks were the
#: fastest here: 360,000 x 48 in 482 ms at 4,096 rows, 637 ms at 65,536).
CHUNK_ROWS = 4096

#: Largest condition number of ``B`` whose triangular factor comes from the normal equations.
NORMAL_CONDITION = 1e4


@lru_cache(maxsize=1)
def _factor_thread() -> ThreadPoolExecutor:
    """The thread a :class:`Normal`'s QR updates run on (one: they are applied in order)."""
    return ThreadPoolExecutor(max_workers=1, thread_name_prefix="pincal-qr")


def _blas_threads() -> int:
    """The BLAS's thread limit now (the largest of its libraries')."""
    blas = [int(info.get("num_threads", 1)) for info in _controller().info() if info.get("user_api") == "blas"]
    return max(blas, default=1)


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
    A: np.ndarray | Normal,
    scale: np.ndarray | None = None,
    columns: np.ndarray | None = None,
    rows: int = CHUNK_ROWS,
) -> np.ndarray:
    """The ``n x n`` (or ``m x n`` when ``m < n``) triangular factor ``R`` of ``B = Q R``.

    ``B = A[:, columns] * scale`` (each optional) is never formed. Well-conditioned (module
    docstring): the Cholesky factor of ``B^T B``. Otherwise ``R`` is updated chunk by chunk,
    ``R <- qr([R; B_chunk])``, which gives the factor of the whole ``B`` up to the signs of its
    rows (column norms, inner products, singular values and ``R^T R = B^T B`` are those of
    ``B``; they agree with a one-piece QR to rounding).

    ``A`` may be the streamed reductions of the rows (:class:`Normal`): the Cholesky factor of
    its ``B^T B``, else the factor its chunks were reduced to (made with this ``scale``, no
    ``columns``); without one, :class:`NeedsRows`.
    """
    if isinstance(A, Normal):
        return A.factor(scale, columns)
    m = A.shape[0]
    n = A.shape[1] if columns is None else int(np.count_nonzero(columns) if columns.dtype == bool else len(columns))
    if m >= n > 0:
        R = _normal_factor(A, scale, columns)
        if R is not None:
            return R
    R = update_factor(None, A, scale, columns, rows)
    assert R is not None
    return R


def update_factor(
    R: np.ndarray | None,
    A: np.ndarray,
    scale: np.ndarray | None = None,
    columns: np.ndarray | None = None,
    rows: int = CHUNK_ROWS,
    one_thread: bool = True,
) -> np.ndarray | None:
    """``R`` updated with the rows of ``B = A[:, columns] * scale``, ``rows`` at a time: ``R <- qr([R; B_chunk])``.

    ``one_thread``: the QRs under :func:`one_blas_thread` (off for a caller already on one BLAS
    thread, from another thread: the limit is the process's).
    """
    for start in range(0, max(A.shape[0], 1), rows):
        chunk = A[start : start + rows]
        if columns is not None:
            chunk = chunk[:, columns]
        if scale is not None:
            chunk = chunk * scale[None, :]
        with one_blas_thread() if one_thread else contextlib.nullcontext():
            R = np.asarray(np.linalg.qr(chunk if R is None else np.vstack([R, chunk]), mode="r"))
    return R


def _normal_factor(A: np.ndarray, scale: np.ndarray | None, columns: np.ndarray | None) -> np.ndarray | None:
    """The Cholesky factor of ``B^T B`` when ``cond(B) <= NORMAL_CONDITION``, else None."""
    with one_blas_thread():
        G = A.T @ A if columns is None else _columns_gram(A, columns)
    return _cholesky_factor(G, scale)


def _cholesky_factor(G: np.ndarray, scale: np.ndarray | None) -> np.ndarray | None:
    """The Cholesky factor ``R`` of ``diag(scale) G diag(scale)`` when its ``cond <= NORMAL_CONDITION^2``, else None."""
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


def gram(A: np.ndarray | Normal, r: np.ndarray, scale: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(B^T B, B^T r)`` of ``B = A * scale`` without forming ``B`` (one product each; a :class:`Normal`'s sums)."""
    if isinstance(A, Normal):
        AtA, Atr = A.gram, A.atr
    else:
        AtA = A.T @ A
        Atr = A.T @ r
    if scale is None:
        return AtA, Atr
    return AtA * np.outer(scale, scale), Atr * scale


class NeedsRows(ValueError):
    """A triangular factor that streamed sums cannot give (ill-conditioned): the rows must be reduced again by QR."""


class Normal:
    """The reductions of tall rows ``J`` (and their residual ``r``), streamed chunk by chunk.

    What a problem too large for its Jacobian is reduced to: ``J^T J``, ``J^T r`` and, when
    ``factor_scale`` is given, the triangular factor of ``J diag(factor_scale)`` by the chunked
    QR of :func:`triangular_factor` (:func:`update_factor`: the same factor as the whole
    Jacobian's, bit for bit when the chunks are multiples of :data:`CHUNK_ROWS` rows). The
    Jacobian itself is never held: each chunk is added (:meth:`add`) and dropped.

    Args:
        n: Columns.
        factor_scale: Column scale of the triangular factor to build, or None (no factor).

    Attributes:
        shape: ``(rows added, n)``, as the Jacobian's.
        gram: ``J^T J``.
        atr: ``J^T r``.
        R: The factor (None without ``factor_scale``).
    """

    def __init__(self, n: int, factor_scale: np.ndarray | None = None):
        self.shape = (0, int(n))
        self.gram = np.zeros((n, n))
        self.atr = np.zeros(n)
        self.factor_scale = None if factor_scale is None else np.asarray(factor_scale, dtype=float)
        self._R: np.ndarray | None = None
        self._pending: Future[np.ndarray | None] | None = None

    @property
    def R(self) -> np.ndarray | None:
        """The factor (None without ``factor_scale``), once the updates under way are done."""
        if self._pending is not None:
            self._R, self._pending = self._pending.result(), None
        return self._R

    @R.setter
    def R(self, value: np.ndarray | None) -> None:
        self._R, self._pending = value, None

    def __repr__(self) -> str:
        return f"Normal({self.shape[0]} rows x {self.shape[1]} columns, factor={self.factor_scale is not None})"

    def add(self, J: np.ndarray, r: np.ndarray) -> None:
        """Add rows ``J`` and their residual ``r``."""
        with one_blas_thread():
            self.gram += J.T @ J
            self.atr += J.T @ r
        if self.factor_scale is not None:
            # the QRs on a thread of their own (LAPACK lets go of the GIL), in order (the same bits),
            # while the caller makes the next rows; on one BLAS thread if the caller is
            R = self.R
            if _blas_threads() == 1:
                self._pending = _factor_thread().submit(update_factor, R, J, self.factor_scale, None, CHUNK_ROWS, False)
            else:
                self.R = update_factor(R, J, self.factor_scale)
        self.shape = (self.shape[0] + J.shape[0], self.shape[1])

    def merge(self, other: Normal) -> None:
        """Add the rows another :class:`Normal` (same columns and factor scale) was made of."""
        self.gram += other.gram
        self.atr += other.atr
        if self.factor_scale is not None and other.R is not None:
            self.R = other.R if self.R is None else update_factor(self.R, other.R)
        self.shape = (self.shape[0] + other.shape[0], self.shape[1])

    def columns(self, index: np.ndarray) -> Normal:
        """The sums of the columns ``index`` alone (no factor: a column subset's is not a block of this one)."""
        out = Normal(len(index))
        out.gram = self.gram[np.ix_(index, index)]
        out.atr = self.atr[index]
        out.shape = (self.shape[0], len(index))
        return out

    def factor(self, scale: np.ndarray | None = None, columns: np.ndarray | None = None) -> np.ndarray:
        """:func:`triangular_factor` of the rows: Cholesky of the sums when well conditioned, else the QR made.

        Raises:
            NeedsRows: Ill-conditioned, and no factor of this scale and all columns was made.
        """
        idx = None if columns is None else (np.flatnonzero(columns) if columns.dtype == bool else np.asarray(columns))
        G = self.gram if idx is None else self.gram[np.ix_(idx, idx)]
        if self.shape[0] >= G.shape[0] > 0:
            R = _cholesky_factor(G, scale)
            if R is not None:
                return R
        same = self.factor_scale is not None and np.array_equal(
            self.factor_scale, np.ones(self.shape[1]) if scale is None else scale
        )
        if self.R is None or idx is not None or not same:
            raise NeedsRows("an ill-conditioned factor of streamed rows: reduce them again with a factor")
        return self.R
