"""Shared fixtures: robots are loaded once per session."""

from __future__ import annotations

import numpy as np
import pytest

from pincal.robot import Robot, load_robot


def assert_close(actual, expected, atol=0.0, rtol=0.0, what=""):
    """Closeness that also fails on NaN (numpy's isclose treats NaN as not close, but be explicit)."""
    a = np.asarray(actual, dtype=float)
    e = np.asarray(expected, dtype=float)
    assert np.all(np.isfinite(a)), f"{what}: non-finite values in {a}"
    assert np.all(np.isfinite(e)), f"{what}: non-finite expected values"
    err = np.abs(a - e)
    tol = atol + rtol * np.abs(e)
    assert np.all(err <= tol), f"{what}: max error {err.max():.3e} > tolerance (atol={atol}, rtol={rtol})"


@pytest.fixture(scope="session")
def linkage() -> Robot:
    return load_robot("linkage")


@pytest.fixture(scope="session")
def ur5() -> Robot:
    return load_robot("ur5")


@pytest.fixture(scope="session")
def panda() -> Robot:
    return load_robot("panda")
