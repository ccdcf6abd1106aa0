"""Parameter presets: ``paper``, ``offsets``, ``placements``, ``registration`` and TOML files.

* ``paper`` -- the 20 parameters of Table 4 on the linkage (with the paper's fixed ones listed
  as fixed), the paper's bounds: 10 mm / 0.1 rad on the linkage, 20 mm / 0.2 rad on the base.
* ``offsets`` -- a zero offset per independent joint + base frame + tool frame.
* ``placements`` -- a full 6-D correction of every joint placement on the chain from the root
  to the measured frame + base frame + tool frame.
* ``registration`` -- base frame + tool frame only.

The tool frame has 6 parameters for full pose data and 3 (a point) for position-only data.
"""

from __future__ import annotations

import logging
import math
import sys
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path

import numpy as np

from pincal.exceptions import ParameterError, UsageError
from pincal.io.text import read_text
from pincal.model.paper_data import PAPER_BASE
from pincal.model.parameters import BASE, BASE_NAMES, Coupling, Kind, Motion, Parameter, ParameterSet, Prior, Target
from pincal.model.robot import Robot

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

log = logging.getLogger(__name__)

PRESETS = ("paper", "offsets", "placements", "registration", "compliance")

#: Upper bound of a joint compliance [rad/Nm or m/N]: a sag of 0.1 rad under 10 N m. The lower
#: bound is 0 (a rigid joint): a compliance is 1 / a stiffness, and a joint does not rise against
#: gravity.
COMPLIANCE_BOUND = 1e-2

# A 6-D placement is the chain Trans(x, y, z) * Rz Ry Rx (slot order) = xyz + roll-pitch-yaw.
_SLOTS_6D = (Motion.TX, Motion.TY, Motion.TZ, Motion.RZ, Motion.RY, Motion.RX)
_SUFFIX = {Motion.TX: "x", Motion.TY: "y", Motion.TZ: "z", Motion.RX: "rx", Motion.RY: "ry", Motion.RZ: "rz"}
_REPORT_ORDER_6D = (Motion.TX, Motion.TY, Motion.TZ, Motion.RX, Motion.RY, Motion.RZ)
_BASE_NAME = dict(zip(_REPORT_ORDER_6D, BASE_NAMES, strict=True))


def _base_parameters(nominal: Mapping[str, float], half_t: float, half_r: float) -> list[Parameter]:
    params = {}
    for slot, mot in enumerate(_SLOTS_6D):
        name = _BASE_NAME[mot]
        v = float(nominal.get(name, 0.0))
        half = half_t if mot.is_translation else half_r
        params[name] = Parameter(name, Kind.BASE, BASE, slot, mot, v, True, v - half, v + half, owner="base")
    return [params[n] for n in BASE_NAMES]


def _six_d(prefix: str, kind: Kind, target: Target, owner: str) -> list[Parameter]:
    by_motion = {
        mot: Parameter(f"{prefix}.{_SUFFIX[mot]}", kind, target, k, mot, 0.0, owner=owner)
        for k, mot in enumerate(_SLOTS_6D)
    }
    return [by_motion[m] for m in _REPORT_ORDER_6D]


def _tool_parameters(robot: Robot, position_only: bool) -> list[Parameter]:
    target = Target.frame(robot.frame)
    if position_only:
        return [
            Parameter(f"tool.{_SUFFIX[m]}", Kind.TOOL, target, k, m, 0.0, owner=robot.frame)
            for k, m in enumerate(_SLOTS_6D[:3])
        ]
    return _six_d("tool", Kind.TOOL, target, robot.frame)


def _axis_motion(robot: Robot, joint: str) -> Motion:
    jm = robot.twin.joints[robot.twin_joint_id(joint)]
    short = jm.shortname()
    for suffix, mot in (("RX", "rx"), ("RY", "ry"), ("RZ", "rz"), ("PX", "tx"), ("PY", "ty"), ("PZ", "tz")):
        if short.endswith(suffix):
            return Motion(mot)
    raise ParameterError(
        f"joint {joint} ({short}) has no axis along x, y or z of its frame; a zero offset needs "
        "one (use the 'placements' preset instead)"
    )


def chain_joints(robot: Robot) -> list[str]:
    """Twin joints from the root to the measured frame, root first."""
    fid = robot.frame_id(robot.frame)
    j = robot.twin.frames[fid].parentJoint
    out = []
    while j > 0:
        out.append(robot.twin.names[j])
        j = robot.twin.parents[j]
    return out[::-1]


def _mimic_couplings(robot: Robot, params: list[Parameter]) -> list[Coupling]:
    """Carry joint-offset parameters to the dependent joints of the mimic couplings."""
    couplings = []
    for p in params:
        if p.kind != Kind.OFFSET:
            continue
        for c in robot.couplings:
            if c.mimicked == p.owner:
                couplings.append(Coupling(p.name, Target.joint(c.joint), 0, _axis_motion(robot, c.joint), c.multiplier))
    return couplings


