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
