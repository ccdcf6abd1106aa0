"""Robot models: loading, independent joints, forward kinematics and frame Jacobians.

A :class:`Robot` holds two Pinocchio models built from the same URDF:

* ``model`` -- built with ``mimic=True``: its configuration holds only the independent joints
  (for the linkage ``j1 j2 j4 j5``); a mimic joint follows ``multiplier * q + offset``.
* ``twin`` -- the same kinematic tree with every joint independent (for the linkage ``j1 .. j5``).
  Its forward kinematics at the *expanded* configuration :meth:`Robot.expand` is identical to
  ``model``'s, and Pinocchio's ``computeFrameKinematicRegressor`` accepts it (it refuses mimic
  models), so every derivative with respect to joint placements is taken on the twin.

Poses follow ``docs/notation.md``: ``T_a_b`` maps b coordinates into a.
"""

from __future__ import annotations

import logging
import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path

import numpy as np
import pinocchio as pin

from pincal.exceptions import (
    ConfigurationError,
    FrameNotFound,
    JointNotFound,
    RobotFileError,
    UnknownRobotError,
    UsageError,
)
from pincal.model.description import MeshSearch, description_text, text_sha256

log = logging.getLogger(__name__)

#: Robots known by name, with the frame that is measured by default.
EXAMPLE_ROBOTS = {
    "ur5": {"loader": "UR5Loader", "frame": "tool0", "lock": ()},
    "panda": {
        "loader": "PandaLoader",
        "frame": "panda_hand",
        "lock": ("panda_finger_joint1", "panda_finger_joint2"),
    },
}
KNOWN_ROBOTS = ("linkage", *EXAMPLE_ROBOTS)


def robot_data_dir() -> Path:
    """Folder holding ``linkage.urdf``, ``linkage.toml`` and ``meshes/``.

    In a source checkout this is ``robot/`` beside the package; in an installed wheel it is
    the package ``pincal.robot_data``.
    """
    package = Path(__file__).resolve().parent.parent  # pincal/
    source = package.parent / "robot"
    if (source / "linkage.urdf").is_file():
        return source
    import pincal.robot_data

    return Path(pincal.robot_data.__path__[0])


def linkage_urdf_path() -> Path:
    """Path of the constraining linkage's URDF."""
    return robot_data_dir() / "linkage.urdf"


@dataclass(frozen=True)
class MimicCoupling:
    """A dependent joint ``q[joint] = multiplier * q[mimicked] + offset``.

    Attributes:
        joint: Name of the dependent (mimic) joint.
        mimicked: Name of the independent joint it follows.
        multiplier: Gear ratio [-].
        offset: Offset [rad or m].
    """

    joint: str
    mimicked: str
    multiplier: float
    offset: float


def urdf_text(path: str | Path) -> str:
    """The URDF XML of ``path`` (:func:`pincal.model.description.description_text`: xacro expanded)."""
    return description_text(path)


def _read_urdf_xml(path: Path, text: str) -> ET.Element:
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise RobotFileError(str(path), f"malformed XML ({exc})") from None
    if root.tag != "robot":
        raise RobotFileError(str(path), f"root element is <{root.tag}>, a URDF needs <robot>")
    return root


def _mimic_couplings(root: ET.Element, path: Path) -> list[MimicCoupling]:
    couplings = []
    for joint in root.findall("joint"):  # not <transmission><joint>
        mimic = joint.find("mimic")
        if mimic is None:
            continue
        name = joint.get("name", "")
        numbers = {}
        for key, default in (("multiplier", "1"), ("offset", "0")):
            text = mimic.get(key, default)
            try:
                numbers[key] = float(text)
            except ValueError:
                raise RobotFileError(str(path), f"joint {name}: mimic {key} {text!r} is not a number") from None
            if not math.isfinite(numbers[key]):
                raise RobotFileError(str(path), f"joint {name}: mimic {key} {text!r} is not finite")
        couplings.append(MimicCoupling(name, mimic.get("joint", ""), numbers["multiplier"], numbers["offset"]))
    return couplings


