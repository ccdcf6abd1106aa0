"""A virtual testbed for any robot and any measurement kind (``pincal simulate --robot ... --kind ...``).

A true robot is the nominal one with placement errors: every joint placement on the chain moved
by ``N(0, 1 mm)`` per axis and turned by ``N(0, 2 mrad)``, plus a zero offset ``N(0, 0.01 rad)``
about the joint's own axis (the ``placements`` preset's slots), and the tool point moved by
1 mm. Configurations are drawn by :func:`pincal.configurations.draw_configurations` inside the
joint limits (5 % margin) and free of self-collisions and of the floor (Pinocchio's collision
model, where the URDF has one). Each kind then measures what its device would:

* ``pose`` / ``point`` -- a tracker 2 m in front of the robot measures the tool frame
  (0.05 mm, and 0.5 mrad for orientations);
* ``points`` -- four mocap markers on a plate 6 cm around the flange (0.3 mm); a marker is seen
  when its outward normal faces the tracker (angle below 75 degrees) -- the occlusion rule;
* ``plane`` -- a probe (ball of 3 mm radius at the tool point) touches three planes (a table and
  two walls placed where the robot reaches); each drawn configuration is moved onto a plane by
  Newton steps on the true kinematics (minimum-norm in the joints), the contact noise (0.02 mm)
  along the normal, and kept only if still inside the limits and free of collisions (the
  planes themselves are not collision objects);
* ``sphere`` -- a ball bar of known length 0.2 m from a pivot placed in the workspace (0.02 mm);
* ``pixels`` -- a 1280 x 1024 camera (f = 1000 px, mild distortion) and a 6 x 8 checkerboard of
  25 mm squares: eye-to-hand (camera 1.6 m in front, board on the flange) or eye-in-hand
  (camera on the flange, board on the table); a corner is seen when it is in the image, in
  front of the camera and the board faces the camera (angle below 70 degrees); 0.3 px noise.
  The settings give the camera and board poses rounded as a person would measure them
  (2 cm, 2 degrees off): the start of their identification.

Every experiment also writes held-out configurations measured as poses by the tracker
(``verification_poses.csv``), the common yardstick of the kinds.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pinocchio as pin

from pincal.calibration_model import CalibrationModel
from pincal.configurations import CollisionChecker, draw_configurations, within_limits
from pincal.exceptions import UsageError
from pincal.observations import (
    DEFAULT_SIGMA,
    Camera,
    KindSettings,
    Observations,
    TargetGeometry,
    observations_csv,
    settings_toml,
)
from pincal.parameters import Kind
from pincal.poses import PoseSet, pose_set_csv
from pincal.presets import make_preset
from pincal.robot import Robot
from pincal.synthetic import simulate_pose_set

KINDS = ("pose", "point", "points", "plane", "sphere", "pixels")
#: The tracker of pose, point and points kinds: ``T_base_ref`` (2 m in front, facing the robot).
TRACKER = pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, math.pi), np.array([2.0, 0.3, 0.6]))
POSE_SIGMA = (0.05e-3, 0.5e-3)  # tracker: position [m], orientation [rad]
PROBE_RADIUS = 3e-3
BAR_LENGTH = 0.2


@dataclass(frozen=True)
class SimulationOptions:
    """What to simulate.

    Attributes:
        kind: One of :data:`KINDS`.
        poses: Identification configurations.
        verify: Verification configurations.
        sigma: Noise [m, px] (None: the kind's default: tracker 0.05 mm, mocap 0.3 mm, probe
            0.02 mm, camera 0.3 px).
        eye: ``to-hand`` (fixed camera) or ``in-hand`` (camera on the flange), for pixels.
        translation: Placement error per axis [m].
        rotation: Placement rotation error per axis [rad].
        offset: Joint zero-offset error [rad].
    """

    kind: str = "pose"
    poses: int = 60
    verify: int = 30
    sigma: float | None = None
    eye: str = "to-hand"
    translation: float = 1e-3
    rotation: float = 2e-3
    offset: float = 0.01

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise UsageError(f"unknown kind {self.kind!r}: expected one of {', '.join(KINDS)}")
        if self.eye not in ("to-hand", "in-hand"):
            raise UsageError(f"eye {self.eye!r}: expected to-hand or in-hand")

    def noise(self) -> float:
        """The noise used [m or px]."""
        if self.sigma is not None:
            return self.sigma
        return POSE_SIGMA[0] if self.kind in ("pose", "point") else DEFAULT_SIGMA[self.kind]


@dataclass(frozen=True, eq=False)
class Experiment:
    """A simulated experiment.

    Attributes:
        robot: The robot.
        kind: The kind.
        identification: The identification measurements (pose set or observations).
        verification: The verification measurements, same kind and objects.
        verification_poses: Held-out configurations measured as poses by the tracker.
        truth: What was true (parameters by name, objects, noise), JSON-ready.
    """

    robot: Robot
    kind: str
    identification: PoseSet | Observations
    verification: PoseSet | Observations
    verification_poses: PoseSet
    truth: dict = field(default_factory=dict)


class TrueKinematics:
    """The true robot's tool point and its joint Jacobian (for contacts), in the robot's base.

    Args:
        model: A calibration model of the robot.
        theta: The true parameter values.
    """

    def __init__(self, model: CalibrationModel, theta: np.ndarray):
        self.robot = model.robot
        self.twin = model.apply(theta)
        self.data = self.twin.createData()
        self.fid = self.robot.frame_id(self.robot.frame)

    def point(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tool point ``p_base_ee`` [m] and ``dp/dq``, shape ``(3, nq)``."""
        x = self.robot.expand(q)
        pin.computeJointJacobians(self.twin, self.data, x)
        pin.updateFramePlacements(self.twin, self.data)
        J = pin.getFrameJacobian(self.twin, self.data, self.fid, pin.LOCAL_WORLD_ALIGNED)[:3]
        return np.array(self.data.oMf[self.fid].translation), J @ self.robot.expansion_matrix

    def project(self, q0: np.ndarray, constraint: Callable, iterations: int = 30) -> np.ndarray | None:
        """``q`` near ``q0`` with ``constraint(p) = (e, de/dp) = 0``: minimum-norm Newton steps (None if it fails)."""
        q = np.array(q0, dtype=float)
        for _ in range(iterations):
            p, J = self.point(q)
            e, g = constraint(p)
            if abs(e) < 1e-13:
                return q
            grad = g @ J
            q = q - grad * (e / max(float(grad @ grad), 1e-300))
        return None


