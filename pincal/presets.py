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

import math
import sys
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path

import pinocchio as pin

from pincal.exceptions import ParameterError, UsageError
from pincal.paper_data import PAPER_BASE
from pincal.parameters import Coupling, Kind, Parameter, ParameterSet, Prior
from pincal.robot import Robot

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

PRESETS = ("paper", "offsets", "placements", "registration")

_BASE_SLOTS = (("X", "tx"), ("Y", "ty"), ("Z", "tz"), ("Rz", "rz"), ("Ry", "ry"), ("Rx", "rx"))
_REPORT_ORDER_6D = ("x", "y", "z", "rx", "ry", "rz")


def _base_parameters(nominal: Mapping[str, float], half_t: float, half_r: float) -> list[Parameter]:
    params = {}
    for slot, (name, mot) in enumerate(_BASE_SLOTS):
        v = float(nominal.get(name, 0.0))
        half = half_t if mot[0] == "t" else half_r
        params[name] = Parameter(name, Kind.BASE, "base", slot, mot, v, True, v - half, v + half, owner="base")
    return [params[n] for n in ("X", "Y", "Z", "Rx", "Ry", "Rz")]


def _six_d(prefix: str, kind: Kind, target: str, owner: str, first_slot: int = 0) -> list[Parameter]:
    by_motion = {}
    for k, (suffix, mot) in enumerate(
        (("x", "tx"), ("y", "ty"), ("z", "tz"), ("rz", "rz"), ("ry", "ry"), ("rx", "rx"))
    ):
        by_motion[suffix] = Parameter(f"{prefix}.{suffix}", kind, target, first_slot + k, mot, 0.0, owner=owner)
    return [by_motion[s] for s in _REPORT_ORDER_6D]


def _tool_parameters(robot: Robot, position_only: bool) -> list[Parameter]:
    target = f"frame:{robot.frame}"
    if position_only:
        return [
            Parameter(f"tool.{a}", Kind.TOOL, target, k, f"t{a}", 0.0, owner=robot.frame) for k, a in enumerate("xyz")
        ]
    return _six_d("tool", Kind.TOOL, target, robot.frame)


def _axis_motion(robot: Robot, joint: str) -> str:
    jm = robot.twin.joints[robot.twin_joint_id(joint)]
    short = jm.shortname()
    for suffix, mot in (("RX", "rx"), ("RY", "ry"), ("RZ", "rz"), ("PX", "tx"), ("PY", "ty"), ("PZ", "tz")):
        if short.endswith(suffix):
            return mot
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
                couplings.append(Coupling(p.name, f"joint:{c.joint}", 0, _axis_motion(robot, c.joint), c.multiplier))
    return couplings


def offsets_preset(robot: Robot, position_only: bool = False) -> ParameterSet:
    """Zero offset of every independent joint on the chain + base + tool."""
    on_chain = set(chain_joints(robot))
    params = [
        Parameter(f"{j}.offset", Kind.OFFSET, f"joint:{j}", 0, _axis_motion(robot, j), 0.0, owner=j)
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
        params += _six_d(j, Kind.PLACEMENT, f"joint:{j}", j)
    params += _base_parameters({}, math.inf, math.inf) + _tool_parameters(robot, position_only)
    return ParameterSet(tuple(_unbounded(p) for p in params), name="placements")


def registration_preset(robot: Robot, position_only: bool = False) -> ParameterSet:
    """Base frame + tool frame only: the rigid registration of the nominal model."""
    params = _base_parameters({}, math.inf, math.inf) + _tool_parameters(robot, position_only)
    return ParameterSet(tuple(_unbounded(p) for p in params), name="registration")


def _unbounded(p: Parameter) -> Parameter:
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

    def P(name, kind, target, slot, mot, nominal, free=True, owner=""):
        half = t if mot[0] == "t" else r
        lo, hi = (nominal - half, nominal + half) if free else (-math.inf, math.inf)
        return Parameter(name, kind, target, slot, mot, nominal, free, lo, hi, owner=owner)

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
    couplings = (Coupling("dtheta2", "joint:j4", 0, "rz", -1.0),)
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
        ParameterError: Unknown keys or parameter names (named in the message).
    """
    if not path.is_file():
        raise UsageError(f"{path}: parameter file not found")
    try:
        doc = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{path}: not valid TOML ({exc})") from None
    allowed = {"preset", "free", "fixed", "nominal", "bounds", "priors"}
    unknown = set(doc) - allowed
    if unknown:
        raise ParameterError(f"{path}: unknown keys {sorted(unknown)}; allowed: {sorted(allowed)}")
    start = doc.get("preset")
    if start not in PRESETS:
        raise ParameterError(f"{path}: 'preset' must be one of {', '.join(PRESETS)}, got {start!r}")
    ps = make_preset(start, robot, position_only, base)
    try:
        if "nominal" in doc:
            ps = ps.with_nominal({k: float(v) for k, v in doc["nominal"].items()}, recenter_bounds=True)
        if "free" in doc:
            ps = ps.with_free(ps.names, False).with_free(list(doc["free"]), True)
        if "fixed" in doc:
            ps = ps.with_free(list(doc["fixed"]), False)
        params = list(ps.parameters)
        for name, bounds in doc.get("bounds", {}).items():
            i = ps.index(name)
            if not (isinstance(bounds, list) and len(bounds) == 2):
                raise ParameterError(f"bounds of {name} must be [lower, upper]")
            params[i] = replace(params[i], lower=float(bounds[0]), upper=float(bounds[1]))
        for name, prior in doc.get("priors", {}).items():
            i = ps.index(name)
            params[i] = replace(params[i], prior=Prior(float(prior["mean"]), float(prior["std"])))
    except (KeyError, TypeError, ValueError) as exc:
        raise ParameterError(f"{path}: {exc}") from None
    except ParameterError as exc:
        raise ParameterError(f"{path}: {exc}") from None
    return ParameterSet(tuple(params), ps.couplings, name=path.stem)


def rpy_to_base(X: float, Y: float, Z: float, Rx: float, Ry: float, Rz: float) -> pin.SE3:
    """``T_base_ref`` from ``X Y Z`` [m] and ``Rx Ry Rz`` [rad] (``R = Rz Ry Rx``)."""
    import numpy as np  # noqa: PLC0415

    return pin.SE3(pin.rpy.rpyToMatrix(Rx, Ry, Rz), np.array([X, Y, Z]))


def base_to_rpy(T: pin.SE3) -> dict[str, float]:
    """``X Y Z Rx Ry Rz`` [m, rad] of ``T_base_ref``."""
    rx, ry, rz = pin.rpy.matrixToRpy(T.rotation)
    x, y, z = T.translation
    return {"X": float(x), "Y": float(y), "Z": float(z), "Rx": float(rx), "Ry": float(ry), "Rz": float(rz)}
