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

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pinocchio as pin

from pincal.exceptions import DataError, UsageError
from pincal.geometry.rigid import skew, xyzrpy_to_se3
from pincal.io.text import freeze_field
from pincal.kinds.base import KindBlock, Simulation, TableKind
from pincal.kinds.nuisance import NuisanceChain, point_twist, pose_parameters, positions
from pincal.kinds.observations import KindSettings, Observations, toml_list, toml_number, toml_vector
from pincal.model.calibration_model import CalibrationModel
from pincal.model.parameters import Parameter

MOUNTS = ("fixed", "flange")


@dataclass(frozen=True)
class Camera:
    """A pinhole camera with Brown-Conrady distortion (OpenCV's model, ``docs/formats.md``).

    Attributes:
        name: Camera id (the CSV's ``camera`` column).
        K: ``(fx, fy, cx, cy)`` [px].
        distortion: ``(k1, k2, p1, p2, k3)`` [-].
        width: Image width [px] (``0 <= u < width``).
        height: Image height [px].
        mount: ``fixed`` (eye-to-hand: the camera stands in the ref frame) or ``flange`` (eye-in-hand).
        pose: Approximate camera pose ``x y z rx ry rz`` [m, rad] (``T_ref_cam`` when fixed,
            ``T_ee_cam`` on the flange; rotation ``Rz Ry Rx``), the start of its identification.
    """

    name: str
    K: tuple[float, float, float, float]
    distortion: tuple[float, float, float, float, float]
    width: int
    height: int
    mount: str
    pose: tuple[float, ...]


@dataclass(frozen=True)
class TargetGeometry:
    """The known points a camera sees (checkerboard or tag corners) in the target's frame.

    Attributes:
        ids: Point ids (the CSV's ``target`` column).
        points: Their coordinates, shape ``(n, 3)`` [m].
        mount: ``flange`` (eye-to-hand) or ``fixed`` (eye-in-hand).
        pose: Approximate target pose ``x y z rx ry rz`` [m, rad] (``T_ee_target`` on the flange,
            ``T_ref_target`` when fixed).
    """

    ids: tuple[str, ...]
    points: np.ndarray
    mount: str
    pose: tuple[float, ...]

    def __post_init__(self) -> None:
        freeze_field(self, "points")

    def point(self, target_id: str) -> np.ndarray:
        """Coordinates of point ``target_id`` [m]."""
        return self.points[self.ids.index(target_id)]


@dataclass(frozen=True)
class PixelsSettings(KindSettings):
    """A camera kind's settings: its cameras and the target they see.

    Attributes:
        cameras: The cameras.
        target: The target's points.
    """

    cameras: tuple[Camera, ...] = ()
    target: TargetGeometry | None = None

    def camera(self, name: str) -> Camera:
        """The camera ``name`` (KeyError if unknown)."""
        for c in self.cameras:
            if c.name == name:
                return c
        raise KeyError(name)


def _mount(doc: Mapping[str, Any], where: str, default: str) -> str:
    mount = doc.get("mount", default)
    if mount not in MOUNTS:
        raise DataError(f"{where}: mount must be one of {', '.join(MOUNTS)}, got {mount!r}")
    return str(mount)


def _camera(name: str, doc: object, where: str) -> Camera:
    if not isinstance(doc, Mapping):
        raise DataError(f"{where}: [camera.{name}] must be a table")
    at = f"{where}: camera {name}"
    K = tuple(toml_number(doc, k, at) for k in ("fx", "fy", "cx", "cy"))
    dist = tuple(toml_number(doc, k, at, 0.0) for k in ("k1", "k2", "p1", "p2", "k3"))
    width, height = toml_number(doc, "width", at), toml_number(doc, "height", at)
    if K[0] <= 0 or K[1] <= 0 or width < 1 or height < 1:
        raise DataError(f"{at}: fx, fy, width and height must be > 0")
    pose = toml_vector(doc.get("pose", [0.0] * 6), 6, f"{at}: pose [x, y, z, rx, ry, rz]")
    return Camera(name, K, dist, int(width), int(height), _mount(doc, at, "fixed"), pose)  # type: ignore[arg-type]