def true_parameters(model: CalibrationModel, rng: np.random.Generator, opts: SimulationOptions) -> np.ndarray:
    """True values: every robot parameter moved (module docstring); base parameters untouched.

    Translations get ``N(0, translation)``, rotations ``N(0, rotation)``, and a joint's zero
    offset (an ``offset`` parameter, or the slot of a placement about the joint's own axis)
    ``N(0, offset)``.
    """
    ps = model.parameters
    theta = ps.nominal.copy()
    robot = model.robot
    axis_slots = {f"{j}.{_axis_of(robot, j)}" for j in robot.joint_names}
    for i, p in enumerate(ps):
        if p.kind in (Kind.BASE, Kind.NUISANCE) or not p.free:
            continue
        if p.kind == Kind.OFFSET or p.name in axis_slots:
            theta[i] += rng.normal(scale=opts.offset)
        else:
            theta[i] += rng.normal(scale=opts.translation if p.unit == "m" else opts.rotation)
    return theta


def _axis_of(robot: Robot, joint: str) -> str:
    short = robot.twin.joints[robot.twin_joint_id(joint)].shortname()
    return {"RX": "rx", "RY": "ry", "RZ": "rz", "PX": "x", "PY": "y", "PZ": "z"}.get(short[-2:], "")


def _draw(robot: Robot, n: int, rng: np.random.Generator, checker: CollisionChecker) -> np.ndarray:
    return draw_configurations(robot, n, rng, margin=0.05, checker=checker)


def _valid(robot: Robot, q: np.ndarray, checker: CollisionChecker) -> bool:
    return bool(within_limits(robot, q[None])[0]) and checker.collision(q) is None


# -- kinds -------------------------------------------------------------------------------------


def _label(obs_q: list[np.ndarray], prefix: str) -> tuple[tuple[str, ...], np.ndarray]:
    return tuple(f"{prefix}{i + 1:03d}" for i in range(len(obs_q))), np.array(obs_q)


