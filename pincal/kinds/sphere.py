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

import numpy as np

from pincal.kinds.base import KindBlock, NuisanceChain, positions
from pincal.model.parameters import ParameterSet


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

    def __init__(self, model, observations, name: str | None = None):
        super().__init__(model, observations, name)
        ps: ParameterSet = model.parameters
        radii = self.observations.settings.radii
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
