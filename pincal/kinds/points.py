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

import numpy as np

from pincal.kinds.base import KindBlock, point_twist, positions


class PointsBlock(KindBlock):
    """Rows of marker sightings (:mod:`pincal.kinds.points`).

    Args:
        model: The calibration model; its set holds ``marker.<id>.*`` for every marker seen.
        observations: ``points`` observations.
        name: What the rows are.
    """

    kind = "points"
    unit = "m"

    def __init__(self, model, observations, name: str | None = None):
        super().__init__(model, observations, name)
        self.markers, self.which = self.objects("marker", "marker")

    @property
    def width(self) -> int:
        """Rows per sighting (x, y, z)."""
        return 3

    def residuals(self, theta: np.ndarray, columns: np.ndarray, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """Residuals ``(n, 3)`` [m] and their Jacobian (module docstring)."""
        R, p, G = self.frames(theta, columns, jacobian)
        m = np.empty((len(self), 3))
        for chain, rows in zip(self.markers.values(), self.which, strict=True):
            m[rows] = chain.values(theta)
        e = self.observations.values - (np.einsum("nij,nj->ni", R, m) + p)
        if not jacobian:
            return e, None
        assert G is not None
        J = -point_twist(R, m) @ G
        for chain, rows in zip(self.markers.values(), self.which, strict=True):
            at, slot = positions(columns, chain.index)
            if at.size:
                J[np.ix_(rows, np.arange(3), at)] -= R[rows][:, :, slot]
        return e, J