def _contacts(
    truth: TrueKinematics,
    objects: dict[str, Callable],
    n: int,
    rng: np.random.Generator,
    checker: CollisionChecker,
    sigma: float,
) -> tuple[list[np.ndarray], list[str]]:
    """``n`` valid configurations on the objects' constraints (in turn), with noise ``sigma`` along them."""
    robot = truth.robot
    qs: list[np.ndarray] = []
    ids: list[str] = []
    names = list(objects)
    tries = 0
    while len(qs) < n:
        tries += 1
        if tries > 200 * n + 1000:
            raise UsageError(f"only {len(qs)} of {n} contacts found inside the joint limits without collisions")
        name = names[len(qs) % len(names)]
        eps = rng.normal(scale=sigma)
        q = truth.project(_draw(robot, 1, rng, checker)[0], lambda p, f=objects[name], e=eps: f(p, e))
        if q is not None and _valid(robot, q, checker):
            qs.append(q)
            ids.append(name)
    return qs, ids


def _place_objects(truth: TrueKinematics, rng: np.random.Generator, checker: CollisionChecker) -> np.ndarray:
    """Tool points of valid configurations: where the robot reaches (to place planes and pivots)."""
    return np.array([truth.point(q)[0] for q in _draw(truth.robot, 60, rng, checker)])


def simulate_planes(truth: TrueKinematics, n: int, rng, checker, sigma: float, planes=None):  # noqa: ANN001, ANN201
    """Plane contacts: ``(observations pieces, planes {id: (normal, offset)})``."""
    if planes is None:
        reach = _place_objects(truth, rng, checker)
        planes = {}
        for j, n0 in enumerate(([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])):
            nrm = np.array(n0) + rng.normal(scale=0.1, size=3)
            nrm /= np.linalg.norm(nrm)
            planes[f"p{j + 1}"] = (nrm, float(np.percentile(reach @ nrm, 40)))

    def on(nrm: np.ndarray, d: float) -> Callable:
        return lambda p, e: (float(nrm @ p - d - PROBE_RADIUS - e), nrm)

    qs, ids = _contacts(truth, {k: on(*v) for k, v in planes.items()}, n, rng, checker, sigma)
    return qs, (tuple(ids),), np.zeros((len(ids), 0)), planes


def simulate_spheres(truth: TrueKinematics, n: int, rng, checker, sigma: float, spheres=None):  # noqa: ANN001, ANN201
    """Ball-bar readings: tool point at the bar length from the pivot."""
    if spheres is None:
        reach = _place_objects(truth, rng, checker)
        spheres = {"s1": (np.median(reach, axis=0) + np.array([0.0, 0.0, -0.05]), BAR_LENGTH)}

    def on(c: np.ndarray, rho: float) -> Callable:
        return lambda p, e: (float(np.linalg.norm(p - c) - rho - e), (p - c) / np.linalg.norm(p - c))

    qs, ids = _contacts(truth, {k: on(*v) for k, v in spheres.items()}, n, rng, checker, sigma)
    return qs, (tuple(ids),), np.zeros((len(ids), 0)), spheres


#: Mocap markers on a plate around the flange: position in ``ee`` [m] and outward normal.
MARKERS = {
    "m1": ((0.06, 0.0, 0.02), (1.0, 0.0, 1.0)),
    "m2": ((0.0, 0.06, 0.02), (0.0, 1.0, 1.0)),
    "m3": ((-0.06, 0.0, 0.02), (-1.0, 0.0, 1.0)),
    "m4": ((0.0, -0.05, 0.03), (0.0, -1.0, 1.0)),
}
#: A marker is seen when its normal is within this angle of the direction to the tracker [rad].
MARKER_CONE = math.radians(75.0)


def simulate_markers(model: CalibrationModel, theta: np.ndarray, q: np.ndarray, rng, sigma: float):  # noqa: ANN001, ANN201
    """Marker sightings at ``q`` (tracker at the ``ref`` origin; the occlusion rule of the module docstring)."""
    R, p = model.predict(theta, q)
    rows: list[tuple[int, str, np.ndarray]] = []
    for c in range(len(q)):
        for name, (m, nrm) in MARKERS.items():
            x = R[c] @ np.array(m) + p[c]
            n = R[c] @ (np.array(nrm) / np.linalg.norm(nrm))
            if n @ (-x) > math.cos(MARKER_CONE) * np.linalg.norm(x):
                rows.append((c, name, x + rng.normal(scale=sigma, size=3)))
    config = np.array([r[0] for r in rows], dtype=int)
    return config, (tuple(r[1] for r in rows),), np.array([r[2] for r in rows])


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


def _sightings(block_frames, scene: dict, cam: Camera) -> list[list[int]]:  # noqa: ANN001
    """Visible board corners per configuration (in the image, in front, board facing the camera)."""
    from pincal.residuals.pixels import project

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


