"""The ``distance`` kind: a wire or laser length from a fixed anchor to the tool point.

What a wire-actuated robot like the paper's measures of its platform (its cable lengths from the
pulleys), and what a wire-draw encoder or a laser interferometer tracking a retroreflector gives.
Anchor ``a`` sits at ``c_a`` in ``ref`` (the robot's base; nuisance ``anchor.<a>.x|y|z`` [m]) and
its reading has a zero offset ``l0_a`` (nuisance ``anchor.<a>.offset`` [m]: the wire's length at
the encoder's zero, the interferometer's dead path), known or not. With the tool point ``p`` of
the predicted ``T_ref_ee = (R, p)`` and its body twists ``xi = [v; w] = G dtheta``::

    e = l_meas - (|p - c_a| + l0_a)               [m]
    de/dtheta = -u^T R v       (robot; u = (p - c_a) / |p - c_a|)
    de/dc_a   = u^T,   de/dl0_a = -1              (nuisance)

Rows are ``e / sigma``. Lengths of different size fix the scale of the robot's lengths (unlike
a sphere of unknown radius); a length does not see the tool's orientation. CSV:
``config,<joints>,anchor,length`` (a row per reading); TOML: ``sigma`` and optional tables
``[anchor.<a>]`` with ``position = [x, y, z]`` (a start for the anchor, else fitted) and
``offset = l0`` (a known offset: not identified).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pincal.exceptions import DataError
from pincal.kinds.base import KindBlock, Simulation, TableKind, reach
from pincal.kinds.nuisance import NuisanceChain, length_parameter, point_parameters, positions
from pincal.kinds.observations import (
    KindSettings,
    Observations,
    min_per_object,
    toml_list,
    toml_number,
    toml_table,
    toml_vector,
)
from pincal.model.calibration_model import CalibrationModel
from pincal.model.parameters import Parameter

#: The simulated anchors: above the reach of the robot, at these offsets from its centre [m]
#: (the corners of a frame around the workspace, as a wire robot's pulleys).
ANCHORS = {
    "a1": (0.8, 0.8, 0.7),
    "a2": (-0.8, 0.8, 0.7),
    "a3": (-0.8, -0.8, 0.7),
    "a4": (0.8, -0.8, 0.7),
}
#: The simulated readings' zero offsets [m] (the wire's length at the encoder's zero).
OFFSETS = {"a1": 0.05, "a2": -0.03, "a3": 0.02, "a4": 0.0}


def offset_name(anchor: str) -> str:
    """The name of anchor ``anchor``'s length offset."""
    return f"anchor.{anchor}.offset"


@dataclass(frozen=True)
class DistanceSettings(KindSettings):
    """Length readings' settings.

    Attributes:
        positions: Approximate anchor positions in ``ref`` [m] (the start of their identification).
        offsets: Known zero offsets [m] by anchor (an anchor not listed has its offset identified).
    """

    positions: Mapping[str, tuple[float, float, float]] = field(default_factory=dict)
    offsets: Mapping[str, float] = field(default_factory=dict)


