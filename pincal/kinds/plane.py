"""The ``plane`` kind: the tool point (or a probe sphere's centre) touches one of several planes.

Plane ``j`` is ``{x : n_j . x = d_j}`` in ``ref`` (nuisance ``plane.<j>.a|b|d``, the chain
``r_i r_j t_k`` of :mod:`pincal.kinds.base`: ``P = (R_P, o)``, ``n = R_P e_k``, ``d = n . o``).
A contact at configuration ``q`` puts the tool point ``p`` (the origin of the predicted
``T_ref_ee = (R, p)``) at the probe radius ``r`` from the plane::

    e = n . (p - o) - r                               [m]
    de/dtheta = n^T R v          (robot; xi = [v; w] = G dtheta, body twist of T_ref_ee)
    de/dalpha = (e_k x u) . w_P - e_k . v_P           (plane; [v_P; w_P] = Gamma_P dalpha,
                                                       u = R_P^T (p - o))

from ``dn = R_P (w_P x e_k)`` and ``do = R_P v_P``. Rows are ``e / sigma``. The probe radius only
shifts each plane's offset (``d`` absorbs it); it is kept so that the reported planes are the
touched surfaces. Contacts do not depend on the tool's orientation: a set with tool rotations
is rank deficient in them (the identifiability analysis names them).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from pincal.exceptions import DataError
from pincal.kinds.base import KindBlock, Simulation, TableKind, contacts, reach
from pincal.kinds.nuisance import plane_parameters, positions
from pincal.kinds.observations import KindSettings, Observations, min_per_object, toml_number
from pincal.model.calibration_model import CalibrationModel
from pincal.model.parameters import Parameter

#: The simulated probe: a ball of this radius at the tool point [m].
PROBE_RADIUS = 3e-3


@dataclass(frozen=True)
class PlaneSettings(KindSettings):
    """Plane contacts' settings.

    Attributes:
        probe_radius: Radius of the probe sphere touching the planes [m] (0: a point probe).
    """

    probe_radius: float = 0.0


class PlaneBlock(KindBlock):
    """Rows of plane contacts (:mod:`pincal.kinds.plane`).

    Args:
        model: The calibration model; its set holds ``plane.<id>.*`` for every plane touched.
        observations: ``plane`` observations.
        name: What the rows are.
    """

    kind = "plane"
    unit = "m"

    def __init__(
        self, model: CalibrationModel, observations: Observations, name: str | None = None, sigma: float | None = None
    ):
        super().__init__(model, observations, name, sigma)
        self.planes, self.which = self.objects("plane", "plane")
        settings = self.data.settings
        self.radius = float(settings.probe_radius) if isinstance(settings, PlaneSettings) else 0.0

    def residuals(self, theta: np.ndarray, columns: np.ndarray, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """Signed distances ``(n, 1)`` [m] and their Jacobian (module docstring)."""
        R, p, G = self.frames(theta, columns, jacobian)
        e = np.empty((len(self), 1))
        J = np.zeros((len(self), 1, columns.size)) if jacobian else None
        for chain, rows in zip(self.planes.values(), self.which, strict=True):
            P = chain.placement(theta)
            k = chain.motions[2].axis
            n, o = P.rotation[:, k], P.translation
            e[rows, 0] = (p[rows] - o) @ n - self.radius
            if J is None:
                continue
            assert G is not None
            # robot: n . dp with dp = R v
            J[rows, 0, :] = np.einsum("i,nij,njc->nc", n, R[rows], G[rows, :3, :])
            at, slot = positions(columns, chain.index)
            if at.size:
                Gam = chain.jacobian(theta)  # (6, 3)
                u = (p[rows] - o) @ P.rotation  # R_P^T (p - o), per contact
                ek = np.eye(3)[k]
                d = np.cross(ek, u) @ Gam[3:, slot] - (ek @ Gam[:3, slot])[None, :]
                J[np.ix_(rows, np.arange(1), at)] = d[:, None, :]
        return e, J


def tool_points(model: CalibrationModel, theta: np.ndarray, obs: Observations, column: str) -> list:
    """``(id, predicted tool points of its observations)`` for each object of id column ``column``."""
    _, p = model.predict(theta, obs.q)
    ids = np.array(obs.column(column))
    return [(k, p[obs.config[ids == k]].copy()) for k in obs.objects(column)]


class PlaneKind(TableKind):
    """A probe on the tool touches planes: ``config,<joints>,plane`` (one row per contact)."""

    name = "plane"
    title = "probe contacts on planes"
    base_frame = False  # the planes are expressed in the robot's base
    tool = 3
    sigma = 0.02e-3  # a touch probe [m]
    id_columns = ("plane",)
    settings_keys = frozenset({"probe_radius"})
    blind_spots = (
        "contacts do not see the tool's orientation",
        "planes alone cannot fix the scale of the robot's lengths in directions they do not span",
    )

    def settings(self, doc: Mapping[str, Any], base: KindSettings, where: str) -> PlaneSettings:
        """``probe_radius`` [m], >= 0 (default 0)."""
        radius = toml_number(doc, "probe_radius", where, 0.0)
        if radius < 0:
            raise DataError(f"{where}: probe_radius must be >= 0 [m], got {radius}")
        return PlaneSettings(base.kind, base.sigma, base.source, radius)

    def settings_lines(self, settings: KindSettings) -> list[str]:
        """The probe radius, when it is not 0."""
        radius = getattr(settings, "probe_radius", 0.0)
        return [f"probe_radius = {radius!r}"] if radius else []

    def check(self, obs: Observations, minimum: bool) -> None:
        """Three contacts at least per plane (with ``minimum``)."""
        if minimum:
            min_per_object(obs, "plane", 3)

    def block(self, model: CalibrationModel, data: Observations, name: str, sigma: float | None = None) -> PlaneBlock:
        """A :class:`PlaneBlock`."""
        return PlaneBlock(model, data, name, sigma)

    def start(
        self, model: CalibrationModel, data: Observations, theta: np.ndarray, register: bool = True
    ) -> tuple[list[Parameter], dict[str, float]]:
        """Each plane fitted to its contacts' predicted tool points (SVD), its normal towards the robot."""
        out: list[Parameter] = []
        radius = getattr(data.settings, "probe_radius", 0.0)
        for j, pts in tool_points(model, theta, data, "plane"):
            centre = pts.mean(axis=0)
            _, sv, Vt = np.linalg.svd(pts - centre)
            if sv.size < 3 or sv[1] < 1e-6 * max(sv[0], 1e-12):
                raise DataError(
                    f"the contacts of plane {j} lie on one line: a plane needs them spread over it", data.source
                )
            n = Vt[2]
            if n @ (np.zeros(3) - centre) < 0:  # the normal points to the robot's side of the plane
                n = -n
            out += plane_parameters(f"plane.{j}", n, float(n @ centre) - radius, owner=f"plane {j}")
        return out, {}

    def simulate(self, sim: Simulation, n: int, prefix: str) -> Observations:
        """Contacts of a ball probe with three planes (a table and two walls where the robot reaches)."""
        planes = sim.world.get("plane")
        if planes is None:
            points = reach(sim)
            planes = {}
            for j, n0 in enumerate(([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])):
                nrm = np.array(n0) + sim.rng.normal(scale=0.1, size=3)
                nrm /= np.linalg.norm(nrm)
                planes[f"p{j + 1}"] = (nrm, float(np.percentile(points @ nrm, 40)))
            sim.world["plane"] = planes
            for k, (a, b) in planes.items():
                sim.truth[f"plane {k}"] = {
                    "normal": [float(x) for x in a],
                    "offset_m": float(b),
                    "probe_radius_m": PROBE_RADIUS,
                }

        def on(nrm: np.ndarray, d: float) -> Callable:
            return lambda p, e: (float(nrm @ p - d - PROBE_RADIUS - e), nrm)

        qs, ids = contacts(sim, {k: on(*v) for k, v in planes.items()}, n)
        settings = PlaneSettings(self.name, sim.sigma, None, PROBE_RADIUS)
        config, values = np.arange(len(qs)), np.zeros((len(ids), 0))
        return sim.observations(self, np.array(qs), config, (tuple(ids),), values, settings, prefix)


KINDS = (PlaneKind(),)
