"""Calibration from measurement kinds: noise-free recovery, and what each device cannot identify."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from kinds_support import identification_preset, observations, setup_for

from pincal.calibration.identify import calibrate
from pincal.calibration.setup import measurement_blocks, measurement_setup
from pincal.estimation.identifiability import analyse
from pincal.estimation.problem import Problem
from pincal.kinds.nuisance import with_parameters
from pincal.kinds.observations import Observations
from pincal.model.calibration_model import CalibrationModel
from pincal.model.parameters import Kind
from pincal.model.presets import make_preset


def test_linkage_plane_contacts_cannot_separate_tool_z_from_the_planes(linkage):
    """The linkage keeps its platform's z axis vertical: a tool-z offset shifts every plane, one group."""
    _, _, obs, _ = observations(linkage, "plane", n=40)
    setup = setup_for(linkage, "plane", obs)
    res = calibrate(setup.model, list(setup.blocks))
    assert len(res.identifiability.groups) == 1
    group = set(res.identifiability.groups[0])
    assert "tool.z" in group and {"plane.p1.d", "plane.p2.d", "plane.p3.d"} <= group
    assert res.blocks[0].after < 1e-9


def test_points_recover_markers_and_tracker(ur5):
    """Markers (nuisance) come back at their true place in the tool, the tracker frame at its pose, with occlusions."""
    truth_model, theta, obs, _ = observations(ur5, "points", n=40)
    assert len(obs) < 4 * len(obs.labels), "some markers are hidden from the tracker"
    setup = setup_for(ur5, "points", obs)
    res = calibrate(setup.model, list(setup.blocks))
    true_base = truth_model.base_pose(theta)
    assert np.abs(pin.log6(res.base_pose().inverse() * true_base).vector).max() < 1e-8
    # the markers are where MARKERS puts them, in the true tool frame
    from pincal.kinds.points import MARKERS

    T_tool = truth_model.placements(theta)[next(t for t in truth_model.parameters.targets() if t.kind == "frame")]
    nominal_tool = truth_model.placements(truth_model.parameters.nominal)[
        next(t for t in truth_model.parameters.targets() if t.kind == "frame")
    ]
    for m, (pos, _) in MARKERS.items():
        expected = nominal_tool.inverse() * T_tool * np.array(pos)
        got = np.array([res.value(f"marker.{m}.{a}") for a in "xyz"])
        assert np.abs(got - expected).max() < 1e-8, m


def _plane_model(robot, obs, ps):
    """A model with ``ps`` and the nuisance of ``obs`` (no cut of base or tool), and its stacked problem."""
    setup = measurement_setup(robot, make_preset("registration", robot, True), [obs])  # nuisance starts
    nuisance = [p for p in setup.model.parameters if p.kind == Kind.NUISANCE]
    model = CalibrationModel(robot, with_parameters(ps, nuisance))
    return model, Problem(model.parameters, measurement_blocks(model, [obs]), model.length)


def _analysis(problem):
    ps = problem.parameters
    free = np.flatnonzero(ps.free_mask)
    J = problem.evaluate(ps.nominal, free, True, True).jacobian
    return analyse(J, ps, problem.length, 40, names=tuple(ps.names[i] for i in free))


def _one_plane(obs: Observations, plane: str) -> Observations:
    configs = np.unique(obs.config[np.array([p == plane for p in obs.column("plane")])])
    return obs.of_configurations(configs)


def test_a_single_plane_cannot_fix_the_in_plane_base_translation(ur5):
    """Contacts on one plane (normal near z): the base's X and Y (and Rz about the normal) are not identifiable."""
    _, _, obs, world = observations(ur5, "plane", n=45)
    one = _one_plane(obs, "p1")
    n1 = world.world["plane"]["p1"][0]
    assert abs(n1[2]) > 0.9
    ps = make_preset("offsets", ur5, position_only=True)  # with the base frame X..Rz
    _, problem = _plane_model(ur5, one, ps)
    ident = _analysis(problem)
    lost = set(ident.fixed) | {m for g in ident.groups for m in g}
    # the in-plane directions of the base are seen only through the plane's slight tilt (rank
    # decided by the numbers): at least two base parameters go, one of them an in-plane translation
    assert {"X", "Y"} & set(ident.fixed) or {"X", "Y"} <= lost
    assert ident.rank <= len(ident.names) - 3


def test_a_horizontal_plane_never_sees_x_y(ur5):
    """With a plane exactly horizontal in ref, X, Y and Rz have zero columns: named alone as unseen."""
    _, _, obs, _ = observations(ur5, "plane", n=45)
    one = _one_plane(obs, "p1")
    ps = make_preset("offsets", ur5, position_only=True)
    model, problem = _plane_model(ur5, one, ps)
    params = list(model.parameters)
    flat = {"plane.p1.a": 0.0, "plane.p1.b": 0.0}
    model = CalibrationModel(ur5, model.parameters.with_nominal(flat))
    problem = Problem(model.parameters, measurement_blocks(model, [one]), model.length)
    ident = _analysis(problem)
    for name in ("X", "Y", "Rz"):
        assert (name,) in ident.groups, ident.groups
    assert len(params) == len(model.parameters)


def test_plane_contacts_never_give_the_tool_orientation(ur5):
    """Plane contacts depend only on the tool point: a tool frame's rotations are named as unseen."""
    _, _, obs, _ = observations(ur5, "plane", n=45)
    ps = identification_preset(ur5, "plane")
    full = make_preset("offsets", ur5, position_only=False)
    tool = [p for p in full if p.kind == Kind.TOOL]
    ps = type(ps)(tuple(p for p in ps if p.kind not in (Kind.TOOL, Kind.BASE)) + tuple(tool), ps.couplings, ps.name)
    _, problem = _plane_model(ur5, obs, ps)
    ident = _analysis(problem)
    for name in ("tool.rx", "tool.ry", "tool.rz"):
        assert (name,) in ident.groups, ident.groups


def test_camera_pose_and_robot_base_are_exchangeable(ur5):
    """Eye-to-hand: with the base frame free too, six parameters are lost, each group pairing camera and base."""
    _, _, obs, _ = observations(ur5, "pixels", n=25)
    setup = setup_for(ur5, "pixels", obs)
    base = [p for p in make_preset("offsets", ur5, True) if p.kind == Kind.BASE]
    model = CalibrationModel(ur5, with_parameters(setup.model.parameters, base))
    problem = Problem(model.parameters, measurement_blocks(model, [obs]), model.length)
    ident = _analysis(problem)
    assert len(ident.fixed) == 6
    for g in ident.groups:
        owners = {model.parameters[n].owner.split(" ")[0] for n in g}
        assert {"camera", "base"} <= owners, g
    res = calibrate(model, measurement_blocks(model, [obs]))
    assert any("camera cam0" in w and "base frame" in w for w in res.warnings)
