"""Calibration parameters as data.

Every calibration parameter is the value of one *elementary motion* (a translation along or a
rotation about an axis) in the placement chain of one *target*:

* ``joint:<name>`` -- the placement ``T_parent_joint`` of a twin joint (``model.jointPlacements``),
* ``frame:<name>`` -- the placement of a frame in its parent joint (the tool frame),
* ``base`` -- ``T_base_ref``, the pose of the measurement reference frame in the robot's base.

A target's placement is ``N * prod_k exp(xi_k * v_k)`` over its slots ``k`` in order, with ``N``
fixed so that nominal values reproduce the URDF. A slot's value ``v_k`` is its parameter's
value plus any :class:`Coupling` contributions (the parallelogram: theta3 = -(theta2 + dtheta2)).
So DH rows (eq. 1), Hayati rows (eq. 2), joint zero offsets, 6-D corrections and base/tool
frames are all the same kind of object, and one chain rule serves them all.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from enum import Enum
from functools import cached_property
from typing import Any

import numpy as np
import pinocchio as pin

from pincal.exceptions import ParameterError
from pincal.geometry.rigid import se3_to_xyzrpy, xyzrpy_to_se3

#: The base parameters: ``T_base_ref`` as ``X Y Z`` [m] and ``Rx Ry Rz`` [rad] (``R = Rz Ry Rx``).
BASE_NAMES = ("X", "Y", "Z", "Rx", "Ry", "Rz")


def base_values(T_base_ref: pin.SE3) -> dict[str, float]:
    """The six base parameters (:data:`BASE_NAMES`) of ``T_base_ref`` [m, rad]."""
    return {n: float(v) for n, v in zip(BASE_NAMES, se3_to_xyzrpy(T_base_ref), strict=True)}


def base_pose(values: Mapping[str, float]) -> pin.SE3:
    """``T_base_ref`` from the six base parameters (missing ones are 0) [m, rad]."""
    return xyzrpy_to_se3([float(values.get(n, 0.0)) for n in BASE_NAMES])


class _Text(str, Enum):
    """An enum of strings that prints as its value (``tx``, not ``Motion.TX``)."""

    def __str__(self) -> str:
        return str(self.value)

    def __format__(self, spec: str) -> str:
        return format(str(self.value), spec)


class Motion(_Text):
    """An elementary motion: a translation along or a rotation about a coordinate axis."""

    TX = "tx"
    TY = "ty"
    TZ = "tz"
    RX = "rx"
    RY = "ry"
    RZ = "rz"

    @property
    def axis(self) -> int:
        """Axis index: 0 for x, 1 for y, 2 for z."""
        return "xyz".index(self.value[1])

    @property
    def is_translation(self) -> bool:
        """True for ``tx ty tz``."""
        return self.value[0] == "t"

    @property
    def unit(self) -> str:
        """``m`` for translations, ``rad`` for rotations."""
        return "m" if self.is_translation else "rad"


#: The motions in their conventional order.
MOTIONS = tuple(Motion)


class TargetKind(_Text):
    """What a target's placement is."""

    JOINT = "joint"  # T_parent_joint of a twin joint (model.jointPlacements)
    FRAME = "frame"  # the placement of a frame in its parent joint (the tool frame)
    BASE = "base"  # T_base_ref, the measurement reference frame in the robot's base
    # Something measured, not the robot (a plane, a marker, a camera): the kinematics ignore it,
    # the measurement block that owns it reads its chain (pincal.kinds.base).
    NUISANCE = "nuisance"
    # A joint's compliance, 1 / its stiffness (>= 0): the joint sags about (along) its axis by the
    # parameter times the gravity torque (force) its drive holds at each configuration
    # (pincal.model.calibration_model).
    COMPLIANCE = "compliance"


