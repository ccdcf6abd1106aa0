"""The ``pixels`` kind: a calibrated camera sees known target points (checkerboard, tag corners).

Projection (OpenCV's pinhole + Brown-Conrady model, ``docs/formats.md``): a point ``x_c = (x, y, z)``
in the camera frame (z forward, x right, y down) maps to::

    x' = x / z,  y' = y / z,  r^2 = x'^2 + y'^2,  radial = 1 + k1 r^2 + k2 r^4 + k3 r^6
    x'' = x' radial + 2 p1 x' y' + p2 (r^2 + 2 x'^2)
    y'' = y' radial + p1 (r^2 + 2 y'^2) + 2 p2 x' y'
    u = fx x'' + cx,   v = fy y'' + cy                                  [px]

and its Jacobian ``D = d(u, v) / d x_c`` is analytic (:func:`project`).

Mounts. Eye-to-hand: the camera is fixed, ``C = T_ref_cam`` (nuisance ``camera.<id>.*``), the
target on the flange, ``B = T_ee_target`` (nuisance ``target.*``); a target point ``X`` is at
``y = B X`` in ``ee`` and ``x_c = C^-1 T_ref_ee y``. Eye-in-hand: the camera is on the flange,
``C = T_ee_cam``, the target fixed, ``B = T_ref_target``; ``z = T_ref_ee^-1 B X`` and ``x_c = C^-1 z``.
With body twists ``xi = G dtheta`` of ``T_ref_ee = (R, p)``, ``[v_C; w_C] = Gamma_C dalpha`` of the
camera and ``Gamma_B`` of the target::

    eye-to-hand: dx_c = R_C^T R [I, -[y]x] xi + [-I, [x_c]x] Gamma_C dalpha + R_C^T R R_B [I, -[X]x] Gamma_B dbeta
    eye-in-hand: dx_c = R_C^T [-I, [z]x] xi   + [-I, [x_c]x] Gamma_C dalpha + R_C^T R^T R_B [I, -[X]x] Gamma_B dbeta

Residual ``e = (u, v)_meas - (u, v)_pred`` [px], ``de = -D dx_c``; rows ``e / sigma`` (sigma in px).
A fixed camera's pose and the robot's base are exchangeable (so are a flange camera's and the
tool's): the preset for this kind has neither base nor tool parameters, and a set that has
them is rank deficient in them (hand-eye calibration is the camera's nuisance pose).
"""

from __future__ import annotations

import numpy as np

from pincal.geometry.rigid import skew
from pincal.kinds.base import KindBlock, NuisanceChain, point_twist, positions
from pincal.kinds.observations import Camera


