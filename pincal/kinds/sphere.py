"""The ``sphere`` kind: a ball bar or a fixed pivot -- the tool point on a sphere.

Sphere ``s`` has its centre ``c`` in ``ref`` (nuisance ``sphere.<s>.x|y|z`` [m]) and a radius
``rho``: known (the bar's calibrated length, from the settings) or unknown (nuisance
``sphere.<s>.radius`` [m]). With the tool point ``p`` of the predicted ``T_ref_ee = (R, p)``::

    e = |p - c| - rho                      [m]
    de/dtheta = u^T R v                    (robot; u = (p - c) / |p - c|, [v; w] = G dtheta)
    de/dc = -u^T,   de/drho = -1           (nuisance)

Rows are ``e / sigma``. A known radius fixes the scale of the robot's lengths; with unknown
radii a uniform scaling of every length is not seen (the analysis names the group).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pincal.exceptions import DataError
from pincal.kinds.base import KindBlock, Simulation, TableKind, contacts, reach
from pincal.kinds.nuisance import NuisanceChain, length_parameter, point_parameters, positions
from pincal.kinds.observations import KindSettings, Observations, min_per_object, toml_number, toml_table
from pincal.kinds.plane import tool_points
from pincal.model.calibration_model import CalibrationModel
from pincal.model.parameters import Parameter, ParameterSet

#: The simulated ball bar's length [m].
BAR_LENGTH = 0.2


@dataclass(frozen=True)
class SphereSettings(KindSettings):
    """Ball-bar settings.

    Attributes:
        radii: Known sphere radii [m] by sphere id (a sphere not listed has an unknown radius).
    """

    radii: Mapping[str, float] = field(default_factory=dict)


def radius_name(sphere: str) -> str:
    """The name of sphere ``sphere``'s unknown radius."""
    return f"sphere.{sphere}.radius"


