"""What the measurement-kind tests share: simulated observations from a known truth, and finite differences."""

from __future__ import annotations

import numpy as np

from pincal.calibration.setup import measurement_setup
from pincal.kinds import registry
from pincal.kinds.base import Simulation
from pincal.model.calibration_model import CalibrationModel
from pincal.model.configurations import CollisionChecker
from pincal.model.parameters import BASE_NAMES, base_values
from pincal.model.presets import make_preset
from pincal.simulation.experiment import TRACKER


def _first_last(kind):
    """Whether ``kind`` cannot tell the first and last joint offsets from its base, tool or nuisance.

    The first joint's offset turns the whole world (the tracker, planes, anchors, camera), the
    last one's spins the tool (its frame, its point, the markers) about the flange axis: no kind
    tells them apart from its frames and objects.
    """
    return registry.kind(kind) is not None


def truth_of(robot, kind, rng, preset="offsets"):
    """A truth model (preset with a full tool frame and the base), and its values: joint and tool errors."""
    ps = make_preset(preset, robot, position_only=False)
    base = base_values(TRACKER) if registry.kind(kind).base_frame else dict.fromkeys(BASE_NAMES, 0.0)
    ps = ps.with_nominal(base, recenter_bounds=True)
    model = CalibrationModel(robot, ps)
    theta = ps.nominal.copy()
    chain = [p.name for p in ps if p.kind.value == "offset"]
    for i, p in enumerate(ps):
        if p.name in chain[:1] + chain[-1:]:
            continue  # what no kind but poses can tell from its frames (identification_preset fixes them)
        if p.kind.value == "offset":
            theta[i] += rng.normal(scale=0.01)
        elif p.kind.value == "tool" and p.unit == "m":
            theta[i] += rng.normal(scale=2e-3)
    return model, theta


def observations(robot, kind, n=30, sigma=1e-14, seed=3, eye="to-hand", preset="offsets"):
    """Noise-free observations of ``kind`` by a known truth: ``(truth model, truth values, observations, simulation)``.

    The simulation's ``world`` holds the objects the kind placed (planes, a pivot, a camera).
    """
    rng = np.random.default_rng(seed)
    model, theta = truth_of(robot, kind, rng, preset)
    sim = Simulation(model, theta, rng, CollisionChecker(robot), sigma, {"eye": eye})
    obs = registry.kind(kind).simulate(sim, n, "c")
    return model, theta, obs, sim


def identification_preset(robot, kind, preset="offsets"):
    """The preset a kind identifies, with the parameters it cannot see fixed (full rank)."""
    ps = make_preset(preset, robot, position_only=registry.kind(kind).tool < 6)
    chain = [p.name for p in ps if p.kind.value == "offset"]
    fixed = [chain[0], chain[-1]] if _first_last(kind) and chain else []
    return ps.with_free(fixed, False) if fixed else ps


def setup_for(robot, kind, obs, preset="offsets"):
    """The kind's calibration setup on ``obs``."""
    return measurement_setup(robot, identification_preset(robot, kind, preset), [obs])


def central_differences(block, theta, columns, h=1e-6):
    """``d rows / d theta[columns]`` by central differences."""
    J = np.zeros((block.evaluate(theta, columns, False).residual.size, len(columns)))
    for k, c in enumerate(columns):
        tp, tm = theta.copy(), theta.copy()
        tp[c] += h
        tm[c] -= h
        J[:, k] = (block.evaluate(tp, columns, False).residual - block.evaluate(tm, columns, False).residual) / (2 * h)
    return J


def check_jacobian(block, theta, rtol=1e-6):
    """The block's Jacobian over every column, and over a shuffled subset, against central differences."""
    n = len(theta)
    for cols in (np.arange(n), np.random.default_rng(0).permutation(n)[: max(1, n // 2)]):
        J = block.evaluate(theta, cols, True).jacobian
        Jn = central_differences(block, theta, cols)
        scale = max(float(np.abs(Jn).max()), 1.0)
        err = float(np.abs(J - Jn).max()) / scale
        assert np.isfinite(J).all() and err < rtol, f"{block!r}: Jacobian off by {err:.2e} (relative)"
