"""Parameters as data: validation messages, typed targets and motions, round trips through data."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from pincal.exceptions import ParameterError
from pincal.model.calibration_model import CalibrationModel
from pincal.model.parameters import (
    BASE,
    BASE_NAMES,
    Coupling,
    Kind,
    Motion,
    Parameter,
    ParameterSet,
    Prior,
    Target,
    TargetKind,
    base_pose,
    base_values,
)
from pincal.model.presets import make_preset, paper_preset


def _p(**kw):
    args = dict(name="a", kind=Kind.DH, target=Target.joint("j2"), slot=0, motion=Motion.TX, nominal=0.0)
    args.update(kw)
    return Parameter(**args)


BAD_PARAMETERS = [
    (dict(name=""), "a parameter name must be a non-empty string"),
    (dict(motion="tw"), "parameter a: motion 'tw' not in tx, ty, tz, rx, ry, rz"),
    (dict(kind="spline"), "parameter a: kind 'spline' not in dh, hayati"),
    (
        dict(target="link:j2"),
        "parameter a: target 'link:j2' must be 'base', 'joint:<name>', 'frame:<name>', 'nuisance:<name>' "
        "or 'compliance:<joint>'",
    ),
    (dict(nominal="0.6"), "parameter a: the nominal value must be a number, got '0.6'"),
    (dict(nominal=True), "parameter a: the nominal value must be a number, got True"),
    (dict(nominal=math.inf), "parameter a: nominal value must be finite, got inf"),
    (dict(lower="x"), "parameter a: the lower bound must be a number, got 'x'"),
    (dict(upper=math.nan), r"parameter a: bounds must be numbers or \+-inf, got \[-inf, nan\]"),
    (dict(lower=0.1, upper=-0.1), r"parameter a: bounds \[0.1, -0.1\] are inverted \(lower > upper\)"),
    (dict(lower=0.1, upper=0.2), r"parameter a: bounds \[0.1, 0.2\] do not contain the nominal value 0.0"),
]


@pytest.mark.parametrize("change,message", BAD_PARAMETERS)
def test_parameter_errors_say_what_is_wrong(change, message):
    """Each invalid parameter is refused with a message naming it and the actual problem."""
    with pytest.raises(ParameterError, match=message):
        _p(**change)


@pytest.mark.parametrize(
    "mean,std,message",
    [
        (0.0, 0.0, "prior std must be > 0, got 0.0"),
        (0.0, -1.0, "prior std must be > 0"),
        (math.nan, 1.0, "prior mean must be a finite number, got nan"),
        ("0", 1.0, "prior mean must be a finite number, got '0'"),
    ],
)
def test_prior_errors(mean, std, message):
    """A Gaussian prior needs a finite mean and a positive std."""
    with pytest.raises(ParameterError, match=message):
        Prior(mean, std)


def test_parameter_set_errors():
    """Duplicated names, shared slots, couplings from or into the wrong place are named."""
    a = _p()
    with pytest.raises(ParameterError, match="parameter name 'a' appears twice"):
        ParameterSet((a, replace(a, slot=1)))
    with pytest.raises(ParameterError, match="parameters 'a' and 'b' share slot 0 of joint:j2"):
        ParameterSet((a, replace(a, name="b")))
    with pytest.raises(ParameterError, match="coupling from unknown parameter 'z'"):
        ParameterSet((a,), (Coupling("z", Target.joint("j3"), 0, Motion.RZ, -1.0),))
    with pytest.raises(ParameterError, match=r"coupling a -> joint:j2\[0\] is a rz but the slot holds a \(tx\)"):
        ParameterSet((a,), (Coupling("a", Target.joint("j2"), 0, Motion.RZ, -1.0),))
    with pytest.raises(ParameterError, match="unknown parameter 'q'; parameters are: a"):
        ParameterSet((a,)).index("q")
    with pytest.raises(ParameterError, match="only the base has no name"):
        Target(TargetKind.JOINT, "")


def test_targets_and_motions_are_typed():
    """Targets parse and print as joint:<name> / frame:<name> / base; motions know axis and unit."""
    for text in ("joint:shoulder_pan_joint", "frame:tool0", "base", "joint:joint11"):
        assert str(Target.parse(text)) == text
    assert Target.parse("joint:joint1") != Target.parse("joint:joint11")  # no prefix matching
    assert Target.parse("base") is BASE
    assert [m.axis for m in Motion] == [0, 1, 2, 0, 1, 2]
    assert [m.unit for m in Motion] == ["m"] * 3 + ["rad"] * 3
    assert _p(target="frame:ee", motion="ry").target == Target.frame("ee")


def test_base_values_round_trip():
    """The six base parameters and T_base_ref convert both ways (R = Rz Ry Rx)."""
    values = dict(zip(BASE_NAMES, (1.1, 0.2, -0.3, -1.5, 0.9, 1.6), strict=True))
    T = base_pose(values)
    assert T.rotation == pytest.approx(np.array(__import__("pinocchio").rpy.rpyToMatrix(-1.5, 0.9, 1.6)), abs=1e-15)
    assert base_values(T) == pytest.approx(values, abs=1e-12)


@pytest.mark.parametrize("preset,robot_name", [("paper", "linkage"), ("placements", "ur5"), ("offsets", "panda")])
def test_parameter_set_round_trips_through_data(preset, robot_name, request):
    """A parameter set written to data and read back is the same set: same names, values, model."""
    robot = request.getfixturevalue(robot_name)
    ps = make_preset(preset, robot).with_nominal({"X": 0.01}, recenter_bounds=True)
    again = ParameterSet.from_dict(ps.to_dict())
    assert again == ps
    q = robot.random_configuration(np.random.default_rng(0), size=5)
    a = CalibrationModel(robot, ps).predict(ps.nominal, q)
    b = CalibrationModel(robot, again).predict(again.nominal, q)
    assert np.array_equal(a[1], b[1]) and np.array_equal(a[0], b[0])


@pytest.mark.parametrize(
    "data,message",
    [
        ({}, "a parameter set needs a list 'parameters'"),
        ({"parameters": [{"name": "a"}]}, "parameter a: missing or malformed field 'slot'"),
        ({"parameters": [3]}, "a parameter must be an object, got 3"),
        ({"parameters": [], "couplings": {}}, "'couplings' must be a list"),
        ({"parameters": [], "couplings": [{"source": "a"}]}, "malformed coupling"),
    ],
)
def test_parameter_set_from_bad_data(data, message):
    """Malformed parameter-set data names what is malformed."""
    with pytest.raises(ParameterError, match=message):
        ParameterSet.from_dict(data)


def test_joint_offsets_are_found_through_their_owner(linkage, ur5):
    """Each joint's zero offset parameter is found by its owner, for DH/Hayati rows and offsets."""
    ps = paper_preset(linkage)
    assert {j: ps.joint_offset(j).name for j in linkage.joint_names} == {
        "j1": "dtheta1",
        "j2": "dtheta2",
        "j4": "dtheta4",
        "j5": "dtheta5",
    }
    off = make_preset("offsets", ur5)
    assert off.joint_offset("elbow_joint").name == "elbow_joint.offset"
    assert make_preset("placements", ur5).joint_offset("elbow_joint") is None