class DistanceBlock(KindBlock):
    """Rows of lengths from fixed anchors to the tool point (module docstring).

    Args:
        model: The calibration model; its set holds ``anchor.<id>.x|y|z`` for every anchor and
            ``anchor.<id>.offset`` for those of unknown offset.
        observations: ``distance`` observations.
        name: What the rows are.
        sigma: The noise [m] (default: the settings').
    """

    kind = "distance"
    unit = "m"

    def __init__(
        self, model: CalibrationModel, observations: Observations, name: str | None = None, sigma: float | None = None
    ):
        super().__init__(model, observations, name, sigma)
        offsets = getattr(self.data.settings, "offsets", {})
        self.anchors, self.which = self.objects("anchor", "anchor")
        self.offset: dict[str, float | NuisanceChain] = {
            a: float(offsets[a]) if a in offsets else NuisanceChain.of(model.parameters, offset_name(a))
            for a in self.anchors
        }

    def residuals(self, theta: np.ndarray, columns: np.ndarray, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """Length residuals ``(n, 1)`` [m] and their Jacobian (module docstring)."""
        R, p, G = self.frames(theta, columns, jacobian)
        e = np.empty((len(self), 1))
        J = np.zeros((len(self), 1, columns.size)) if jacobian else None
        lengths = self.data.values[:, 0]
        for (a, anchor), rows in zip(self.anchors.items(), self.which, strict=True):
            off = self.offset[a]
            l0 = off if isinstance(off, float) else float(off.values(theta)[0])
            d = p[rows] - anchor.values(theta)
            dist = np.linalg.norm(d, axis=1)
            e[rows, 0] = lengths[rows] - (dist + l0)
            if J is None:
                continue
            assert G is not None
            u = d / dist[:, None]
            J[rows, 0, :] = -np.einsum("ni,nij,njc->nc", u, R[rows], G[rows, :3, :])
            at, slot = positions(columns, anchor.index)
            if at.size:
                J[np.ix_(rows, np.arange(1), at)] = u[:, None, slot]
            if not isinstance(off, float):
                at, _ = positions(columns, off.index)
                J[np.ix_(rows, np.arange(1), at)] = -1.0
        return e, J


def fit_anchor(points: np.ndarray, lengths: np.ndarray, offset: float | None) -> tuple[np.ndarray, float]:
    """An anchor and its offset from tool points and their lengths, in closed form.

    ``|p - c|^2 = (l - l0)^2`` is linear in ``(c, l0, k = l0^2 - |c|^2)``:
    ``|p|^2 - l^2 = 2 p . c - 2 l l0 + k``; with a known offset, in ``(c, k)``.
    """
    if offset is None:
        A = np.hstack([2 * points, -2 * lengths[:, None], np.ones((len(points), 1))])
        sol, *_ = np.linalg.lstsq(A, np.sum(points**2, axis=1) - lengths**2, rcond=None)
        return sol[:3], float(sol[3])
    r = lengths - offset
    A = np.hstack([2 * points, np.ones((len(points), 1))])
    sol, *_ = np.linalg.lstsq(A, np.sum(points**2, axis=1) - r**2, rcond=None)
    return sol[:3], float(offset)


class DistanceKind(TableKind):
    """Lengths from fixed anchors to the tool point: ``config,<joints>,anchor,length``."""

    name = "distance"
    title = "wire or laser lengths from fixed anchors to the tool point"
    base_frame = False  # the anchors are expressed in the robot's base
    tool = 3
    sigma = 0.05e-3  # a wire-draw encoder or an interferometer [m]
    id_columns = ("anchor",)
    value_columns = ("length",)
    value_units = {"length": "m"}
    settings_keys = frozenset({"anchor"})
    blind_spots = ("lengths from a point do not see the tool's orientation",)

    def settings(self, doc: Mapping[str, Any], base: KindSettings, where: str) -> DistanceSettings:
        """``[anchor.<id>]`` tables: ``position = [x, y, z]`` [m] (a start), ``offset`` [m] (known)."""
        table = toml_table(doc, "anchor", where, "anchor id = { position, offset }")
        positions_: dict[str, tuple[float, float, float]] = {}
        offsets: dict[str, float] = {}
        for a, entry in table.items():
            at = f"{where}: anchor {a}"
            if not isinstance(entry, Mapping):
                raise DataError(f"{at} must be a table with position = [x, y, z] and/or offset")
            unknown = sorted(set(entry) - {"position", "offset"})
            if unknown:
                raise DataError(f"{at}: unknown keys {unknown}; allowed: ['offset', 'position']")
            if "position" in entry:
                x, y, z = toml_vector(entry["position"], 3, f"{at}: position [x, y, z]")
                positions_[str(a)] = (x, y, z)
            if "offset" in entry:
                offsets[str(a)] = toml_number(entry, "offset", at)
        return DistanceSettings(base.kind, base.sigma, base.source, positions_, offsets)

    def settings_lines(self, settings: KindSettings) -> list[str]:
        """The anchors' positions and known offsets."""
        pos, off = getattr(settings, "positions", {}), getattr(settings, "offsets", {})
        lines: list[str] = []
        for a in dict.fromkeys([*pos, *off]):
            lines += ["", f'[anchor."{a}"]']
            if a in pos:
                lines.append(f"position = {toml_list(pos[a])}")
            if a in off:
                lines.append(f"offset = {off[a]!r}")
        return lines

    def check(self, obs: Observations, minimum: bool) -> None:
        """Lengths > 0, and six readings at least per anchor (with ``minimum``: its 4 unknowns and some)."""
        bad = np.flatnonzero(obs.values[:, 0] <= 0)
        if bad.size:
            i = int(bad[0])
            raise DataError(f"row {obs.lines[i]}, column length: {obs.values[i, 0]:g} m; a length is > 0", obs.source)
        if minimum:
            min_per_object(obs, "anchor", 6)

    def block(
        self, model: CalibrationModel, data: Observations, name: str, sigma: float | None = None
    ) -> DistanceBlock:
        """A :class:`DistanceBlock`."""
        return DistanceBlock(model, data, name, sigma)

    def start(
        self, model: CalibrationModel, data: Observations, theta: np.ndarray, register: bool = True
    ) -> tuple[list[Parameter], dict[str, float]]:
        """Each anchor (and its offset) by :func:`fit_anchor` on the predicted tool points."""
        _, p = model.predict(theta, data.q)
        settings = data.settings
        known = getattr(settings, "offsets", {})
        given = getattr(settings, "positions", {})
        ids = np.array(data.column("anchor"))
        out: list[Parameter] = []
        for a in data.objects("anchor"):
            rows = ids == a
            points, lengths = p[data.config[rows]], data.values[rows, 0]
            if a in given:  # the settings' position; the offset known or the median gap
                centre = np.array(given[a], dtype=float)
                gap = lengths - np.linalg.norm(points - centre, axis=1)
                l0 = float(known[a]) if a in known else float(np.median(gap))
            else:
                centre, l0 = fit_anchor(points, lengths, known.get(a))
            if not np.all(np.isfinite(centre)):
                raise DataError(
                    f"the lengths of anchor {a} do not fix it: measure it from more spread poses", data.source
                )
            out += point_parameters(f"anchor.{a}", centre, owner=f"anchor {a}")
            if a not in known:
                out.append(length_parameter(offset_name(a), l0, owner=f"anchor {a}"))
        return out, {}

    def simulate(self, sim: Simulation, n: int, prefix: str) -> Observations:
        """Four anchors above the reach of the robot (:data:`ANCHORS`); every anchor's length at each configuration."""
        anchors = sim.world.get("distance")
        if anchors is None:
            centre = np.median(reach(sim), axis=0)
            anchors = {a: centre + np.array(off) for a, off in ANCHORS.items()}
            sim.world["distance"] = anchors
            for a, c in anchors.items():
                sim.truth[f"anchor {a}"] = {"position_m": [float(x) for x in c], "offset_m": OFFSETS[a]}
        q = sim.draw(n)
        _, p = sim.model.predict(sim.theta, q)
        config, ids, values = [], [], []
        for c in range(len(q)):
            for a, centre in anchors.items():
                length = float(np.linalg.norm(p[c] - centre)) + OFFSETS[a] + sim.rng.normal(scale=sim.sigma)
                config.append(c)
                ids.append(a)
                values.append([length])
        settings = DistanceSettings(self.name, sim.sigma)
        arr = np.array(values).reshape(-1, 1)
        return sim.observations(self, q, np.array(config, dtype=int), (tuple(ids),), arr, settings, prefix)


KINDS = (DistanceKind(),)