class SphereBlock(KindBlock):
    """Rows of tool points on spheres (:mod:`pincal.kinds.sphere`).

    Args:
        model: The calibration model; its set holds ``sphere.<id>.x|y|z`` for every sphere and
            ``sphere.<id>.radius`` for those of unknown radius.
        observations: ``sphere`` observations.
        name: What the rows are.
    """

    kind = "sphere"
    unit = "m"

    def __init__(
        self, model: CalibrationModel, observations: Observations, name: str | None = None, sigma: float | None = None
    ):
        super().__init__(model, observations, name, sigma)
        ps: ParameterSet = model.parameters
        radii = getattr(self.data.settings, "radii", {})
        self.centres, self.which = self.objects("sphere", "sphere")
        self.radius: dict[str, float | NuisanceChain] = {
            s: float(radii[s]) if s in radii else NuisanceChain.of(ps, radius_name(s)) for s in self.centres
        }

    def residuals(self, theta: np.ndarray, columns: np.ndarray, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """Distances to the spheres ``(n, 1)`` [m] and their Jacobian (module docstring)."""
        R, p, G = self.frames(theta, columns, jacobian)
        e = np.empty((len(self), 1))
        J = np.zeros((len(self), 1, columns.size)) if jacobian else None
        for (s, centre), rows in zip(self.centres.items(), self.which, strict=True):
            rad = self.radius[s]
            rho = rad if isinstance(rad, float) else float(rad.values(theta)[0])
            d = p[rows] - centre.values(theta)
            dist = np.linalg.norm(d, axis=1)
            e[rows, 0] = dist - rho
            if J is None:
                continue
            assert G is not None
            u = d / dist[:, None]
            J[rows, 0, :] = np.einsum("ni,nij,njc->nc", u, R[rows], G[rows, :3, :])
            at, slot = positions(columns, centre.index)
            if at.size:
                J[np.ix_(rows, np.arange(1), at)] = -u[:, None, slot]
            if not isinstance(rad, float):
                at, _ = positions(columns, rad.index)
                J[np.ix_(rows, np.arange(1), at)] = -1.0
        return e, J


class SphereKind(TableKind):
    """A ball bar or a fixed pivot: the tool point on a sphere, ``config,<joints>,sphere``."""

    name = "sphere"
    title = "a ball bar or pivot (tool point on a sphere)"
    base_frame = False  # the spheres' centres are expressed in the robot's base
    tool = 3
    sigma = 0.02e-3  # a ball bar [m]
    id_columns = ("sphere",)
    settings_keys = frozenset({"radius"})
    blind_spots = (
        "a sphere of unknown radius cannot fix the scale of the robot's lengths",
        "distances to a point do not see the tool's orientation",
    )

    def settings(self, doc: Mapping[str, Any], base: KindSettings, where: str) -> SphereSettings:
        """``[radius]``: known radii by sphere id [m], each > 0."""
        table = toml_table(doc, "radius", where, "sphere id = radius [m]")
        radii = {str(k): toml_number(table, k, f"{where}: radius") for k in table}
        bad = [k for k, v in radii.items() if not v > 0]
        if bad:
            raise DataError(f"{where}: radius of sphere {bad[0]} must be > 0 [m], got {radii[bad[0]]}")
        return SphereSettings(base.kind, base.sigma, base.source, radii)

    def settings_lines(self, settings: KindSettings) -> list[str]:
        """The known radii."""
        radii = getattr(settings, "radii", {})
        return ["", "[radius]", *(f'"{k}" = {v!r}' for k, v in radii.items())] if radii else []

    def check(self, obs: Observations, minimum: bool) -> None:
        """Four readings at least per sphere (with ``minimum``)."""
        if minimum:
            min_per_object(obs, "sphere", 4)

    def block(self, model: CalibrationModel, data: Observations, name: str, sigma: float | None = None) -> SphereBlock:
        """A :class:`SphereBlock`."""
        return SphereBlock(model, data, name, sigma)

    def start(
        self, model: CalibrationModel, data: Observations, theta: np.ndarray, register: bool = True
    ) -> tuple[list[Parameter], dict[str, float]]:
        """Each sphere by the algebraic fit ``|x|^2 = 2 c . x + (rho^2 - |c|^2)`` (linear in ``c``, ``k``)."""
        out: list[Parameter] = []
        radii = getattr(data.settings, "radii", {})
        for s, pts in tool_points(model, theta, data, "sphere"):
            A = np.hstack([2 * pts, np.ones((len(pts), 1))])
            sol, *_ = np.linalg.lstsq(A, np.sum(pts**2, axis=1), rcond=None)
            c = sol[:3]
            out += point_parameters(f"sphere.{s}", c, owner=f"sphere {s}")
            if s not in radii:
                rho = float(np.sqrt(max(sol[3] + c @ c, 0.0)))
                out.append(length_parameter(radius_name(s), rho, owner=f"sphere {s}"))
        return out, {}

    def simulate(self, sim: Simulation, n: int, prefix: str) -> Observations:
        """Ball-bar readings: the tool point at the bar length from a pivot placed where the robot reaches."""
        spheres = sim.world.get("sphere")
        if spheres is None:
            points = reach(sim)
            spheres = {"s1": (np.median(points, axis=0) + np.array([0.0, 0.0, -0.05]), BAR_LENGTH)}
            sim.world["sphere"] = spheres
            for k, (c, r) in spheres.items():
                sim.truth[f"sphere {k}"] = {"centre_m": [float(x) for x in c], "radius_m": float(r)}

        def on(c: np.ndarray, rho: float) -> Callable:
            return lambda p, e: (float(np.linalg.norm(p - c) - rho - e), (p - c) / np.linalg.norm(p - c))

        qs, ids = contacts(sim, {k: on(*v) for k, v in spheres.items()}, n)
        settings = SphereSettings(self.name, sim.sigma, None, {k: float(v[1]) for k, v in spheres.items()})
        config, values = np.arange(len(qs)), np.zeros((len(ids), 0))
        return sim.observations(self, np.array(qs), config, (tuple(ids),), values, settings, prefix)


KINDS = (SphereKind(),)