@dataclass(frozen=True)
class Target:
    """A placement that parameters perturb: a twin joint, a frame, the base or a nuisance object.

    Written ``joint:<name>``, ``frame:<name>``, ``nuisance:<name>`` or ``base`` in files
    (:meth:`parse`, ``str()``). A nuisance target is the placement (or point) of something the
    measurement sees but the robot's kinematics do not contain: a plane, a marker on the tool, a
    camera; its parameters are identified and reported like the robot's.

    Attributes:
        kind: Joint, frame or base.
        name: The joint or frame name (empty for the base).
    """

    kind: TargetKind
    name: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", TargetKind(self.kind))
        if (self.kind == TargetKind.BASE) != (self.name == ""):
            raise ParameterError(f"target {self.kind.value!r} with name {self.name!r}: only the base has no name")

    @classmethod
    def joint(cls, name: str) -> Target:
        """The placement of twin joint ``name``."""
        return cls(TargetKind.JOINT, name)

    @classmethod
    def frame(cls, name: str) -> Target:
        """The placement of frame ``name`` in its parent joint."""
        return cls(TargetKind.FRAME, name)

    @classmethod
    def compliance(cls, joint: str) -> Target:
        """The compliance of twin joint ``joint`` (its deflection under gravity)."""
        return cls(TargetKind.COMPLIANCE, joint)

    @classmethod
    def nuisance(cls, name: str) -> Target:
        """The placement of nuisance object ``name`` (``plane p1``, ``marker m1``, ...)."""
        return cls(TargetKind.NUISANCE, name)

    @classmethod
    def parse(cls, text: str) -> Target:
        """A target from ``joint:<name>``, ``frame:<name>``, ``nuisance:<name>`` or ``base``.

        Raises:
            ParameterError: Any other text.
        """
        if text == "base":
            return BASE
        kind, sep, name = str(text).partition(":")
        if sep and name and kind in ("joint", "frame", "nuisance", "compliance"):
            return cls(TargetKind(kind), name)
        raise ParameterError(
            f"target {text!r} must be 'base', 'joint:<name>', 'frame:<name>', 'nuisance:<name>' or 'compliance:<joint>'"
        )

    def __str__(self) -> str:
        return "base" if self.kind == TargetKind.BASE else f"{self.kind.value}:{self.name}"


#: The base target (``T_base_ref``).
BASE = Target(TargetKind.BASE)


class Kind(_Text):
    """What a parameter belongs to."""

    DH = "dh"
    HAYATI = "hayati"
    OFFSET = "offset"
    PLACEMENT = "placement"
    BASE = "base"
    TOOL = "tool"
    NUISANCE = "nuisance"  # a measured object's parameter (plane, marker, camera, ...)
    COMPLIANCE = "compliance"  # a joint's sag per unit of gravity torque, 1 / stiffness [rad/Nm] (or [m/N]), >= 0


@dataclass(frozen=True)
class Prior:
    """Gaussian prior on a parameter.

    Attributes:
        mean: Prior mean [m or rad].
        std: Prior standard deviation [m or rad], > 0.
    """

    mean: float
    std: float

    def __post_init__(self) -> None:
        for what in ("mean", "std"):
            v = getattr(self, what)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ParameterError(f"prior {what} must be a finite number, got {v!r}")
        if not self.std > 0:
            raise ParameterError(f"prior std must be > 0, got {self.std!r}")


def _member(enum: type[_Text], value: object, what: str):
    if type(value) is enum:
        return value
    try:
        return enum(value)
    except ValueError:
        raise ParameterError(f"{what} {value!r} not in {', '.join(m.value for m in enum)}") from None