def offsets_preset(robot: Robot, position_only: bool = False) -> ParameterSet:
    """Zero offset of every independent joint on the chain + base + tool."""
    on_chain = set(chain_joints(robot))
    params = [
        Parameter(f"{j}.offset", Kind.OFFSET, Target.joint(j), 0, _axis_motion(robot, j), 0.0, owner=j)
        for j in robot.joint_names
        if j in on_chain
    ]
    params += _base_parameters({}, math.inf, math.inf) + _tool_parameters(robot, position_only)
    params = [_unbounded(p) for p in params]
    return ParameterSet(tuple(params), tuple(_mimic_couplings(robot, params)), name="offsets")


def placements_preset(robot: Robot, position_only: bool = False) -> ParameterSet:
    """Full 6-D correction of every joint placement on the chain + base + tool."""
    params = []
    for j in chain_joints(robot):
        params += _six_d(j, Kind.PLACEMENT, Target.joint(j), j)
    params += _base_parameters({}, math.inf, math.inf) + _tool_parameters(robot, position_only)
    return ParameterSet(tuple(_unbounded(p) for p in params), name="placements")


def compliance_parameters(robot: Robot) -> list[Parameter]:
    """A compliance (``<joint>.compliance``) for every independent joint on the chain with an axis.

    The joint sags about (along) its axis by the parameter times the gravity torque (force)
    its drive holds at each configuration (:mod:`pincal.model.calibration_model`): the
    parameter is 1 / the joint's stiffness, in ``[0, COMPLIANCE_BOUND]``.
    """
    on_chain = set(chain_joints(robot))
    loaded = _loaded_joints(robot)
    followed = _mimicked(robot)
    out = []
    for j in robot.joint_names:
        if j not in on_chain or j not in loaded or j in followed:
            # (a joint whose gravity load never changes: its sag is a constant, the joint's zero; a
            # joint others mimic: its drive holds their torques too, which this model does not carry)
            continue
        try:
            motion = _axis_motion(robot, j)
        except ParameterError:
            continue  # (an unaligned axis: no compliance parameter)
        out.append(
            Parameter(
                f"{j}.compliance",
                Kind.COMPLIANCE,
                Target.compliance(j),
                0,
                motion,
                0.0,
                lower=0.0,
                upper=COMPLIANCE_BOUND,
                owner=j,
            )
        )
    return out


#: What a compliance value means, stored in a result JSON with compliances: results written before
#: (another sign, either sign allowed) are refused rather than read the other way.
COMPLIANCE_MODEL = "sag: the joint sits at q - compliance * gravity torque(q); compliance = 1 / stiffness >= 0"

#: Configurations over which a joint's gravity load is checked to change (seeded draws in the limits).
LOAD_SAMPLES = 64


def _loaded_joints(robot: Robot) -> set[str]:
    """The joints whose gravity torque (force) changes with the configuration.

    A vertical revolute joint carries none, a vertical prismatic one the same weight everywhere:
    their sag is a constant, which the joint's zero (or the base frame) already is, so a
    compliance there could only trade off with them.
    """
    q = robot.random_configuration(np.random.default_rng(0), 0.05, size=LOAD_SAMPLES)
    tau = robot.gravity_torques(robot.expand_many(q))
    spread = tau.std(axis=0)
    top = float(spread.max()) if spread.size else 0.0
    out = set()
    for j in robot.joint_names:
        joint = robot.twin.joints[robot.twin_joint_id(j)]
        if joint.nv == 1 and spread[joint.idx_v] > max(top * 1e-9, 1e-12):
            out.add(j)
    return out


def _mimicked(robot: Robot) -> set[str]:
    """The independent joints other joints mimic (their column of the expansion moves more than one coordinate)."""
    E = np.asarray(robot.expansion_matrix)
    return {j for k, j in enumerate(robot.joint_names) if np.count_nonzero(E[:, k]) > 1}


def compliance_preset(robot: Robot, position_only: bool = False) -> ParameterSet:
    """The placements preset plus every chain joint's compliance under gravity."""
    params = list(placements_preset(robot, position_only).parameters)
    chain = len(params) - len(_base_parameters({}, math.inf, math.inf)) - len(_tool_parameters(robot, position_only))
    compliances = compliance_parameters(robot)
    if not compliances:
        log.warning(
            "--preset compliance: no joint of %s has a gravity load that changes with the configuration (links "
            "without mass in the URDF, vertical axes, or joints other joints mimic): no compliance to identify, "
            "this is the placements preset",
            robot.name,
        )
    params[chain:chain] = compliances
    return ParameterSet(tuple(params), name="compliance")