def _pixels(model, theta, q, scene, cam, rng, sigma, min_points=6):  # noqa: ANN001, ANN201
    """Pixel sightings at ``q`` (configurations with fewer than ``min_points`` corners are dropped)."""
    from pincal.residuals.pixels import project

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


def _pixel_configurations(model, theta, n, rng, checker, scene, cam):  # noqa: ANN001, ANN201
    """Valid configurations where the camera sees at least 6 corners."""
    out: list[np.ndarray] = []
    for _ in range(400):
        q = _draw(model.robot, 100, rng, checker)
        R, p = model.predict(theta, q)
        seen = _sightings((R, p), scene, cam)
        out += [q[c] for c in range(len(q)) if len(seen[c]) >= 6]
        if len(out) >= n:
            return np.array(out[:n])
    raise UsageError(f"only {len(out)} of {n} configurations see the board; the camera is badly placed")


@dataclass
class _World:
    """The true world of one experiment: what each kind's objects are."""

    kind: str
    truth: dict = field(default_factory=dict)
    objects: dict = field(default_factory=dict)


def make_world(model: CalibrationModel, theta: np.ndarray, opts: SimulationOptions, rng: np.random.Generator) -> _World:
    """The true world of ``opts.kind`` (objects are placed when first measured; the camera now)."""
    world = _World(opts.kind)
    if opts.kind == "pixels":
        scene = pixel_scene(model, theta, opts.eye, rng)
        cam = replace(CAMERA, mount=scene["mount"], pose=_rough(scene["camera"], rng))
        world.objects["pixels"] = (scene, cam)
        world.truth.update(
            camera=_pose(scene["camera"]),
            target=_pose(scene["target"]),
            target_mount="flange" if scene["mount"] == "fixed" else "fixed",
            target_rough=_rough(scene["target"], rng),
        )
    return world


def measure(
    model: CalibrationModel,
    theta: np.ndarray,
    world: _World,
    n: int,
    rng: np.random.Generator,
    checker: CollisionChecker,
    opts: SimulationOptions,
    prefix: str,
) -> PoseSet | Observations:
    """One set of measurements of ``world.kind`` by the true robot ``(model, theta)``.

    For pose, point and points kinds ``theta`` holds the tracker's base frame; for the others
    the base is the identity (``ref`` is the robot's base).
    """
    robot = model.robot
    kind, sigma = world.kind, opts.noise()
    if kind in ("pose", "point"):
        q = _draw(robot, n, rng, checker)
        return simulate_pose_set(model, theta, q, rng, sigma, POSE_SIGMA[1], kind == "point", prefix=prefix)
    settings = KindSettings(kind, sigma)
    if kind == "points":
        q = _draw(robot, n, rng, checker)
        config, ids, values = simulate_markers(model, theta, q, rng, sigma)
    elif kind in ("plane", "sphere"):
        truth = TrueKinematics(model, theta)
        make = simulate_planes if kind == "plane" else simulate_spheres
        qs, ids, values, objects = make(truth, n, rng, checker, sigma, world.objects.get(kind))
        world.objects[kind] = objects
        q, config = np.array(qs), np.arange(len(qs))
        settings = KindSettings(kind, sigma, PROBE_RADIUS if kind == "plane" else 0.0)
        if kind == "sphere":
            settings = KindSettings(kind, sigma, radii={k: float(v[1]) for k, v in objects.items()})
    else:
        scene, cam = world.objects["pixels"]
        q = _pixel_configurations(model, theta, n, rng, checker, scene, cam)
        q, config, ids, values = _pixels(model, theta, q, scene, cam, rng, sigma)
        ids_board = tuple(str(k) for k in range(len(BOARD)))
        geometry = TargetGeometry(ids_board, BOARD, world.truth["target_mount"], world.truth["target_rough"])
        settings = KindSettings(kind, sigma, cameras=(cam,), target=geometry)
    used = np.unique(config)  # configurations where nothing was seen are not in the file
    q, config = np.asarray(q)[used], np.searchsorted(used, config)
    labels = tuple(f"{prefix}{i + 1:03d}" for i in range(len(q)))
    return Observations(kind, robot.joint_names, labels, q, config, ids, values, settings)