def _number(value: object, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ParameterError(f"{what} must be a number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class Parameter:
    """One calibration parameter.

    Attributes:
        name: Unique name (``a2``, ``X``, ``shoulder_pan_joint.offset``).
        kind: What it belongs to (:class:`Kind`).
        target: The placement it perturbs (:class:`Target`; ``"joint:j2"``-style text is accepted).
        slot: Position of its elementary motion in the target's chain.
        motion: Its elementary motion (:class:`Motion`; ``"tx"``-style text is accepted).
        nominal: Nominal value [m or rad].
        free: Whether it is estimated.
        lower: Lower bound [m or rad] (``-inf`` for none).
        upper: Upper bound [m or rad] (``inf`` for none).
        prior: Optional Gaussian prior.
        owner: The joint or frame of the robot it describes (for reports; a joint's zero offset
            is found through it, :meth:`ParameterSet.joint_offset`).
        reference: The value at which the target's chain reproduces the URDF placement
            (None: the nominal value). Changing the nominal value of a joint or tool parameter
            away from its reference moves the model away from the URDF.
    """

    name: str
    kind: Kind
    target: Target
    slot: int
    motion: Motion
    nominal: float
    free: bool = True
    lower: float = -math.inf
    upper: float = math.inf
    prior: Prior | None = None
    owner: str = ""
    reference: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ParameterError(f"a parameter name must be a non-empty string, got {self.name!r}")
        object.__setattr__(self, "motion", _member(Motion, self.motion, f"parameter {self.name}: motion"))
        object.__setattr__(self, "kind", _member(Kind, self.kind, f"parameter {self.name}: kind"))
        if not isinstance(self.target, Target):
            try:
                object.__setattr__(self, "target", Target.parse(self.target))
            except ParameterError as exc:
                raise ParameterError(f"parameter {self.name}: {exc}") from None
        nominal = _number(self.nominal, f"parameter {self.name}: the nominal value")
        lower = _number(self.lower, f"parameter {self.name}: the lower bound")
        upper = _number(self.upper, f"parameter {self.name}: the upper bound")
        object.__setattr__(self, "nominal", nominal)
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)
        if not math.isfinite(nominal):
            raise ParameterError(f"parameter {self.name}: nominal value must be finite, got {nominal}")
        if math.isnan(lower) or math.isnan(upper):
            raise ParameterError(f"parameter {self.name}: bounds must be numbers or +-inf, got [{lower}, {upper}]")
        if lower > upper:
            raise ParameterError(f"parameter {self.name}: bounds [{lower}, {upper}] are inverted (lower > upper)")
        if not lower <= nominal <= upper:
            raise ParameterError(
                f"parameter {self.name}: bounds [{lower}, {upper}] do not contain the nominal value {nominal}"
            )

    @property
    def urdf_value(self) -> float:
        """Value reproducing the URDF placement [m or rad]."""
        return self.nominal if self.reference is None else self.reference

    @property
    def unit(self) -> str:
        """``m`` for translations, ``rad`` for rotations; ``rad/Nm`` (``m/N``) for a compliance."""
        if self.kind == Kind.COMPLIANCE:
            return "m/N" if self.motion.is_translation else "rad/Nm"
        return self.motion.unit

    @property
    def bounded(self) -> bool:
        """Whether a finite bound applies."""
        return math.isfinite(self.lower) or math.isfinite(self.upper)

    def to_dict(self) -> dict[str, Any]:
        """The parameter as JSON-ready data (infinite bounds as None)."""
        return {
            "name": self.name,
            "kind": self.kind.value,
            "target": str(self.target),
            "slot": self.slot,
            "motion": self.motion.value,
            "nominal": self.nominal,
            "free": self.free,
            "lower": self.lower if math.isfinite(self.lower) else None,
            "upper": self.upper if math.isfinite(self.upper) else None,
            "prior": None if self.prior is None else {"mean": self.prior.mean, "std": self.prior.std},
            "owner": self.owner,
            "reference": self.reference,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Parameter:
        """Inverse of :meth:`to_dict`.

        Raises:
            ParameterError: Missing or malformed fields (named).
        """
        if not isinstance(data, Mapping):
            raise ParameterError(f"a parameter must be an object, got {data!r}")
        name = data.get("name", "?")
        try:
            prior = data.get("prior")
            lower, upper = data.get("lower"), data.get("upper")
            slot = data["slot"]
            if isinstance(slot, bool) or not isinstance(slot, int):
                raise ParameterError(f"parameter {name}: slot must be an integer, got {slot!r}")
            return cls(
                name=data["name"],
                kind=data["kind"],
                target=data["target"],
                slot=slot,
                motion=data["motion"],
                nominal=data["nominal"],
                free=bool(data.get("free", True)),
                lower=-math.inf if lower is None else lower,
                upper=math.inf if upper is None else upper,
                prior=None if prior is None else Prior(prior["mean"], prior["std"]),
                owner=str(data.get("owner", "")),
                reference=None if data.get("reference") is None else _number(data["reference"], f"{name}: reference"),
            )
        except (KeyError, TypeError) as exc:
            raise ParameterError(f"parameter {name}: missing or malformed field {exc}") from None


@dataclass(frozen=True)
class Coupling:
    """Adds ``multiplier * value(source)`` to the slot ``slot`` of ``target``.

    Attributes:
        source: Name of the parameter that drives the slot.
        target: Target whose chain holds the slot.
        slot: Slot index in that chain.
        motion: Motion of the slot (checked against the chain).
        multiplier: Factor [-] (the mimic multiplier).
    """

    source: str
    target: Target
    slot: int
    motion: Motion
    multiplier: float

    def __post_init__(self) -> None:
        if not isinstance(self.target, Target):
            object.__setattr__(self, "target", Target.parse(self.target))
        object.__setattr__(self, "motion", Motion(self.motion))
        object.__setattr__(self, "multiplier", _number(self.multiplier, f"coupling {self.source}: multiplier"))

    def to_dict(self) -> dict[str, Any]:
        """The coupling as JSON-ready data."""
        return {
            "source": self.source,
            "target": str(self.target),
            "slot": self.slot,
            "motion": self.motion.value,
            "multiplier": self.multiplier,
        }


@dataclass(frozen=True)
class ParameterSet:
    """An ordered, named set of calibration parameters.

    Attributes:
        parameters: The parameters, in reporting order.
        couplings: Extra contributions of parameters to other slots.
        name: Preset name.
        given: Parameters whose nominal value the user gave (a TOML ``[nominal]`` table): a
            registration starts from them instead of replacing them.
    """

    parameters: tuple[Parameter, ...]
    couplings: tuple[Coupling, ...] = field(default=())
    name: str = "custom"
    given: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        # a set is immutable: a list given for either tuple is copied into one
        object.__setattr__(self, "parameters", tuple(self.parameters))
        object.__setattr__(self, "couplings", tuple(self.couplings))
        seen: dict[str, Parameter] = {}
        slots: dict[tuple[Target, int], Parameter] = {}
        for p in self.parameters:
            if p.name in seen:
                raise ParameterError(f"parameter name {p.name!r} appears twice")
            seen[p.name] = p
            key = (p.target, p.slot)
            if key in slots:
                raise ParameterError(f"parameters {slots[key].name!r} and {p.name!r} share slot {p.slot} of {p.target}")
            slots[key] = p
        for c in self.couplings:
            if c.source not in seen:
                raise ParameterError(f"coupling from unknown parameter {c.source!r}")
            holder = slots.get((c.target, c.slot))
            if holder is not None and holder.motion != c.motion:
                raise ParameterError(
                    f"coupling {c.source} -> {c.target}[{c.slot}] is a {c.motion} but the slot "
                    f"holds {holder.name} ({holder.motion})"
                )

    # -- lookup ------------------------------------------------------------------------------

    @cached_property
    def names(self) -> tuple[str, ...]:
        """All parameter names, in order."""
        return tuple(p.name for p in self.parameters)

    @cached_property
    def _index(self) -> dict[str, int]:
        return {p.name: i for i, p in enumerate(self.parameters)}

    @property
    def free_names(self) -> tuple[str, ...]:
        """Names of the free parameters, in order."""
        return tuple(p.name for p in self.parameters if p.free)

    def __len__(self) -> int:
        return len(self.parameters)

    def __iter__(self) -> Iterator[Parameter]:
        return iter(self.parameters)

    def index(self, name: str) -> int:
        """Position of parameter ``name``.

        Raises:
            ParameterError: No such parameter (the message lists the valid names).
        """
        i = self._index.get(name)
        if i is not None:
            return i
        raise ParameterError(f"unknown parameter {name!r}; parameters are: {', '.join(self.names)}")

    def __getitem__(self, name: str) -> Parameter:
        return self.parameters[self.index(name)]

    # -- vectors -----------------------------------------------------------------------------

    @cached_property
    def _vectors(self) -> dict[str, np.ndarray]:
        # built once (a set is frozen); the properties hand out copies, which callers may change
        ps = self.parameters
        return {
            "nominal": np.array([p.nominal for p in ps], dtype=float),
            "free": np.array([p.free for p in ps], dtype=bool),
            "lower": np.array([p.lower for p in ps], dtype=float),
            "upper": np.array([p.upper for p in ps], dtype=float),
            "metres": np.array([p.unit == "m" for p in ps], dtype=bool),
        }

    @property
    def nominal(self) -> np.ndarray:
        """Nominal values, shape ``(n,)``."""
        return self._vectors["nominal"].copy()

    @property
    def free_mask(self) -> np.ndarray:
        """Boolean mask of the free parameters."""
        return self._vectors["free"].copy()

    @property
    def lower(self) -> np.ndarray:
        """Lower bounds, shape ``(n,)``."""
        return self._vectors["lower"].copy()

    @property
    def upper(self) -> np.ndarray:
        """Upper bounds, shape ``(n,)``."""
        return self._vectors["upper"].copy()

    @property
    def metres(self) -> np.ndarray:
        """Boolean mask of the parameters in metres (the others are in radians)."""
        return self._vectors["metres"].copy()

    def values(self, overrides: Mapping[str, float] | None = None) -> np.ndarray:
        """Nominal values with some replaced by name."""
        v = self.nominal
        for name, value in (overrides or {}).items():
            v[self.index(name)] = float(value)
        return v

    # -- derived sets ------------------------------------------------------------------------

    def _replace_params(self, new: Iterable[Parameter]) -> ParameterSet:
        return replace(self, parameters=tuple(new))

    def with_free(self, names: Sequence[str], free: bool) -> ParameterSet:
        """A copy with the named parameters freed or fixed."""
        idx = {self.index(n) for n in names}
        return self._replace_params(replace(p, free=free) if i in idx else p for i, p in enumerate(self.parameters))

    def with_nominal(self, values: Mapping[str, float], recenter_bounds: bool = False) -> ParameterSet:
        """A copy with new nominal values (optionally moving the bounds with them).

        The URDF reference of each parameter is kept, so new nominal values describe a robot
        that differs from the URDF by the change (e.g. a registered tool point).
        """
        out = []
        for p in self.parameters:
            if p.name in values:
                v = float(values[p.name])
                ref = p.urdf_value
                if recenter_bounds:
                    shift = v - p.nominal
                    p = replace(p, nominal=v, lower=p.lower + shift, upper=p.upper + shift, reference=ref)
                else:
                    p = replace(p, nominal=v, reference=ref)
            out.append(p)
        for name in values:
            self.index(name)
        return self._replace_params(out)

    def with_bounds(self, translation: float, rotation: float, kinds: Iterable[Kind]) -> ParameterSet:
        """A copy with symmetric bounds ``nominal +- translation`` [m] / ``+- rotation`` [rad]."""
        kinds = set(kinds)
        out = []
        for p in self.parameters:
            if p.kind in kinds:
                half = translation if p.unit == "m" else rotation
                p = replace(p, lower=p.nominal - half, upper=p.nominal + half)
            out.append(p)
        return self._replace_params(out)

    def targets(self) -> list[Target]:
        """Targets in first-appearance order."""
        seen: dict[Target, None] = {}
        for p in self.parameters:
            seen.setdefault(p.target, None)
        for c in self.couplings:
            seen.setdefault(c.target, None)
        return list(seen)

    def joint_offset(self, joint: str) -> Parameter | None:
        """The zero offset of ``joint``: the rotation at slot 0 of a chain it owns, or None.

        DH and Hayati rows start with ``Rz(dtheta)`` about the joint's axis, and ``offsets``
        parameters are that one rotation: all are found through the parameter's owner.
        """
        for p in self.parameters:
            if p.owner == joint and p.slot == 0 and not p.motion.is_translation and p.kind in _OFFSET_KINDS:
                return p
        return None

    # -- data ----------------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """The set as JSON-ready data: enough to rebuild it with :meth:`from_dict`."""
        return {
            "name": self.name,
            "parameters": [p.to_dict() for p in self.parameters],
            "couplings": [c.to_dict() for c in self.couplings],
            "given": list(self.given),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ParameterSet:
        """Inverse of :meth:`to_dict`.

        Raises:
            ParameterError: Malformed data (the field is named).
        """
        if not isinstance(data, Mapping) or not isinstance(data.get("parameters"), list):
            raise ParameterError("a parameter set needs a list 'parameters'")
        couplings = data.get("couplings", [])
        if not isinstance(couplings, list):
            raise ParameterError("'couplings' must be a list")
        try:
            cs = tuple(Coupling(c["source"], c["target"], c["slot"], c["motion"], c["multiplier"]) for c in couplings)
        except (KeyError, TypeError, ValueError) as exc:
            raise ParameterError(f"malformed coupling ({exc})") from None
        params = tuple(Parameter.from_dict(p) for p in data["parameters"])
        given = data.get("given", [])
        if not isinstance(given, list) or not all(isinstance(g, str) for g in given):
            raise ParameterError("'given' must be a list of parameter names")
        return cls(params, cs, name=str(data.get("name", "custom")), given=tuple(given))


_OFFSET_KINDS = (Kind.DH, Kind.HAYATI, Kind.OFFSET)