def _target(doc: object, where: str) -> TargetGeometry:
    if not isinstance(doc, Mapping):
        raise DataError(f"{where}: [target] must be a table")
    points = doc.get("points")
    if isinstance(points, Mapping) and points:
        ids = tuple(str(k) for k in points)
        xyz = np.array([toml_vector(points[k], 3, f"{where}: target point {k}") for k in points])
    elif isinstance(doc.get("grid"), Mapping):
        grid = doc["grid"]
        rows, cols = int(toml_number(grid, "rows", f"{where}: grid")), int(toml_number(grid, "cols", f"{where}: grid"))
        square = toml_number(grid, "square", f"{where}: grid")
        ids = tuple(str(k) for k in range(rows * cols))
        xyz = np.array([[square * (k % cols), square * (k // cols), 0.0] for k in range(rows * cols)])
    else:
        raise DataError(
            f"{where}: [target] needs points = {{ id = [x, y, z], ... }} or grid = {{ rows, cols, square }}"
        )
    pose = toml_vector(doc.get("pose", [0.0] * 6), 6, f"{where}: target pose [x, y, z, rx, ry, rz]")
    return TargetGeometry(ids, xyz, _mount(doc, f"{where}: target", "flange"), pose)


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
    width = 2  # rows per sighting (u, v)

    def __init__(
        self, model: CalibrationModel, observations: Observations, name: str | None = None, sigma: float | None = None
    ):
        super().__init__(model, observations, name, sigma)
        settings = self.data.settings
        assert isinstance(settings, PixelsSettings) and settings.target is not None
        cams = np.array(self.data.column("camera"))
        self.cameras = {c: settings.camera(str(c)) for c in dict.fromkeys(cams)}
        self.chains = {c: NuisanceChain.of(model.parameters, f"camera.{c}") for c in self.cameras}
        self.which = [np.flatnonzero(cams == c) for c in self.cameras]
        self.target = NuisanceChain.of(model.parameters, "target")
        geometry = settings.target
        self.X = np.array([geometry.point(t) for t in self.data.column("target")])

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
            e[rows] = self.data.values[rows] - uv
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
        f = np.array([self.cameras[c].K[:2] for c in self.data.column("camera")])
        return np.linalg.norm((self.data.values - uv) / f, axis=1) * x_c[:, 2]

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


#: The camera and board of the pixels kind.
CAMERA = Camera("cam0", (1000.0, 1000.0, 640.0, 512.0), (-0.1, 0.05, 1e-4, -1e-4, 0.0), 1280, 1024, "fixed", ())
BOARD = np.array([[0.025 * (k % 8) - 0.0875, 0.025 * (k // 8) - 0.0625, 0.0] for k in range(48)])
BOARD_CONE = math.radians(70.0)


def _look_at(position: np.ndarray, target: np.ndarray) -> pin.SE3:
    """A camera pose (z forward, x right, y down) at ``position`` looking at ``target``, world z up."""
    z = (target - position) / np.linalg.norm(target - position)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    return pin.SE3(np.column_stack([x, np.cross(z, x), z]), position)


def _rough(T: pin.SE3, rng: np.random.Generator) -> tuple[float, ...]:
    """``T`` as a person measures it: 2 cm and 2 degrees off, ``x y z rx ry rz``."""
    noisy = T * pin.exp6(np.concatenate([rng.normal(scale=0.02, size=3), rng.normal(scale=math.radians(2), size=3)]))
    return (*map(float, noisy.translation), *map(float, pin.rpy.matrixToRpy(noisy.rotation)))


def pixel_scene(model: CalibrationModel, theta: np.ndarray, eye: str, rng: np.random.Generator) -> dict:
    """Camera and board poses of the pixels kind: ``{camera: T, target: T, mount}``."""
    robot = model.robot
    reach = np.array([model.predict(theta, q[None])[1][0] for q in robot.random_configuration(rng, 0.05, 40)])
    centre = np.median(reach, axis=0)
    if eye == "to-hand":
        camera = _look_at(centre + np.array([1.6, 0.2, 0.5]), centre)
        target = pin.SE3(pin.rpy.rpyToMatrix(math.pi, 0.0, 0.0), np.array([0.0, 0.0, 0.04]))  # facing out of the flange
        return {"camera": camera, "target": target, "mount": "fixed"}
    camera = pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, math.pi / 2), np.array([0.0, 0.05, 0.03]))  # looking along ee z
    table = np.array([centre[0], centre[1], max(centre[2] - 0.35, 0.02)])
    target = pin.SE3(pin.rpy.rpyToMatrix(math.pi, 0.0, 0.0), table)  # on the table, face up
    return {"camera": camera, "target": target, "mount": "flange"}


def _sightings(block_frames: tuple[np.ndarray, np.ndarray], scene: dict, cam: Camera) -> list[list[int]]:
    """Visible board corners per configuration (in the image, in front, board facing the camera)."""
    R, p = block_frames
    C, B = scene["camera"], scene["target"]
    seen = []
    for c in range(len(R)):
        T = pin.SE3(R[c], p[c])
        T_cam_target = C.inverse() * T * B if cam.mount == "fixed" else C.inverse() * T.inverse() * B
        x_c = BOARD @ T_cam_target.rotation.T + T_cam_target.translation
        uv, _ = project(cam, x_c, False)
        # the board's face normal is -z_target (OpenCV: the camera looks along +z at a frontal board)
        facing = T_cam_target.rotation[:, 2] @ (T_cam_target.translation / np.linalg.norm(T_cam_target.translation))
        ok = (x_c[:, 2] > 0.1) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        if facing < math.cos(BOARD_CONE):
            ok[:] = False
        seen.append([int(k) for k in np.flatnonzero(ok)])
    return seen


def _pixels(
    model: CalibrationModel,
    theta: np.ndarray,
    q: np.ndarray,
    scene: dict,
    cam: Camera,
    rng: np.random.Generator,
    sigma: float,
    min_points: int = 6,
) -> tuple[np.ndarray, np.ndarray, tuple[tuple[str, ...], tuple[str, ...]], np.ndarray]:
    """Pixel sightings at ``q`` (configurations with fewer than ``min_points`` corners are dropped)."""
    R, p = model.predict(theta, q)
    seen = _sightings((R, p), scene, cam)
    rows = []
    C, B = scene["camera"], scene["target"]
    keep = [c for c in range(len(q)) if len(seen[c]) >= min_points]
    for k, c in enumerate(keep):
        T = pin.SE3(R[c], p[c])
        M = C.inverse() * T * B if cam.mount == "fixed" else C.inverse() * T.inverse() * B
        x_c = BOARD[seen[c]] @ M.rotation.T + M.translation
        uv = project(cam, x_c, False)[0] + rng.normal(scale=sigma, size=(len(seen[c]), 2))
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        rows += [(k, str(t), uv[i]) for i, t in enumerate(seen[c]) if inside[i]]  # a detector reports no others
    config = np.array([r[0] for r in rows], dtype=int)
    ids = (tuple(cam.name for _ in rows), tuple(r[1] for r in rows))
    return np.asarray(q)[keep], config, ids, np.array([r[2] for r in rows]).reshape(-1, 2)


def _pixel_configurations(sim: Simulation, n: int, scene: dict, cam: Camera) -> np.ndarray:
    """Valid configurations where the camera sees at least 6 corners."""
    out: list[np.ndarray] = []
    for _ in range(400):
        q = sim.draw(100)
        R, p = sim.model.predict(sim.theta, q)
        seen = _sightings((R, p), scene, cam)
        out += [q[c] for c in range(len(q)) if len(seen[c]) >= 6]
        if len(out) >= n:
            return np.array(out[:n])
    raise UsageError(f"only {len(out)} of {n} configurations see the board; the camera is badly placed")


class PixelsKind(TableKind):
    """A calibrated camera sees known target points: ``config,<joints>,camera,target,u,v``."""

    name = "pixels"
    title = "camera pixels of a known target"
    unit = "px"
    base_frame = False  # a fixed camera's pose and the robot's base are exchangeable
    tool = 0  # a flange camera's pose and the tool are exchangeable
    sigma = 0.3  # a corner detector [px]
    id_columns = ("camera", "target")
    value_columns = ("u", "v")
    value_units = {"u": "px", "v": "px"}
    settings_keys = frozenset({"camera", "target"})
    needs_settings = "cameras and target"

    def settings(self, doc: Mapping[str, Any], base: KindSettings, where: str) -> PixelsSettings:
        """``[camera.<id>]`` tables (intrinsics, distortion, image size, mount, pose) and ``[target]``."""
        cams = doc.get("camera")
        if not isinstance(cams, Mapping) or not cams:
            raise DataError(f"{where}: pixels need at least one [camera.<id>] table (fx, fy, cx, cy, width, height)")
        cameras = tuple(_camera(str(k), v, where) for k, v in cams.items())
        if "target" not in doc:
            raise DataError(f"{where}: pixels need a [target] table with its points")
        target = _target(doc["target"], where)
        for c in cameras:
            if c.mount == target.mount:
                raise DataError(
                    f"{where}: camera {c.name} and the target are both {c.mount}: one must be on the flange, "
                    "the other fixed"
                )
        return PixelsSettings(base.kind, base.sigma, base.source, cameras, target)

    def settings_lines(self, settings: KindSettings) -> list[str]:
        """The cameras and the target."""
        assert isinstance(settings, PixelsSettings) and settings.target is not None
        lines = []
        for c in settings.cameras:
            lines += ["", f'[camera."{c.name}"]', f'mount = "{c.mount}"']
            lines += [f"{k} = {v!r}" for k, v in zip(("fx", "fy", "cx", "cy"), c.K, strict=True)]
            lines += [f"{k} = {v!r}" for k, v in zip(("k1", "k2", "p1", "p2", "k3"), c.distortion, strict=True)]
            lines += [f"width = {c.width}", f"height = {c.height}", f"pose = {toml_list(c.pose)}"]
        t = settings.target
        lines += ["", "[target]", f'mount = "{t.mount}"', f"pose = {toml_list(t.pose)}", "", "[target.points]"]
        lines += [f'"{i}" = {toml_list(p)}' for i, p in zip(t.ids, t.points, strict=True)]
        return lines

    def check(self, obs: Observations, minimum: bool) -> None:
        """Known cameras and target points, pixels inside the image."""
        settings = obs.settings
        assert isinstance(settings, PixelsSettings) and settings.target is not None
        target, src = settings.target, obs.source
        for i, (cam, tgt) in enumerate(zip(obs.ids[0], obs.ids[1], strict=True)):
            line = obs.lines[i]
            try:
                c = settings.camera(cam)
            except KeyError:
                names = ", ".join(x.name for x in settings.cameras)
                raise DataError(
                    f"row {line}, column camera: unknown camera {cam!r}; {settings.source} defines {names}", src
                ) from None
            if tgt not in target.ids:
                raise DataError(
                    f"row {line}, column target: unknown target point {tgt!r}; the target has points "
                    f"{', '.join(target.ids[:10])}{' ...' if len(target.ids) > 10 else ''}",
                    src,
                )
            u, v = obs.values[i]
            for col, x, size in (("u", u, c.width), ("v", v, c.height)):
                if not 0.0 <= x < size:
                    raise DataError(
                        f"row {line}, column {col}: {x:g} px is outside the image of camera {cam} "
                        f"(0 <= {col} < {size})",
                        src,
                    )

    def block(self, model: CalibrationModel, data: Observations, name: str, sigma: float | None = None) -> PixelsBlock:
        """A :class:`PixelsBlock`."""
        return PixelsBlock(model, data, name, sigma)

    def start(
        self, model: CalibrationModel, data: Observations, theta: np.ndarray, register: bool = True
    ) -> tuple[list[Parameter], dict[str, float]]:
        """Cameras and target from the approximate poses of the settings."""
        s = data.settings
        assert isinstance(s, PixelsSettings) and s.target is not None
        out: list[Parameter] = []
        for c in data.objects("camera"):
            cam = s.camera(c)
            out += pose_parameters(f"camera.{c}", xyzrpy_to_se3(cam.pose), owner=f"camera {c} ({cam.mount})")
        out += pose_parameters("target", xyzrpy_to_se3(s.target.pose), owner=f"target ({s.target.mount})")
        return out, {}

    def simulate(self, sim: Simulation, n: int, prefix: str) -> Observations:
        """A 1280 x 1024 camera and a 6 x 8 board of 25 mm squares, eye-to-hand or eye-in-hand (``sim.options``)."""
        scene = sim.world.get("pixels")
        if scene is None:
            eye = sim.options.get("eye", "to-hand")
            scene = pixel_scene(sim.model, sim.theta, eye, sim.rng)
            cam = replace(CAMERA, mount=scene["mount"], pose=_rough(scene["camera"], sim.rng))
            target_mount = "flange" if scene["mount"] == "fixed" else "fixed"
            geometry = TargetGeometry(
                tuple(str(k) for k in range(len(BOARD))), BOARD, target_mount, _rough(scene["target"], sim.rng)
            )
            sim.world["pixels"] = scene = {**scene, "cam": cam, "geometry": geometry}
            sim.truth.update(camera=_pose(scene["camera"]), target=_pose(scene["target"]), target_mount=target_mount)
        cam = scene["cam"]
        q = _pixel_configurations(sim, n, scene, cam)
        q, config, ids, values = _pixels(sim.model, sim.theta, q, scene, cam, sim.rng, sim.sigma)
        settings = PixelsSettings(self.name, sim.sigma, None, (cam,), scene["geometry"])
        return sim.observations(self, q, config, ids, values, settings, prefix)


def _pose(T: pin.SE3) -> list[float]:
    return [*map(float, T.translation), *map(float, pin.rpy.matrixToRpy(T.rotation))]


KINDS = (PixelsKind(),)