def registration_preset(robot: Robot, position_only: bool = False) -> ParameterSet:
    """Base frame + tool frame only: the rigid registration of the nominal model."""
    params = _base_parameters({}, math.inf, math.inf) + _tool_parameters(robot, position_only)
    return ParameterSet(tuple(_unbounded(p) for p in params), name="registration")


def _unbounded(p: Parameter) -> Parameter:
    if p.lower == -math.inf and p.upper == math.inf:
        return p  # (a replace builds and checks the parameter again)
    return replace(p, lower=-math.inf, upper=math.inf)


def paper_preset(robot: Robot, base: Mapping[str, float] | None = None) -> ParameterSet:
    """The 20 free parameters of Table 4 on the linkage, with the paper's bounds.

    Rows of Table 1 map onto twin placements: row 0->1 (``Rz(dtheta1) Tz(d1) Tx(a1) Rx(alpha1)``)
    is the placement of ``j2``; the Hayati row 1->2 (``Rz(dtheta2) Tx(a2) Rx(alpha2) Ry(beta2)``)
    that of ``j3``; row 2->3' then 3'->3 (``Rz(dtheta3) Tz(d3) Tx(a3) Rx(alpha3) Tz(d3p)``) that
    of ``j4``; the Hayati rows 3->4 and 4->ee those of ``j5`` and of the frame ``ee``. The
    parallelogram couples true angles, theta3 = -(theta2 + dtheta2): ``dtheta2`` also enters
    the ``Rz`` slot of row 2->3' with multiplier -1.

    Args:
        robot: The linkage (twin joints ``j1 .. j5``, frame ``ee``).
        base: Nominal base frame ``X Y Z Rx Ry Rz`` [m, rad]; default eq. (13).
    """
    needed = {"j1", "j2", "j3", "j4", "j5"}
    if not needed <= set(robot.twin_joint_names) or not robot.twin.existFrame("ee"):
        raise UsageError(
            f"the 'paper' preset needs the linkage (joints j1..j5, frame ee); robot "
            f"{robot.name} has joints {', '.join(robot.twin_joint_names)}"
        )
    t, r = 10e-3, 0.1
    deg90 = math.pi / 2
    a2, d3, a4, a5, d1 = 0.6079, -0.10485, 0.48275, 0.1186, 0.10485

    def P(name: str, kind: Kind, target: str, slot: int, mot: str, nominal: float, free=True, owner=""):
        half = t if mot[0] == "t" else r
        lo, hi = (nominal - half, nominal + half) if free else (-math.inf, math.inf)
        return Parameter(name, kind, Target.parse(target), slot, Motion(mot), nominal, free, lo, hi, owner=owner)

    H, D = Kind.HAYATI, Kind.DH
    free = [
        P("dtheta1", D, "joint:j2", 0, "rz", 0.0, owner="j1"),
        P("dtheta2", H, "joint:j3", 0, "rz", 0.0, owner="j2"),
        P("a2", H, "joint:j3", 1, "tx", a2, owner="j2"),
        P("d3", D, "joint:j4", 1, "tz", d3, owner="j3"),
        P("a3", D, "joint:j4", 2, "tx", 0.0, owner="j3"),
        P("d3p", D, "joint:j4", 4, "tz", 0.0, owner="j3p"),
        P("dtheta4", H, "joint:j5", 0, "rz", 0.0, owner="j4"),
        P("a4", H, "joint:j5", 1, "tx", a4, owner="j4"),
        P("alpha4", H, "joint:j5", 2, "rx", 0.0, owner="j4"),
        P("beta4", H, "joint:j5", 3, "ry", 0.0, owner="j4"),
        P("dtheta5", H, "frame:ee", 0, "rz", 0.0, owner="j5"),
        P("a5", H, "frame:ee", 1, "tx", a5, owner="j5"),
        P("alpha5", H, "frame:ee", 2, "rx", 0.0, owner="j5"),
        P("beta5", H, "frame:ee", 3, "ry", 0.0, owner="j5"),
    ]
    fixed = [
        P("d1", D, "joint:j2", 1, "tz", d1, False, "j1"),
        P("a1", D, "joint:j2", 2, "tx", 0.0, False, "j1"),
        P("alpha1", D, "joint:j2", 3, "rx", deg90, False, "j1"),
        P("alpha2", H, "joint:j3", 2, "rx", 0.0, False, "j2"),
        P("beta2", H, "joint:j3", 3, "ry", 0.0, False, "j2"),
        P("dtheta3", D, "joint:j4", 0, "rz", 0.0, False, "j3"),
        P("alpha3", D, "joint:j4", 3, "rx", -deg90, False, "j3"),
    ]
    base_params = _base_parameters(base or PAPER_BASE, 20e-3, 0.2)
    couplings = (Coupling("dtheta2", Target.joint("j4"), 0, Motion.RZ, -1.0),)
    return ParameterSet(tuple(base_params + free + fixed), couplings, name="paper")


