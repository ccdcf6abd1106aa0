"""Shared fixtures: robots are loaded once per session."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from pincal.kinds.pose_set import simulate_pose_set, write_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.presets import paper_preset
from pincal.model.robot import Robot, load_robot
from pincal.simulation.synthetic import sample_configurations

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROME_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
    "--disable-sync",
]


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


@pytest.fixture(scope="session")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    assert (
        __import__("pincal.cli").cli.main(
            ["demo", "--out", str(out), "--poses", "14", "--verify", "8", "--seed", "3", "-q"]
        )
        == 0
    )
    return out


@pytest.fixture()
def pose_file(tmp_path, linkage):
    model = CalibrationModel(linkage, paper_preset(linkage))
    rng = np.random.default_rng(0)
    poses = simulate_pose_set(model, model.parameters.nominal, sample_configurations(model, 12, rng), rng, 1e-4, 1e-3)
    path = tmp_path / "poses.csv"
    write_pose_set(path, poses)
    return path


def pytest_collection_modifyitems(config, items):
    """Browser tests are slow tests too: ``pytest -m slow`` (``.ci/run``) runs them, ``pytest`` does not."""
    for item in items:
        if item.get_closest_marker("browser") is not None:
            item.add_marker(pytest.mark.slow)


@pytest.fixture()
def python_sigint():
    """Python's own Ctrl-C handler for the test, restored after.

    A shell that starts the run in the background (``command &`` without job control) leaves
    SIGINT ignored, and a test of what Ctrl-C does would then see nothing.
    """
    import signal

    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)