def project(camera: Camera, x_c: np.ndarray, jacobian: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """Pixels of camera-frame points and ``d(u, v)/d x_c`` (module docstring).

    Args:
        camera: The camera.
        x_c: Points in the camera frame, shape ``(n, 3)`` [m] (z > 0 in front of the camera).
        jacobian: Also return the Jacobian, shape ``(n, 2, 3)`` [px/m].

    Returns:
        ``(uv, D)``: pixels, shape ``(n, 2)`` [px], and the Jacobian or None.
    """
    fx, fy, cx, cy = camera.K
    k1, k2, p1, p2, k3 = camera.distortion
    x_c = np.atleast_2d(x_c)
    z = x_c[:, 2]
    a, b = x_c[:, 0] / z, x_c[:, 1] / z
    r2 = a * a + b * b
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = a * radial + 2 * p1 * a * b + p2 * (r2 + 2 * a * a)
    yd = b * radial + p1 * (r2 + 2 * b * b) + 2 * p2 * a * b
    uv = np.stack([fx * xd + cx, fy * yd + cy], axis=1)
    if not jacobian:
        return uv, None
    drad = k1 + r2 * (2 * k2 + 3 * k3 * r2)  # d radial / d r^2
    dxd = np.stack(
        [radial + 2 * a * a * drad + 2 * p1 * b + 6 * p2 * a, 2 * a * b * drad + 2 * p1 * a + 2 * p2 * b], axis=1
    )
    dyd = np.stack(
        [2 * a * b * drad + 2 * p1 * a + 2 * p2 * b, radial + 2 * b * b * drad + 6 * p1 * b + 2 * p2 * a], axis=1
    )
    dn = np.zeros((len(z), 2, 3))  # d(x', y') / d x_c
    dn[:, 0, 0] = dn[:, 1, 1] = 1.0 / z
    dn[:, 0, 2], dn[:, 1, 2] = -a / z, -b / z
    D = np.stack([fx * dxd, fy * dyd], axis=1) @ dn
    return uv, D


def _twist_of_inverse(x: np.ndarray) -> np.ndarray:
    """``d(T^-1 w) / xi = [-I, [x]x]`` at ``x = T^-1 w`` for a body twist ``xi`` of ``T``, shape ``(n, 3, 6)``."""
    n = x.shape[0]
    return np.concatenate([np.broadcast_to(-np.eye(3), (n, 3, 3)), skew(x)], axis=2)


class PixelsBlock(KindBlock):
    """Rows of target points seen by cameras (:mod:`pincal.kinds.pixels`).

    Args:
        model: The calibration model; its set holds ``camera.<id>.*`` for every camera and
            ``target.*``.
        observations: ``pixels`` observations (their settings give cameras and target).
        name: What the rows are.
    """

    kind = "pixels"
    unit = "px"

    def __init__(self, model, observations, name: str | None = None):
        super().__init__(model, observations, name)
        settings = self.observations.settings
        cams = np.array(self.observations.column("camera"))
        self.cameras = {c: settings.camera(str(c)) for c in dict.fromkeys(cams)}
        self.chains = {c: NuisanceChain.of(model.parameters, f"camera.{c}") for c in self.cameras}
        self.which = [np.flatnonzero(cams == c) for c in self.cameras]
        self.target = NuisanceChain.of(model.parameters, "target")
        geometry = settings.target
        self.X = np.array([geometry.point(t) for t in self.observations.column("target")])

    @property
    def width(self) -> int:
        """Rows per sighting (u, v)."""
        return 2

    def residuals(self, theta: np.ndarray, columns: np.ndarray, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """Pixel residuals ``(n, 2)`` [px] and their Jacobian (module docstring)."""
        R, p, G = self.frames(theta, columns, jacobian)
        B = self.target.placement(theta)
        e = np.empty((len(self), 2))
        J = np.zeros((len(self), 2, columns.size)) if jacobian else None
        tgt_at, tgt_slot = positions(columns, self.target.index)
        for (name, cam), rows in zip(self.cameras.items(), self.which, strict=True):
            chain = self.chains[name]
            C = chain.placement(theta)
            X = self.X[rows]
            Rr, pr = R[rows], p[rows]
            y = X @ B.rotation.T + B.translation
            if cam.mount == "fixed":  # eye-to-hand: y in ee, world point R y + p
                x_c = (np.einsum("nij,nj->ni", Rr, y) + pr - C.translation) @ C.rotation
                lever = C.rotation.T @ Rr  # d x_c / d (a vector in ee)
                robot = C.rotation.T @ point_twist(Rr, y)
            else:  # eye-in-hand: y in ref, z = T^-1 y in ee
                zee = np.einsum("nji,nj->ni", Rr, y - pr)
                x_c = (zee - C.translation) @ C.rotation
                lever = C.rotation.T @ np.transpose(Rr, (0, 2, 1))  # d x_c / d (a vector in ref)
                robot = C.rotation.T @ _twist_of_inverse(zee)
            uv, D = project(cam, x_c, jacobian)
            e[rows] = self.observations.values[rows] - uv
            if J is None:
                continue
            assert G is not None and D is not None
            J[rows] = -D @ robot @ G[rows]
            at, slot = positions(columns, chain.index)
            if at.size:
                Gam = chain.jacobian(theta)[:, slot]
                J[np.ix_(rows, np.arange(2), at)] -= D @ _twist_of_inverse(x_c) @ Gam
            if tgt_at.size:
                Gam = self.target.jacobian(theta)[:, tgt_slot]
                dX = point_twist(np.broadcast_to(B.rotation, (len(rows), 3, 3)), X)  # d(B X) / xi_B
                J[np.ix_(rows, np.arange(2), tgt_at)] -= D @ lever @ dX @ Gam
        return e, J

    def metric_errors(self, theta: np.ndarray) -> np.ndarray:
        """Object-space error of each sighting [m]: the pixel error times depth over focal length."""
        x_c, uv = self.camera_points(theta)
        f = np.array([self.cameras[c].K[:2] for c in self.observations.column("camera")])
        return np.linalg.norm((self.observations.values - uv) / f, axis=1) * x_c[:, 2]

    def camera_points(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each sighting's target point in its camera's frame [m] and its predicted pixel [px]."""
        R, p, _ = self.frames(theta, np.zeros(0, dtype=int), False)
        B = self.target.placement(theta)
        xs, uvs = np.empty((len(self), 3)), np.empty((len(self), 2))
        for (name, cam), rows in zip(self.cameras.items(), self.which, strict=True):
            C = self.chains[name].placement(theta)
            y = self.X[rows] @ B.rotation.T + B.translation
            if cam.mount == "fixed":
                x_c = (np.einsum("nij,nj->ni", R[rows], y) + p[rows] - C.translation) @ C.rotation
            else:
                x_c = (np.einsum("nji,nj->ni", R[rows], y - p[rows]) - C.translation) @ C.rotation
            xs[rows], uvs[rows] = x_c, project(cam, x_c, False)[0]
        return xs, uvs