def make_preset(
    name: str, robot: Robot, position_only: bool = False, base: Mapping[str, float] | None = None
) -> ParameterSet:
    """A preset by name, or a TOML file path.

    Raises:
        UsageError: Unknown preset name (the message lists the valid ones).
    """
    if name == "paper":
        if position_only:
            raise UsageError("the 'paper' preset needs full poses (x..qw), the data is position-only")
        return paper_preset(robot, base)
    if name == "offsets":
        return offsets_preset(robot, position_only)
    if name == "placements":
        return placements_preset(robot, position_only)
    if name == "registration":
        return registration_preset(robot, position_only)
    if name == "compliance":
        return compliance_preset(robot, position_only)
    if name.endswith(".toml") or Path(name).is_file():
        return load_toml(Path(name), robot, position_only, base)
    raise UsageError(f"unknown preset {name!r}: expected one of {', '.join(PRESETS)} or a .toml file")


def load_toml(
    path: Path, robot: Robot, position_only: bool = False, base: Mapping[str, float] | None = None
) -> ParameterSet:
    """A user-defined parameter set from a TOML file.

    The file starts from a preset and changes it::

        preset = "placements"            # required: a preset to start from
        free = ["a2", "X"]               # optional: only these are free ...
        fixed = ["tool.rz"]              # ... or: these are fixed
        [nominal]                        # optional: nominal values [m, rad]
        X = 1.09
        [bounds]                         # optional: absolute bounds [m, rad]
        a2 = [0.59, 0.62]
        [priors]                         # optional: Gaussian priors [m, rad]
        "shoulder_pan_joint.offset" = { mean = 0.0, std = 0.01 }

    Raises:
        UsageError: The file does not exist.
        ParameterError: Unknown keys or parameter names, values of the wrong type (each named
            with the file).
    """
    if not path.is_file():
        raise UsageError(f"{path}: parameter file not found")
    try:
        doc = tomllib.loads(read_text(path, "parameter file"))
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{path}: not valid TOML ({exc})") from None
    try:
        return _from_toml(doc, robot, position_only, base, path.stem)
    except ParameterError as exc:
        raise ParameterError(f"{path}: {exc}") from None


def _names_list(doc: Mapping, key: str) -> list[str]:
    value = doc[key]
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ParameterError(f'{key!r} must be a list of parameter names, e.g. {key} = ["a2"], got {value!r}')
    return value


def _table(doc: Mapping, key: str) -> Mapping:
    value = doc.get(key, {})
    if not isinstance(value, Mapping):
        raise ParameterError(f"[{key}] must be a table of parameter names, got {value!r}")
    return value


def _from_toml(
    doc: Mapping, robot: Robot, position_only: bool, base: Mapping[str, float] | None, name: str
) -> ParameterSet:
    allowed = {"preset", "free", "fixed", "nominal", "bounds", "priors"}
    unknown = set(doc) - allowed
    if unknown:
        raise ParameterError(f"unknown keys {sorted(unknown)}; allowed: {sorted(allowed)}")
    start = doc.get("preset")
    if start not in PRESETS:
        raise ParameterError(f"'preset' must be one of {', '.join(PRESETS)}, got {start!r}")
    ps = make_preset(start, robot, position_only, base)
    nominal = {}
    for key, value in _table(doc, "nominal").items():
        ps.index(key)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"nominal value of {key} must be a number, got {value!r}")
        nominal[key] = float(value)
    if nominal:
        ps = ps.with_nominal(nominal, recenter_bounds=True)
    if "free" in doc:
        ps = ps.with_free(ps.names, False).with_free(_names_list(doc, "free"), True)
    if "fixed" in doc:
        ps = ps.with_free(_names_list(doc, "fixed"), False)
    params = list(ps.parameters)
    for key, bounds in _table(doc, "bounds").items():
        i = ps.index(key)
        if not (isinstance(bounds, list) and len(bounds) == 2):
            raise ParameterError(f"bounds of {key} must be [lower, upper], got {bounds!r}")
        params[i] = replace(params[i], lower=bounds[0], upper=bounds[1])
    for key, prior in _table(doc, "priors").items():
        i = ps.index(key)
        if not isinstance(prior, Mapping) or "mean" not in prior or "std" not in prior:
            raise ParameterError(f"prior of {key} needs a mean and a std, e.g. {{ mean = 0.0, std = 0.01 }}")
        try:
            params[i] = replace(params[i], prior=Prior(prior["mean"], prior["std"]))
        except ParameterError as exc:
            raise ParameterError(f"prior of {key}: {exc}") from None
    return ParameterSet(tuple(params), ps.couplings, name=name, given=tuple(nominal))
