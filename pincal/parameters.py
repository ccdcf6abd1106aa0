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
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from enum import Enum
from functools import cached_property

import numpy as np

from pincal.exceptions import ParameterError

MOTIONS = ("tx", "ty", "tz", "rx", "ry", "rz")


class Kind(str, Enum):
    """What a parameter belongs to."""

    DH = "dh"
    HAYATI = "hayati"
    OFFSET = "offset"
    PLACEMENT = "placement"
    BASE = "base"
    TOOL = "tool"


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
        if not (math.isfinite(self.mean) and math.isfinite(self.std) and self.std > 0):
            raise ParameterError(f"prior needs a finite mean and a std > 0, got {self}")


@dataclass(frozen=True)
class Parameter:
    """One calibration parameter.

    Attributes:
        name: Unique name (``a2``, ``X``, ``shoulder_pan_joint.offset``).
        kind: What it belongs to (:class:`Kind`).
        target: ``joint:<twin joint>``, ``frame:<frame>`` or ``base``.
        slot: Position of its elementary motion in the target's chain.
        motion: One of ``tx ty tz rx ry rz``.
        nominal: Nominal value [m or rad].
        free: Whether it is estimated.
        lower: Lower bound [m or rad] (``-inf`` for none).
        upper: Upper bound [m or rad] (``inf`` for none).
        prior: Optional Gaussian prior.
        owner: The joint or frame of the robot it describes (for reports).
        reference: The value at which the target's chain reproduces the URDF placement
            (None: the nominal value). Changing the nominal value of a joint or tool parameter
            away from its reference moves the model away from the URDF.
    """

    @property
    def urdf_value(self) -> float:
        """Value reproducing the URDF placement [m or rad]."""
        return self.nominal if self.reference is None else self.reference

    name: str
    kind: Kind
    target: str
    slot: int
    motion: str
    nominal: float
    free: bool = True
    lower: float = -math.inf
    upper: float = math.inf
    prior: Prior | None = None
    owner: str = ""
    reference: float | None = None

    def __post_init__(self) -> None:
        if self.motion not in MOTIONS:
            raise ParameterError(f"parameter {self.name}: motion {self.motion!r} not in {MOTIONS}")
        if not (self.target == "base" or self.target.startswith(("joint:", "frame:"))):
            raise ParameterError(
                f"parameter {self.name}: target {self.target!r} must be 'base', 'joint:<name>' or 'frame:<name>'"
            )
        if not math.isfinite(self.nominal):
            raise ParameterError(f"parameter {self.name}: nominal value must be finite")
        if not self.lower <= self.nominal <= self.upper:
            raise ParameterError(
                f"parameter {self.name}: bounds [{self.lower}, {self.upper}] do not contain "
                f"the nominal value {self.nominal}"
            )

    @property
    def unit(self) -> str:
        """``m`` for translations, ``rad`` for rotations."""
        return "m" if self.motion[0] == "t" else "rad"

    @property
    def bounded(self) -> bool:
        """Whether a finite bound applies."""
        return math.isfinite(self.lower) or math.isfinite(self.upper)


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
    target: str
    slot: int
    motion: str
    multiplier: float


@dataclass(frozen=True)
class ParameterSet:
    """An ordered, named set of calibration parameters.

    Attributes:
        parameters: The parameters, in reporting order.
        couplings: Extra contributions of parameters to other slots.
        name: Preset name.
    """

    parameters: tuple[Parameter, ...]
    couplings: tuple[Coupling, ...] = field(default=())
    name: str = "custom"

    def __post_init__(self) -> None:
        seen: dict[str, Parameter] = {}
        slots: dict[tuple[str, int], Parameter] = {}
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

    def __iter__(self):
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

    @property
    def nominal(self) -> np.ndarray:
        """Nominal values, shape ``(n,)``."""
        return np.array([p.nominal for p in self.parameters])

    @property
    def free_mask(self) -> np.ndarray:
        """Boolean mask of the free parameters."""
        return np.array([p.free for p in self.parameters], dtype=bool)

    @property
    def lower(self) -> np.ndarray:
        """Lower bounds, shape ``(n,)``."""
        return np.array([p.lower for p in self.parameters])

    @property
    def upper(self) -> np.ndarray:
        """Upper bounds, shape ``(n,)``."""
        return np.array([p.upper for p in self.parameters])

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

    def targets(self) -> list[str]:
        """Targets in first-appearance order."""
        seen: dict[str, None] = {}
        for p in self.parameters:
            seen.setdefault(p.target, None)
        for c in self.couplings:
            seen.setdefault(c.target, None)
        return list(seen)
