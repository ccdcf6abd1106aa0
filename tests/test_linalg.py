"""Chunked factorisations of tall Jacobians against one-piece ones."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from pincal.geometry.linalg import gram, triangular_factor


@settings(max_examples=40, deadline=None)
@given(
    m=st.integers(1, 400),
    n=st.integers(1, 9),
    rows=st.integers(1, 64),
    seed=st.integers(0, 2**31 - 1),
    scaled=st.booleans(),
    subset=st.booleans(),
)
def test_triangular_factor_is_that_of_the_whole_matrix(m, n, rows, seed, scaled, subset):
    """R^T R = B^T B and the singular values of B, whatever the chunking, scale and columns."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(m, n)) * np.exp(rng.normal(size=n) * 2)
    columns = np.flatnonzero(rng.random(n) < 0.6) if subset else None
    if columns is not None and columns.size == 0:
        columns = np.array([0])
    B = A if columns is None else A[:, columns]
    scale = np.exp(rng.normal(size=B.shape[1])) if scaled else None
    if scale is not None:
        B = B * scale
    R = triangular_factor(A, scale, columns, rows)
    assert R.shape == (min(m, B.shape[1]), B.shape[1])
    assert np.allclose(np.triu(R), R)
    big = np.abs(B.T @ B).max()
    assert np.abs(R.T @ R - B.T @ B).max() <= 1e-12 * big
    s_ref = np.linalg.svd(B, compute_uv=False)
    s = np.linalg.svd(R, compute_uv=False)
    assert np.allclose(s, s_ref, rtol=1e-10, atol=1e-12 * s_ref[0])


def test_gram_equals_the_scaled_products():
    """gram(A, r, s) is ((A s)^T (A s), (A s)^T r) without forming A s."""
    rng = np.random.default_rng(1)
    A, r, s = rng.normal(size=(50, 4)), rng.normal(size=50), np.array([1.0, 10.0, 0.1, 3.0])
    AtA, Atr = gram(A, r, s)
    np.testing.assert_allclose(AtA, (A * s).T @ (A * s), rtol=1e-13)
    np.testing.assert_allclose(Atr, (A * s).T @ r, rtol=1e-13)
    np.testing.assert_allclose(gram(A, r)[0], A.T @ A, rtol=1e-13)


def _with_singular_values(m, s, seed):
    rng = np.random.default_rng(seed)
    U, _ = np.linalg.qr(rng.normal(size=(m, s.size)))
    V, _ = np.linalg.qr(rng.normal(size=(s.size, s.size)))
    return (U * s) @ V.T


def test_ill_conditioned_and_rank_deficient_factors_keep_their_small_singular_values():
    """Beyond NORMAL_CONDITION the factor is a QR's: singular values down to 1e-7 relative stay exact.

    The normal equations would lose them (relative error eps cond^2: 1e-2 at cond 1e7); a rank
    deficiency stays visible at rounding level instead of failing the Cholesky or hiding in it.
    """
    s = np.array([1.0, 0.3, 1e-3, 1e-5, 1e-7])
    B = _with_singular_values(3000, s, 4)
    got = np.linalg.svd(triangular_factor(B), compute_uv=False)
    np.testing.assert_allclose(got, s, rtol=1e-8)
    deficient = B.copy()
    deficient[:, 4] = deficient[:, 0] - 2 * deficient[:, 1]
    small = np.linalg.svd(triangular_factor(deficient), compute_uv=False)[-1]
    assert small <= 1e-13 * np.linalg.svd(deficient, compute_uv=False)[0]


def test_well_conditioned_factor_is_the_normal_equations_cholesky():
    """At cond <= NORMAL_CONDITION: R^T R = B^T B to rounding, singular values to eps cond^2."""
    s = np.array([2.0, 1.0, 0.1, 1e-3])
    B = _with_singular_values(5000, s, 5)
    R = triangular_factor(B)
    assert np.all(np.diag(R) > 0)  # Cholesky's signs (a QR's may be negative)
    np.testing.assert_allclose(np.linalg.svd(R, compute_uv=False), s, rtol=1e-9)
    np.testing.assert_allclose(R.T @ R, B.T @ B, rtol=0, atol=1e-13 * 4)
