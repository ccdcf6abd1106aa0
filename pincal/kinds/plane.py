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

import numpy as np

from pincal.kinds.base import KindBlock, positions


class PlaneBlock(KindBlock):
    """Rows of plane contacts (:mod:`pincal.kinds.plane`).

    Args:
        model: The calibration model; its set holds ``plane.<id>.*`` for every plane touched.
        observations: ``plane`` observations.
        name: What the rows are.
    """

    kind = "plane"
    unit = "m"

    def __init__(self, model, observations, name: str | None = None):
        super().__init__(model, observations, name)
        self.planes, self.which = self.objects("plane", "plane")
        self.radius = float(self.observations.settings.probe_radius)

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
