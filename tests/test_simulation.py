"""The simulator and its command line: valid configurations, contacts on their planes, sets that calibrate."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pincal.cli import main
from pincal.exceptions import UsageError
from pincal.kinds.plane import PROBE_RADIUS
from pincal.kinds.registry import read_measurement
from pincal.model.configurations import CollisionChecker, within_limits
from pincal.simulation.experiment import SimulationOptions, simulate_experiment


@pytest.mark.parametrize("kind", ["pose", "point", "points", "plane", "sphere", "pixels"])
def test_configurations_are_valid(ur5, kind):
    """Every simulated configuration is inside the joint limits and free of self and floor collisions."""
    exp = simulate_experiment(ur5, SimulationOptions(kind=kind, poses=8, verify=3), np.random.default_rng(4))
    checker = CollisionChecker(ur5)
    for m in (exp.identification, exp.verification, exp.verification_poses):
        assert within_limits(ur5, m.q).all()
        assert checker.valid(m.q).all()


def test_plane_contacts_lie_on_their_planes(ur5):
    """With the truth's kinematics, each contact is on its plane at the probe radius (to the noise)."""
    from pincal.kinds.base import TrueKinematics
    from pincal.model.calibration_model import CalibrationModel
    from pincal.model.presets import make_preset

    opts = SimulationOptions(kind="plane", poses=12, verify=3, sigma=1e-12)
    exp = simulate_experiment(ur5, opts, np.random.default_rng(6))
    ps = make_preset("placements", ur5, position_only=False)
    model = CalibrationModel(ur5, ps)
    theta = np.array([exp.truth["parameters"][n] for n in ps.names])
    truth = TrueKinematics(model, theta)
    obs = exp.identification
    for c, plane in zip(obs.config, obs.column("plane"), strict=True):
        o = exp.truth["objects"][f"plane {plane}"]
        p, _ = truth.point(obs.q[c])
        assert abs(np.dot(o["normal"], p) - o["offset_m"] - PROBE_RADIUS) < 1e-9


def test_markers_are_occluded_sometimes(ur5):
    """Mocap markers facing away from the tracker are not seen: fewer than four per configuration on average."""
    exp = simulate_experiment(ur5, SimulationOptions(kind="points", poses=30, verify=3), np.random.default_rng(7))
    obs = exp.identification
    per = np.bincount(obs.config)
    assert per.min() >= 1 and per.mean() < 4


def test_options_are_checked():
    """An unknown kind or eye is a usage error that lists the valid ones."""
    with pytest.raises(UsageError, match="expected one of pose, point, points, plane, sphere, pixels"):
        SimulationOptions(kind="laser")
    with pytest.raises(UsageError, match="to-hand or in-hand"):
        SimulationOptions(kind="pixels", eye="sideways")


@pytest.mark.slow
def test_simulate_then_calibrate_on_the_command_line(tmp_path, capsys):
    """`pincal simulate --robot ur5 --kind plane` writes sets that `pincal calibrate` reads by their header."""
    out = tmp_path / "sim"
    assert (
        main(["simulate", "--robot", "ur5", "--kind", "plane", "--poses", "30", "--verify", "8", "--out", str(out)])
        == 0
    )
    names = {p.name for p in out.iterdir()}
    assert {
        "identification.csv",
        "identification.toml",
        "verification.csv",
        "verification_poses.csv",
        "truth.json",
    } <= names
    truth = json.loads((out / "truth.json").read_text())
    assert truth["kind"] == "plane" and "plane p1" in truth["objects"]
    assert read_measurement(out / "identification.csv").kind == "plane"
    result = tmp_path / "r.json"
    args = ["calibrate", str(out / "identification.csv"), "--verify", str(out / "verification.csv"), "--robot", "ur5"]
    assert main([*args, "--json", str(result)]) == 0  # (-q prints the verdict only, no tables)
    text = capsys.readouterr().out
    assert "Measurement blocks" in text and "verification plane" in text
    data = json.loads(result.read_text())
    assert data["parameters"]["plane.p1.d"]["kind"] == "nuisance"
    # the same with --measurements and a pose-set verification (scored after registering base and tool)
    args = ["calibrate", "--measurements", str(out / "identification.csv"), "--robot", "ur5", "-q"]
    assert main([*args, "--verify", str(out / "verification_poses.csv")]) == 0
