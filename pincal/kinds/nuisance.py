"""Nuisance parameters: the measured objects' placements as chains of the parameter set.

A nuisance object (a plane, a marker, a sphere's centre, a camera, a target) is a target
``nuisance:<name>`` of the parameter set (:class:`pincal.model.parameters.TargetKind`): the calibration
model's kinematics ignore it, the block that observes it reads its *chain* -- the same product of
elementary motions as every placement (:mod:`pincal.model.chain`), with no fixed prefix: the values
are the placement (like the base's ``X .. Rz``). So its exact body Jacobian ``Gamma``
(``P(v + dv) = P(v) exp6(Gamma dv)``) comes from :func:`pincal.model.chain.chain_jacobian`.

Objects and their parameters (names as reported, ``<id>`` from the CSV):

* a point (marker on the tool ``marker.<id>.x|y|z``, sphere centre ``sphere.<id>.x|y|z``) [m]:
  the chain ``tx ty tz``;
* a plane ``plane.<id>.*``: the chain ``r_i r_j t_k`` (``k`` the axis closest to the nominal
  normal, ``i j`` the others): normal ``n = R e_k``, offset ``d = n . o`` [m] -- the plane is
  ``{x : n . x = d}``, expressed in ``ref``; the chain is singular only for a normal
  perpendicular to ``e_k``, 55 degrees or more away from its nominal;
* a 6-D pose (camera ``camera.<id>.*``, target ``target.*``): ``tx ty tz rz ry rx`` =
  ``Trans(x, y, z) Rz Ry Rx``, reported as ``x y z rx ry rz``;
* a scalar length (an unknown sphere radius ``sphere.<id>.radius``) [m]: the chain ``tx``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from pincal.exceptions import ParameterError
from pincal.geometry.rigid import skew
from pincal.model.chain import chain_jacobian, chain_placement
from pincal.model.parameters import Kind, Motion, Parameter, ParameterSet, Target

_POSE_SLOTS = (Motion.TX, Motion.TY, Motion.TZ, Motion.RZ, Motion.RY, Motion.RX)
_POSE_SUFFIX = {Motion.TX: "x", Motion.TY: "y", Motion.TZ: "z", Motion.RX: "rx", Motion.RY: "ry", Motion.RZ: "rz"}
_REPORT_6D = (Motion.TX, Motion.TY, Motion.TZ, Motion.RX, Motion.RY, Motion.RZ)


# -- building nuisance parameters --------------------------------------------------------------


def point_parameters(name: str, xyz: Sequence[float] | np.ndarray, owner: str) -> list[Parameter]:
    """``name.x name.y name.z`` of a point [m] (target ``nuisance:<name>``)."""
    target = Target.nuisance(name)
    return [
        Parameter(f"{name}.{a}", Kind.NUISANCE, target, k, m, float(v), owner=owner)
        for k, (a, m, v) in enumerate(zip("xyz", _POSE_SLOTS[:3], xyz, strict=True))
    ]


def length_parameter(name: str, value: float, owner: str) -> Parameter:
    """A scalar length ``name`` [m] (target ``nuisance:<name>``, one ``tx`` slot)."""
    return Parameter(name, Kind.NUISANCE, Target.nuisance(name), 0, Motion.TX, float(value), owner=owner)


def pose_parameters(name: str, T: pin.SE3, owner: str) -> list[Parameter]:
    """``name.x .. name.rz`` of a 6-D pose ``T`` (``Trans * Rz Ry Rx``) [m, rad]."""
    rpy = pin.rpy.matrixToRpy(T.rotation)
    values = dict(zip(_POSE_SLOTS, (*T.translation, rpy[2], rpy[1], rpy[0]), strict=True))
    target = Target.nuisance(name)
    by_motion = {
        m: Parameter(f"{name}.{_POSE_SUFFIX[m]}", Kind.NUISANCE, target, k, m, float(values[m]), owner=owner)
        for k, m in enumerate(_POSE_SLOTS)
    }
    return [by_motion[m] for m in _REPORT_6D]


def plane_parameters(name: str, normal: np.ndarray, offset: float, owner: str) -> list[Parameter]:
    """The chain ``r_i r_j t_k`` of the plane ``{x : n . x = offset}`` (see the module docstring)."""
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    k = int(np.argmax(np.abs(n)))
    i, j = (k + 1) % 3, (k + 2) % 3
    # (k, i, j) is cyclic: R_i(a) R_j(b) e_k = sin(b) e_i - cos(b) sin(a) e_j + cos(b) cos(a) e_k
    b = float(np.arcsin(np.clip(n[i], -1.0, 1.0)))
    a = float(np.arctan2(-n[j], n[k]))
    motions = (Motion("r" + "xyz"[i]), Motion("r" + "xyz"[j]), Motion("t" + "xyz"[k]))
    target = Target.nuisance(name)
    names = (f"{name}.a", f"{name}.b", f"{name}.d")
    return [
        Parameter(nm, Kind.NUISANCE, target, s, m, float(v), owner=owner)
        for s, (nm, m, v) in enumerate(zip(names, motions, (a, b, offset), strict=True))
    ]


def with_parameters(ps: ParameterSet, extra: Sequence[Parameter]) -> ParameterSet:
    """``ps`` with ``extra`` appended (the same couplings, name and given values)."""
    if not extra:
        return ps
    return ParameterSet(tuple(ps.parameters) + tuple(extra), ps.couplings, name=ps.name, given=ps.given)


# -- reading them in a block -------------------------------------------------------------------


@dataclass(frozen=True)
class NuisanceChain:
    """The chain of one nuisance object in a parameter set.

    Attributes:
        target: Its target.
        index: Parameter indices of its slots, in slot order.
        motions: The slots' motions.
    """

    target: Target
    index: np.ndarray
    motions: tuple[Motion, ...]

    @classmethod
    def of(cls, parameters: ParameterSet, name: str) -> NuisanceChain:
        """The chain of ``nuisance:<name>``.

        Raises:
            ParameterError: The set has no such object.
        """
        target = Target.nuisance(name)
        slots = sorted((p.slot, i, p.motion) for i, p in enumerate(parameters) if p.target == target)
        if not slots:
            raise ParameterError(f"the parameter set has no parameters of {target} (build it with the kind's block)")
        return cls(target, np.array([i for _, i, _ in slots], dtype=int), tuple(m for _, _, m in slots))

    def values(self, theta: np.ndarray) -> np.ndarray:
        """The slot values [m, rad]."""
        return np.asarray(theta, dtype=float)[self.index]

    def placement(self, theta: np.ndarray) -> pin.SE3:
        """The object's placement in its frame (``ref``, or ``ee`` for objects on the tool)."""
        return chain_placement(self.motions, tuple(self.values(theta)))

    def jacobian(self, theta: np.ndarray) -> np.ndarray:
        """Body Jacobian ``Gamma``, shape ``(6, n_slots)``."""
        return chain_jacobian(self.motions, tuple(self.values(theta)))


def positions(columns: np.ndarray, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where the parameters ``index`` sit among ``columns``: ``(position in columns, position in index)``."""
    where = {int(c): k for k, c in enumerate(columns)}
    pairs = [(where[int(c)], k) for k, c in enumerate(index) if int(c) in where]
    if not pairs:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    a, b = zip(*pairs, strict=True)
    return np.array(a, dtype=int), np.array(b, dtype=int)


def point_twist(R: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``d(R x + p) / xi = R [I, -[x]x]`` for a body twist ``xi = [v; w]`` of ``(R, p)``, shape ``(..., 3, 6)``.

    Args:
        R: Rotations, shape ``(..., 3, 3)``.
        x: Points in the moving frame, shape ``(..., 3)``.
    """
    S = np.broadcast_to(skew(np.asarray(x, dtype=float)), R.shape)
    A = np.concatenate([np.broadcast_to(np.eye(3), R.shape), -S], axis=-1)
    return R @ A