def _unreadable_meshes(root: ET.Element, search: MeshSearch) -> list[tuple[str, str]]:
    """The mesh references of a URDF that are not read, with why (not found, outside its folders)."""
    out = {}
    for mesh in root.iter("mesh"):
        name = mesh.get("filename", "")
        found, why = search.resolve(name)
        if found is None:
            out[name] = why
    return sorted(out.items())


def mesh_search_path(extra: Sequence[str | Path] = (), environ: Mapping[str, str] | None = None) -> tuple[Path, ...]:
    """Folders searched for ``package://PKG/...`` meshes besides the URDF's own folders.

    ``extra`` first (``--package-path``), then ROS's ``ROS_PACKAGE_PATH`` and, for ROS 2,
    ``AMENT_PREFIX_PATH`` (each prefix's ``share``), as ``roslaunch`` and RViz resolve them.
    These are folders the user names (in the command or the environment): meshes are read
    from them (:class:`pincal.model.description.MeshSearch`).

    Args:
        extra: Folders given by the user (a folder holding packages, or a package folder).
        environ: The environment to read (default: the process's, ``os.environ``).
    """
    env = os.environ if environ is None else environ
    out = [Path(p) for p in extra]
    out += [Path(p) for p in env.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if p]
    out += [Path(p) / "share" for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return tuple(dict.fromkeys(out))


def resolve_mesh(filename: str, urdf: Path, package_path: Sequence[Path] = ()) -> Path | None:
    """File of a URDF mesh reference that may be read, or None (not found, or outside the allowed folders).

    :meth:`pincal.model.description.MeshSearch.resolve` with the URDF's folder and ``package_path``.
    """
    return MeshSearch(Path(urdf).parent, tuple(Path(p) for p in package_path)).resolve(filename)[0]


def missing_meshes_message(
    path: Path, unreadable: Sequence[tuple[str, str]], total: int, package_path: Sequence[Path]
) -> str:
    """The one line that says which meshes are not read, why, where they were looked for and how to add a folder."""
    searched = ", ".join(str(p) for p in package_path) if package_path else "no package folder given"
    missing = [m for m, _ in unreadable]
    packages = sorted({m[10:].partition("/")[0] for m in missing if m.startswith("package://")})
    named = f" (packages {', '.join(packages[:4])}{', ...' if len(packages) > 4 else ''})" if packages else ""
    return (
        f"{path}: {len(missing)} of {total} mesh files not read{named}, e.g. {unreadable[0][0]}: {unreadable[0][1]}; "
        f"searched the URDF's folders and {searched}; add the folder holding the packages with --package-path DIR "
        "or ROS_PACKAGE_PATH. The kinematics load; the viewer draws the joint skeleton instead"
    )


def default_frame(robot: Robot, joints: Sequence[str] | None = None) -> tuple[str, str]:
    """The frame measured by default: the link of the last of ``joints`` along the chain.

    The joint of ``joints`` (default: every independent joint) with the most of ``joints`` between
    it and the root is the last one the data move; its child link is the frame (the first body
    frame it carries). Ties (two branches equally deep) go to the first in the model's order.

    Returns:
        The frame and the joint that moves it.
    """
    twin = robot.twin
    names = robot.joint_names if joints is None else tuple(joints)
    ids = [twin.getJointId(n) for n in names if twin.existJointName(n)]
    if not ids:
        return robot.frame, ""
    chosen = set(ids)
    depth = {j: sum(1 for s in twin.supports[j] if s in chosen) for j in ids}
    last = max(ids, key=lambda j: (depth[j], -ids.index(j)))
    for f in twin.frames:
        if f.parentJoint == last and f.type == pin.FrameType.BODY:
            return f.name, twin.names[last]
    return robot.frame, twin.names[last]


def _build(path: Path, mimic: bool, text: str) -> pin.Model:
    try:
        return pin.buildModelFromXML(text, mimic=mimic)
    except (ValueError, RuntimeError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise RobotFileError(str(path), f"not a valid URDF robot ({first})") from exc


def _lock(model: pin.Model, joints: tuple[str, ...]) -> pin.Model:
    if not joints:
        return model
    ids = []
    for name in joints:
        if not model.existJointName(name):
            raise JointNotFound(name, list(model.names)[1:])
        ids.append(model.getJointId(name))
    return pin.buildReducedModel(model, ids, pin.neutral(model))


@dataclass(frozen=True, eq=False)
class Robot:
    """A robot for calibration: a mimic model, its non-mimic twin and a measured frame.

    Attributes:
        name: Short name (``linkage``, ``ur5``, a URDF stem).
        model: Pinocchio model whose configuration holds the independent joints only.
        twin: The same tree with every joint independent.
        couplings: Mimic couplings ``twin joint = multiplier * independent joint + offset``.
        frame: Default measured frame (``ee`` for the linkage).
        urdf_path: The robot description the models were built from (a result's robot: the path it
            records, which need not exist here).
        locked: Joints held at their neutral value.
        urdf: The URDF XML the models were built from (a xacro file's expansion): what a result
            JSON stores, and what the viewer and the URDF export read.
        meshes: Where its meshes may be read from (default: beside :attr:`urdf_path`).
        payload: A point mass the URDF does not describe, ``(mass [kg], centre [m] in the
            measured frame)`` (:meth:`with_payload`), or None.
    """

    name: str
    model: pin.Model
    twin: pin.Model
    couplings: tuple[MimicCoupling, ...]
    frame: str
    urdf_path: Path
    locked: tuple[str, ...] = field(default=())
    urdf: str = field(default="", repr=False)
    meshes: MeshSearch | None = field(default=None, repr=False)
    payload: tuple[float, tuple[float, float, float]] | None = None

    def __post_init__(self) -> None:
        if not self.twin.existFrame(self.frame):
            raise FrameNotFound(self.frame, self.frame_names)

    def __repr__(self) -> str:
        joints = ", ".join(self.joint_names[:8]) + (", ..." if len(self.joint_names) > 8 else "")
        locked = f", {len(self.locked)} held" if self.locked else ""
        urdf = str(self.urdf_path)
        return f"Robot({self.name!r}, frame={self.frame!r}, {self.nq} joints [{joints}]{locked}, urdf={urdf!r})"

    @property
    def mesh_search(self) -> MeshSearch:
        """Where the robot's meshes may be read from (:class:`pincal.model.description.MeshSearch`)."""
        return self.meshes if self.meshes is not None else MeshSearch(self.urdf_path.parent)

    @property
    def package_path(self) -> tuple[Path, ...]:
        """The folders named for its meshes (``--package-path``, ``ROS_PACKAGE_PATH``; :func:`mesh_search_path`)."""
        return self.mesh_search.folders

    @property
    def urdf_sha256(self) -> str:
        """SHA-256 of :attr:`urdf` (UTF-8), as a result JSON records it."""
        return text_sha256(self.urdf)

    def with_frame(self, frame: str) -> Robot:
        """The same robot measured at ``frame``.

        Raises:
            FrameNotFound: ``frame`` is not a frame of the model (the closest names suggested).
        """
        return self if frame == self.frame else replace(self, frame=frame)

    # -- names -------------------------------------------------------------------------------

    @cached_property
    def joint_names(self) -> tuple[str, ...]:
        """Independent joints, in configuration order."""
        return tuple(self.model.names[i] for i in range(1, self.model.njoints) if self.model.joints[i].nq > 0)

    @cached_property
    def twin_joint_names(self) -> tuple[str, ...]:
        """Every joint of the twin (independent and dependent), in tree order."""
        return tuple(self.twin.names[1:])

    @cached_property
    def frame_names(self) -> tuple[str, ...]:
        """Names of all frames of the model."""
        return tuple(f.name for f in self.twin.frames)

    @property
    def nq(self) -> int:
        """Size of an independent configuration."""
        return int(self.model.nq)

    def frame_id(self, frame: str) -> int:
        """Index of ``frame`` in the twin (and model) frame list.

        Raises:
            FrameNotFound: ``frame`` is not a frame of the model.
        """
        if not isinstance(frame, str) or not self.twin.existFrame(frame):
            raise FrameNotFound(str(frame), self.frame_names)
        return int(self.twin.getFrameId(frame))

    def twin_joint_id(self, joint: str) -> int:
        """Index of ``joint`` in the twin.

        Raises:
            JointNotFound: ``joint`` is not a joint of the twin.
        """
        if not self.twin.existJointName(joint):
            raise JointNotFound(joint, self.twin_joint_names)
        return int(self.twin.getJointId(joint))

    # -- configurations ----------------------------------------------------------------------

    def neutral(self) -> np.ndarray:
        """Neutral independent configuration (all zeros for revolute joints)."""
        return np.array(pin.neutral(self.model))

    def check_configuration(self, q: object) -> np.ndarray:
        """Validate an independent configuration.

        Args:
            q: Joint values in the order of :attr:`joint_names` [rad or m].

        Returns:
            ``q`` as a float array of shape ``(nq,)``.

        Raises:
            ConfigurationError: Wrong length or non-finite values.
        """
        try:
            arr = np.asarray(q, dtype=float)
        except (TypeError, ValueError):
            raise ConfigurationError(f"configuration {q!r} is not a vector of numbers") from None
        if arr.ndim != 1 or arr.shape[0] != self.nq:
            raise ConfigurationError(
                f"configuration has shape {arr.shape}, expected ({self.nq},) for joints {', '.join(self.joint_names)}"
            )
        bad = [self.joint_names[i] for i in np.flatnonzero(~np.isfinite(arr))]
        if bad:
            raise ConfigurationError(f"configuration has non-finite values at joints {', '.join(bad)}")
        return arr

    @cached_property
    def expansion(self) -> tuple[np.ndarray, np.ndarray]:
        """The affine map ``q_twin = E q + c`` as ``(E, c)`` (revolute/prismatic joints, nq == nv).

        ``E = d q_twin / d q`` [-], shape ``(twin.nq, nq)``; ``c`` the mimic offsets [rad or m].
        """
        E = np.zeros((self.twin.nq, self.model.nq))
        c = np.zeros(self.twin.nq)
        index = {}
        for name in self.joint_names:
            jm = self.model.joints[self.model.getJointId(name)]
            index[name] = (jm.idx_q, jm.nq)
        for name in self.twin_joint_names:
            jt = self.twin.joints[self.twin.getJointId(name)]
            if name in index:
                iq, n = index[name]
                E[jt.idx_q : jt.idx_q + n, iq : iq + n] = np.eye(n)
        for cp in self.couplings:
            if cp.joint in self.locked or cp.mimicked in self.locked:
                continue
            jt = self.twin.joints[self.twin.getJointId(cp.joint)]
            iq, _ = index[cp.mimicked]
            E[jt.idx_q, iq] = cp.multiplier
            c[jt.idx_q] = cp.offset
        E.setflags(write=False)
        c.setflags(write=False)
        return E, c

    @property
    def expansion_matrix(self) -> np.ndarray:
        """``d q_twin / d q`` [-], shape ``(twin.nq, nq)``."""
        return self.expansion[0]

    def expand(self, q: object) -> np.ndarray:
        """Twin configuration (dependent joints filled in) from an independent one."""
        arr = self.check_configuration(q)
        E, c = self.expansion
        return E @ arr + c

    def expand_many(self, q: np.ndarray) -> np.ndarray:
        """Twin configurations of independent ones, shape ``(m, nq)`` -> ``(m, twin.nq)``."""
        E, c = self.expansion
        return np.asarray(q, dtype=float) @ E.T + c

    # -- kinematics --------------------------------------------------------------------------

    def fk(self, q: object, frame: str | None = None) -> pin.SE3:
        """Pose ``T_base_frame`` of ``frame`` at configuration ``q``.

        Args:
            q: Independent configuration [rad or m].
            frame: Frame name; default :attr:`frame`.
        """
        fid = self.frame_id(frame or self.frame)
        data = self.twin.createData()
        pin.framesForwardKinematics(self.twin, data, self.expand(q))
        return pin.SE3(data.oMf[fid])

    def frame_jacobian(
        self, q: object, frame: str | None = None, reference: pin.ReferenceFrame = pin.LOCAL
    ) -> np.ndarray:
        """Frame Jacobian with respect to the independent joints (mimic handled).

        ``J = J_twin(q_twin) @ E``, ``E = d q_twin / d q``: a twist of the frame
        ``[v; omega]`` in ``reference`` per unit joint velocity.

        Returns:
            Array of shape ``(6, nq)``.
        """
        fid = self.frame_id(frame or self.frame)
        data = self.twin.createData()
        J = pin.computeFrameJacobian(self.twin, data, self.expand(q), fid, reference)
        return np.asarray(J) @ self.expansion_matrix

    def random_configuration(
        self, rng: np.random.Generator, margin: float = 0.0, size: int | None = None
    ) -> np.ndarray:
        """Configuration drawn uniformly inside the joint limits shrunk by ``margin``.

        Unbounded (continuous) joints are drawn in [-pi, pi].

        Args:
            rng: Random generator.
            margin: Fraction of each joint range kept free at both ends [-].
            size: Draw ``size`` configurations at once, shape ``(size, nq)`` (the same
                numbers as ``size`` successive calls).
        """
        lo = np.array(self.model.lowerPositionLimit, dtype=float)
        hi = np.array(self.model.upperPositionLimit, dtype=float)
        lo = np.where(np.isfinite(lo) & (np.abs(lo) < 1e6), lo, -math.pi)
        hi = np.where(np.isfinite(hi) & (np.abs(hi) < 1e6), hi, math.pi)
        span = hi - lo
        shape = None if size is None else (size, lo.size)
        return rng.uniform(lo + margin * span, hi - margin * span, size=shape)

    def with_locked(self, joints: tuple[str, ...]) -> Robot:
        """A copy with more joints locked at their neutral value (e.g. joints a data set lacks)."""
        joints = tuple(j for j in joints if j not in self.locked)
        for j in joints:
            if j not in self.joint_names:
                raise JointNotFound(j, self.joint_names)
        dependents = tuple(c.joint for c in self.couplings if c.mimicked in joints and c.joint not in joints)
        locked = joints + dependents
        couplings = tuple(c for c in self.couplings if c.mimicked not in locked and c.joint not in locked)
        twin = _lock(self.twin, locked)
        # Pinocchio cannot reduce a mimic model around a locked directing joint: when no
        # coupling survives, the reduced twin is the model; otherwise reduce the mimic model.
        model = twin.copy() if not couplings else _lock(self.model, tuple(j for j in locked if j in self.joint_names))
        return Robot(
            name=self.name,
            model=model,
            twin=twin,
            couplings=couplings,
            frame=self.frame,
            urdf_path=self.urdf_path,
            locked=self.locked + locked,
            urdf=self.urdf,
            meshes=self.meshes,
            payload=self.payload,
        )

    def gravity_torques(self, q_twin: np.ndarray) -> np.ndarray:
        """Gravity torques (forces) on the twin's joints at twin configurations ``(n, twin.nq)``: ``(n, nv)`` [N m, N].

        Pinocchio's ``computeGeneralizedGravity`` with the URDF's inertias (and the payload), what a
        joint's compliance multiplies.
        """
        q_twin = np.atleast_2d(np.asarray(q_twin, dtype=float))
        data, gravity = self.twin.createData(), pin.computeGeneralizedGravity
        tau = np.empty((len(q_twin), self.twin.nv))
        for i, x in enumerate(q_twin):
            tau[i] = gravity(self.twin, data, x)
        return tau

    def with_payload(self, mass: float, centre: Sequence[float] = (0.0, 0.0, 0.0)) -> Robot:
        """A copy carrying a point mass ``mass`` [kg] at ``centre`` [m] in the measured frame.

        A tool, a marker plate or a load the URDF does not describe: its weight joins the gravity
        torques the joint compliances multiply (``computeGeneralizedGravity``); the geometry is
        unchanged. ``mass = 0`` gives the robot itself.

        Raises:
            UsageError: A mass not in [0, 1000) kg or a centre not three finite numbers within 10 m.
        """
        c = np.asarray(centre, dtype=float).reshape(-1)
        if isinstance(mass, bool) or not (isinstance(mass, (int, float)) and math.isfinite(mass) and 0 <= mass < 1000):
            raise UsageError(f"payload mass must be a number of kilograms in [0, 1000), got {mass!r}")
        if c.shape != (3,) or not np.all(np.isfinite(c)) or np.abs(c).max() >= 10:
            raise UsageError(f"payload centre must be x, y, z [m] in the measured frame (within 10 m), got {list(c)}")
        if mass == 0:
            return replace(self, payload=None) if self.payload is not None else self
        models = []
        for m in (self.twin, self.model):
            m = m.copy()
            if m.existFrame(self.frame):
                f = m.frames[m.getFrameId(self.frame)]
                inertia = pin.Inertia(float(mass), f.placement.act(c), np.zeros((3, 3)))
                m.appendBodyToJoint(f.parentJoint, inertia, pin.SE3.Identity())
            models.append(m)
        twin, model = models
        return replace(self, twin=twin, model=model, payload=(float(mass), (float(c[0]), float(c[1]), float(c[2]))))


def load_urdf(
    path: str | Path,
    frame: str | None = None,
    name: str | None = None,
    lock: tuple[str, ...] = (),
    *,
    text: str | None = None,
    meshes: MeshSearch | None = None,
    package_path: Sequence[str | Path] | None = None,
) -> Robot:
    """Load any URDF (or ``.urdf.xacro``, expanded with the ``xacro`` package) as a :class:`Robot`.

    A ``.xacro`` file is a program (:mod:`pincal.model.description`): it is expanded here only
    when ``text`` is not given, so give only files the user named.

    Args:
        path: URDF or xacro file (with ``text``: the file ``text`` came from, for messages and
            the robot's name; it need not exist).
        frame: Measured frame; default: the last frame of the tree.
        name: Short name; default: the file stem.
        lock: Joints locked at their neutral value (e.g. gripper fingers).
        text: The URDF XML itself (a result JSON's stored description): ``path`` is not read.
        meshes: Where meshes may be read from (default: beside ``path``).
        package_path: Folders searched for ``package://`` meshes; default
            :func:`mesh_search_path` (``ROS_PACKAGE_PATH``, ``AMENT_PREFIX_PATH``).

    Raises:
        RobotFileError: Missing or malformed file, ``$(env VAR)`` in a xacro file.
        FrameNotFound: ``frame`` is not a frame of the model.
    """
    path = Path(path)
    if text is None:
        text = description_text(path)
        path = path.resolve()
    meshes = meshes if meshes is not None else MeshSearch(path.parent)
    root = _read_urdf_xml(path, text)
    # the folders the user names (in the command or the environment) are mesh folders too
    meshes = MeshSearch(meshes.base, tuple(dict.fromkeys(meshes.folders + mesh_search_path(package_path or ()))))
    unreadable = _unreadable_meshes(root, meshes) if meshes.base is not None or meshes.folders else []
    if unreadable:
        total = len({m.get("filename", "") for m in root.iter("mesh")})
        log.warning("%s", missing_meshes_message(path, unreadable, total, meshes.folders))
    couplings = _mimic_couplings(root, path)
    twin = _build(path, mimic=False, text=text)
    if twin.nq == 0:
        raise RobotFileError(str(path), "the URDF has no movable joint: there is nothing to calibrate")
    model = _build(path, mimic=True, text=text) if couplings else twin.copy()
    if lock:
        locked_couplings = [c for c in couplings if c.joint in lock or c.mimicked in lock]
        if locked_couplings:
            # Locking a mimicked joint in a mimic model is not supported by Pinocchio's
            # reduction; with every coupled joint locked the twin reduction is the model.
            lock = tuple(dict.fromkeys(lock + tuple(c.joint for c in locked_couplings)))
            couplings = [c for c in couplings if c not in locked_couplings]
            twin = _lock(twin, lock)
            model = twin.copy() if not couplings else _lock(_build(path, mimic=True, text=text), lock)
        else:
            twin = _lock(twin, lock)
            model = _lock(model, lock)
    frame = frame or twin.frames[len(twin.frames) - 1].name
    return Robot(
        name=name or path.stem,
        model=model,
        twin=twin,
        couplings=tuple(couplings),
        frame=frame,
        urdf_path=path,
        locked=tuple(lock),
        urdf=text,
        meshes=meshes,
    )


def load_linkage() -> Robot:
    """The constraining linkage of the paper (``robot/linkage.urdf``), measured at ``ee``."""
    return load_urdf(linkage_urdf_path(), frame="ee", name="linkage")


def example_robot_urdf(name: str) -> Path:
    """URDF path of an example-robot-data robot (``ur5``, ``panda``)."""
    if name not in EXAMPLE_ROBOTS:
        raise UnknownRobotError(name, KNOWN_ROBOTS)
    from os.path import join

    import example_robot_data.robots_loader as loaders

    loader = getattr(loaders, str(EXAMPLE_ROBOTS[name]["loader"]))
    rel = join(loader.path, loader.urdf_subpath, loader.urdf_filename)
    return Path(loaders.getModelPath(rel)) / rel


def robot_file(spec: str | Path) -> Path | None:
    """The URDF file a robot spec reads (None for an unknown name: loading it will say why)."""
    text = str(spec)
    if text == "linkage":
        return linkage_urdf_path()
    if text in EXAMPLE_ROBOTS:
        return example_robot_urdf(text)
    return Path(text) if Path(text).exists() else None


def load_robot(
    spec: str | Path = "linkage",
    frame: str | None = None,
    package_path: Sequence[str | Path] | None = None,
    *,
    urdf: str | None = None,
    mesh_folders: tuple[Path, ...] = (),
    beside: bool | None = None,
) -> Robot:
    """Load a robot by name (``linkage``, ``ur5``, ``panda``) or URDF path.

    Args:
        spec: Robot name or path of a ``.urdf`` or ``.urdf.xacro`` file (a xacro file is a
            program: it is expanded, so give only files the user named).
        frame: Measured frame; default the robot's usual end frame.
        urdf: The robot's URDF XML (a result JSON's stored description): nothing is read or
            expanded, ``spec`` names the robot (its defaults, its folder of meshes).
        mesh_folders: More folders meshes may be read from (``--package-path``).
        beside: Whether meshes may be read beside ``spec`` (default: yes, except for a path
            with ``urdf`` given: a result's recorded path is not trusted on its own).
        package_path: Folders searched for ``package://`` meshes (:func:`load_urdf`).

    Raises:
        UnknownRobotError: ``spec`` is neither a known name nor a URDF path.
    """
    text = str(spec)
    known = text in KNOWN_ROBOTS
    if not known and not (text.endswith((".urdf", ".xacro")) or Path(text).exists() or urdf is not None):
        raise UnknownRobotError(text, KNOWN_ROBOTS)
    path = (linkage_urdf_path() if text == "linkage" else example_robot_urdf(text)) if known else Path(text)
    info = EXAMPLE_ROBOTS.get(text, {})
    default_frame = "ee" if text == "linkage" else str(info["frame"]) if info else None
    if beside is None:
        beside = urdf is None or known
    folder = path.resolve().parent if beside else None
    return load_urdf(
        path,
        frame=frame or default_frame,
        name=text if known else None,
        lock=tuple(info.get("lock", ())),
        text=urdf,
        meshes=MeshSearch(folder, tuple(mesh_folders)),
        package_path=package_path,
    )
