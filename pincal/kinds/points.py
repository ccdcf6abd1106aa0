"""The ``points`` kind: several markers on the tool, positions unknown, any subset seen.

Marker ``k`` sits at ``m_k`` in the measured frame (nuisance ``marker.<k>.x|y|z`` [m]); a tracker
sees it at ``y`` in ``ref``. With the predicted ``T_ref_ee = (R, p)`` and its body twists
``xi = [v; w] = G dtheta``, the residual of one sighting and its Jacobian::

    e = y - (R m_k + p)                         [m]
    de/dtheta = -R [I, -[m_k]x] G               (robot)
    de/dm_k   = -R                              (nuisance)

Rows are ``e / sigma``. The markers replace the tool frame: a preset for this kind has no tool
parameters (they would be exchangeable with the markers).
"""

from __future__ import annotations

import math

import numpy as np

from pincal.geometry.rigid import kabsch
from pincal.kinds.base import KindBlock, Simulation, TableKind
from pincal.kinds.nuisance import point_parameters, point_twist, positions
from pincal.kinds.observations import KindSettings, Observations
from pincal.model.calibration_model import CalibrationModel
from pincal.model.parameters import Kind, Parameter, base_values

#: Mocap markers of the simulation on a plate around the flange: position in ``ee`` [m] and outward normal.
MARKERS = {
    "m1": ((0.06, 0.0, 0.02), (1.0, 0.0, 1.0)),
    "m2": ((0.0, 0.06, 0.02), (0.0, 1.0, 1.0)),
    "m3": ((-0.06, 0.0, 0.02), (-1.0, 0.0, 1.0)),
    "m4": ((0.0, -0.05, 0.03), (0.0, -1.0, 1.0)),
}
#: A simulated marker is seen when its normal is within this angle of the direction to the tracker [rad].
MARKER_CONE = math.radians(75.0)


class PointsBlock(KindBlock):
    """Rows of marker sightings (:mod:`pincal.kinds.points`).

    Args:
        model: The calibration model; its set holds ``marker.<id>.*`` for every marker seen.
        observations: ``points`` observations.
        name: What the rows are.
    """

    kind = "points"
    unit = "m"
    width = 3  # rows per sighting (x, y, z)

    def __init__(
        self, model: CalibrationModel, observations: Observations, name: str | None = None, sigma: float | None = None
    ):
        super().__init__(model, observations, name, sigma)
        self.markers, self.which = self.objects("marker", "marker")

    def residuals(self, theta: np.ndarray, columns: np.ndarray, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """Residuals ``(n, 3)`` [m] and their Jacobian (module docstring)."""
        R, p, G = self.frames(theta, columns, jacobian)
        m = np.empty((len(self), 3))
        for chain, rows in zip(self.markers.values(), self.which, strict=True):
            m[rows] = chain.values(theta)
        e = self.data.values - (np.einsum("nij,nj->ni", R, m) + p)
        if not jacobian:
            return e, None
        assert G is not None
        J = -point_twist(R, m) @ G
        for chain, rows in zip(self.markers.values(), self.which, strict=True):
            at, slot = positions(columns, chain.index)
            if at.size:
                J[np.ix_(rows, np.arange(3), at)] -= R[rows][:, :, slot]
        return e, J


def marker_start(
    model: CalibrationModel, theta: np.ndarray, obs: Observations, iterations: int = 10
) -> tuple[list[Parameter], dict[str, float]]:
    """Markers in ``ee`` and (when the set has base parameters) the base frame, by alternation.

    Kabsch registration of the sightings onto the predicted marker points, then each marker as
    the mean of its sightings carried into the measured frame, ``iterations`` times from zero.
    """
    R, p = model.forward(theta, obs.q)
    R, p = R[obs.config], p[obs.config]
    markers = np.array(obs.column("marker"))
    names = obs.objects("marker")
    has_base = any(q.kind == Kind.BASE for q in model.parameters)
    T = model.base_pose(theta)
    t = {m: np.zeros(3) for m in names}
    for _ in range(iterations):
        pred = p + np.einsum("nij,nj->ni", R, np.array([t[m] for m in markers]))
        if has_base:
            T, _ = kabsch(obs.values, pred)
        y = obs.values @ T.rotation.T + T.translation  # in base
        for m in names:
            rows = markers == m
            t[m] = np.einsum("nji,nj->i", R[rows], y[rows] - p[rows]) / rows.sum()
    params = [q for m in names for q in point_parameters(f"marker.{m}", t[m], owner=f"marker {m}")]
    return params, (base_values(T) if has_base else {})


class PointsKind(TableKind):
    """Markers on the tool, positions unknown, any subset seen: ``config,<joints>,marker,x,y,z``."""

    name = "points"
    title = "motion-capture markers on the tool"
    base_frame = True
    tool = 0  # the markers are the tool (tool parameters would be exchangeable with them)
    sigma = 0.3e-3  # a motion-capture marker [m]
    id_columns = ("marker",)
    value_columns = ("x", "y", "z")
    value_units = {"x": "m", "y": "m", "z": "m"}

    def block(self, model: CalibrationModel, data: Observations, name: str, sigma: float | None = None) -> PointsBlock:
        """A :class:`PointsBlock`."""
        return PointsBlock(model, data, name, sigma)

    def start(
        self, model: CalibrationModel, data: Observations, theta: np.ndarray, register: bool = True
    ) -> tuple[list[Parameter], dict[str, float]]:
        """The markers (and the base frame, when ``register``) by :func:`marker_start`."""
        params, base = marker_start(model, theta, data)
        return params, (base if register else {})

    def simulate(self, sim: Simulation, n: int, prefix: str) -> Observations:
        """Sightings of the markers of :data:`MARKERS` from a tracker at the ``ref`` origin (the occlusion rule)."""
        q = sim.draw(n)
        R, p = sim.model.predict(sim.theta, q)
        rows: list[tuple[int, str, np.ndarray]] = []
        for c in range(len(q)):
            for name, (m, nrm) in MARKERS.items():
                x = R[c] @ np.array(m) + p[c]
                normal = R[c] @ (np.array(nrm) / np.linalg.norm(nrm))
                if normal @ (-x) > math.cos(MARKER_CONE) * np.linalg.norm(x):
                    rows.append((c, name, x + sim.rng.normal(scale=sim.sigma, size=3)))
        config = np.array([r[0] for r in rows], dtype=int)
        values = np.array([r[2] for r in rows]).reshape(-1, 3)
        sim.truth["markers"] = {k: {"position_m": list(m), "normal": list(nv)} for k, (m, nv) in MARKERS.items()}
        settings = KindSettings(self.name, sim.sigma)
        return sim.observations(self, q, config, (tuple(r[1] for r in rows),), values, settings, prefix)


KINDS = (PointsKind(),)