def simulate_experiment(
    robot: Robot, opts: SimulationOptions, rng: np.random.Generator, preset: str = "placements"
) -> Experiment:
    """A true robot and world, then identification and verification measurements (module docstring).

    Args:
        robot: The robot (any URDF).
        opts: What to simulate.
        rng: Random generator.
        preset: The preset whose parameters carry the true errors (with a full tool frame).
    """
    ps = make_preset(preset, robot, position_only=False)
    if not all(n in ps.names for n in ("X", "Y", "Z", "Rx", "Ry", "Rz")):
        raise UsageError(f"preset {preset!r} has no base frame X..Rz: the simulator places the tracker with it")
    ps = ps.with_nominal(_base_values(TRACKER), recenter_bounds=True)
    model = CalibrationModel(robot, ps)
    theta = true_parameters(model, rng, opts)
    if opts.kind in ("plane", "sphere", "pixels"):
        # no tracker: ref is the robot's base
        theta[[ps.index(n) for n in ("X", "Y", "Z", "Rx", "Ry", "Rz")]] = 0.0
    checker = CollisionChecker(robot)
    world = make_world(model, theta, opts, rng)
    ident = measure(model, theta, world, opts.poses, rng, checker, opts, "c")
    verify = measure(model, theta, world, opts.verify, rng, checker, opts, "v")
    q_held = _draw(robot, opts.verify, rng, checker)
    tracker = ps.values(_base_values(TRACKER))
    theta_trk = theta.copy()
    base_idx = [ps.index(n) for n in ("X", "Y", "Z", "Rx", "Ry", "Rz")]
    theta_trk[base_idx] = tracker[base_idx]
    held = simulate_pose_set(model, theta_trk, q_held, rng, POSE_SIGMA[0], POSE_SIGMA[1], prefix="h")
    truth = {
        "robot": robot.name,
        "frame": robot.frame,
        "kind": opts.kind,
        "noise": opts.noise(),
        "preset": preset,
        "parameters": {n: float(v) for n, v in zip(ps.names, theta, strict=True)},
        "tracker": _pose(TRACKER),
        "objects": _objects_json(world),
        **{k: v for k, v in world.truth.items() if k in ("camera", "target", "target_mount")},
    }
    return Experiment(robot, opts.kind, ident, verify, held, truth)


def _base_values(T: pin.SE3) -> dict[str, float]:
    from pincal.parameters import base_values

    return base_values(T)


def _pose(T: pin.SE3) -> list[float]:
    return [*map(float, T.translation), *map(float, pin.rpy.matrixToRpy(T.rotation))]


def _objects_json(world: _World) -> dict:
    out: dict = {}
    for name, (a, b) in world.objects.get("plane", {}).items():
        out[f"plane {name}"] = {"normal": [float(x) for x in a], "offset_m": float(b), "probe_radius_m": PROBE_RADIUS}
    for name, (c, r) in world.objects.get("sphere", {}).items():
        out[f"sphere {name}"] = {"centre_m": [float(x) for x in c], "radius_m": float(r)}
    if world.kind == "points":
        out["markers"] = {k: {"position_m": list(m), "normal": list(n)} for k, (m, n) in MARKERS.items()}
    return out


def experiment_files(exp: Experiment) -> dict[str, str]:
    """The files of an experiment, by name.

    ``identification.csv`` and ``verification.csv`` (with their ``.toml`` for the kinds that have
    settings), ``verification_poses.csv`` and ``truth.json``.
    """
    files = {}
    for name, m in (("identification", exp.identification), ("verification", exp.verification)):
        if isinstance(m, PoseSet):
            files[f"{name}.csv"] = pose_set_csv(m)
        else:
            files[f"{name}.csv"] = observations_csv(m)
            files[f"{name}.toml"] = settings_toml(m.settings)
    files["verification_poses.csv"] = pose_set_csv(exp.verification_poses)
    files["truth.json"] = json.dumps(exp.truth, indent=2) + "\n"
    return files


def write_experiment(folder: Path, exp: Experiment) -> list[Path]:
    """Write :func:`experiment_files` into ``folder`` (created if its parent exists), all or none."""
    from pincal.outputs import Outputs

    files = experiment_files(exp)
    outputs = Outputs()
    outputs.folder(folder, files)
    with outputs.transaction():
        for name, text in files.items():
            outputs.write_text(folder / name, text)
    return [folder / name for name in files]


def preset_for(robot: Robot, preset: str, kind: str):  # noqa: ANN201 -- a ParameterSet
    """The preset ``preset`` built for what ``kind`` sees (a tool point or a full tool frame)."""
    return make_preset(preset, robot, position_only=kind not in ("pose",))
