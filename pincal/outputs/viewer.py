"""The before/after viewer: what the calibration changed, shown on the robot.

A :class:`ViewerScene` holds the robot with its nominal and calibrated placements and the pose
sets to show; :func:`pincal.outputs.viewer_page.write_viewer_page` writes it as one self-contained HTML page (meshcat's
three.js bundle, the meshes embedded once each, plain-DOM controls; it works from ``file://``)
and :func:`serve` serves the same page on loopback. The page shows:

* the calibrated robot (link meshes, or a stick figure of its joints where meshes are missing),
  and a translucent nominal ghost;
* at each pose the measured frame (a triad; a point for position-only sets) and the error
  segments from the calibrated and the nominal predictions to it, coloured by magnitude;
* an exaggeration ``k`` (x1 to x1000) applied to every deviation from the calibrated robot, so
  that millimetre errors show at robot scale (:func:`exaggerated_model`): every placement of the
  ghost is ``M_cal * exp(k * log(M_cal^-1 * M_nom))`` and every measurement is drawn at
  ``p_pred + k * (p_meas - p_pred)`` with rotation ``R_pred * exp(k * log(R_pred^T R_meas))``;
* a pose selector per set with that pose's errors, play-through, and a toggle per layer.

Scene coordinates are the calibrated robot's base frame (placed by ``view`` in the page). The
measurement frame ``ref`` is mapped into it by the calibrated ``T_base_ref``; the ghost stands on
``T_base_ref,cal * T_base_ref,nom^-1``, so that its measured frame lands where the nominal model
predicts the measurement (the base is the first placement of the chain).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import pinocchio as pin

from pincal.compensation.compliance import Compliances, compliances_of, loads
from pincal.exceptions import ConfigurationError, UsageError
from pincal.kinds.pose_set import PoseSet
from pincal.model.calibration_model import CalibrationModel
from pincal.model.robot import Robot

#: Exaggeration factors offered by the page.
LEVELS = (1, 10, 100, 1000)
#: Kinds of measurement glyphs the page can draw.
GLYPH_KINDS = ("point", "plane", "sphere", "frustum")


@dataclass(frozen=True, eq=False)
class Glyph:
    """A measurement other than a pose, drawn in the measured layer.

    Attributes:
        kind: ``point`` (a dot), ``plane`` (a square patch with its normal, the frame's z),
            ``sphere`` (wire sphere of radius ``size``) or ``frustum`` (a camera looking along
            its z, depth ``size``).
        T_base_glyph: Pose of the glyph in the robot base frame [m], 4x4.
        size: Size of the glyph [m] (patch edge, radius, frustum depth; dot diameter).
        label: Text shown in the page.
    """

    kind: str
    T_base_glyph: np.ndarray
    size: float = 0.05
    label: str = ""

    def __post_init__(self) -> None:
        if self.kind not in GLYPH_KINDS:
            raise UsageError(f"unknown glyph kind {self.kind!r}; valid kinds: {', '.join(GLYPH_KINDS)}")
        T = np.array(self.T_base_glyph, dtype=float).reshape(4, 4)
        T.setflags(write=False)
        object.__setattr__(self, "T_base_glyph", T)
        if not (math.isfinite(self.size) and self.size > 0):
            raise UsageError(f"glyph size must be a positive length [m], got {self.size}")


@dataclass(frozen=True, eq=False)
class ViewerSet:
    """One set of configurations to step through, with its measurements if any.

    Attributes:
        name: Name shown in the page (``identification``, ``verification``, a file stem).
        labels: One label per configuration.
        q: Joint values, shape ``(m, len(joint_names))`` [rad or m].
        joint_names: The joints of ``q``'s columns; ``None`` means the robot's independent joints
            in order. Joints of the robot not listed are held at their neutral value (as
            ``pincal calibrate`` does with joints a pose set lacks).
        position: Measured ``p_ref_ee``, shape ``(m, 3)`` [m], or ``None`` (no measurements).
        rotation: Measured ``R_ref_ee``, shape ``(m, 3, 3)``, or ``None`` (position-only).
    """

    name: str
    labels: tuple[str, ...]
    q: np.ndarray
    joint_names: tuple[str, ...] | None = None
    position: np.ndarray | None = None
    rotation: np.ndarray | None = None

    @classmethod
    def of(cls, name: str, poses: PoseSet | np.ndarray) -> ViewerSet:
        """A set from a :class:`PoseSet` (measurements shown) or bare configurations ``(m, nq)``."""
        if isinstance(poses, PoseSet):
            rotation = None if poses.position_only else poses.rotation
            return cls(name, tuple(poses.labels), poses.q, tuple(poses.joint_names), poses.position, rotation)
        q = np.atleast_2d(np.asarray(poses, dtype=float))
        return cls(name, tuple(str(k + 1) for k in range(len(q))), q)


@dataclass(frozen=True, eq=False)
class ViewerScene:
    """Everything the viewer page shows.

    Attributes:
        robot: The robot (meshes from its URDF; its twin's structure).
        nominal: Twin model with the nominal placements (``CalibrationModel.apply(nominal)``).
        calibrated: Twin model with the calibrated placements.
        T_base_ref: Calibrated pose of the measurement frame in the base frame.
        sets: The sets to show (at least one).
        T_base_ref_nominal: Nominal ``T_base_ref`` (default: the calibrated one).
        title: Title line (robot and preset).
        notes: Further lines under the title.
        view: Placement of the base frame in the page [m], 4x4 (e.g. :func:`linkage_view`).
        glyphs: Measurements other than poses.
        sag: Per set, the calibrated joints' sag under gravity in the twin's coordinates
            (``-compliance * gravity torque``; :meth:`calibrated_configurations`), for a
            calibration with joint compliances; empty without.
    """

    robot: Robot
    nominal: pin.Model
    calibrated: pin.Model
    T_base_ref: pin.SE3
    sets: tuple[ViewerSet, ...]
    T_base_ref_nominal: pin.SE3 | None = None
    title: str = ""
    notes: tuple[str, ...] = ()
    view: np.ndarray | None = None
    glyphs: tuple[Glyph, ...] = field(default=())
    sag: Mapping[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        twin = self.robot.twin
        for name, m in (("nominal", self.nominal), ("calibrated", self.calibrated)):
            if m.njoints != twin.njoints or m.nframes != twin.nframes or m.nq != twin.nq:
                raise UsageError(f"the {name} model is not a twin of robot {self.robot.name}")
        sets = tuple(self.sets)
        if not sets:
            raise UsageError("a viewer scene needs at least one set of configurations")
        names = [s.name for s in sets]
        if len(set(names)) != len(names) or not all(names):
            raise UsageError(f"set names must be unique and non-empty, got {names}")
        object.__setattr__(self, "_twin_q", {s.name: self._expand(s) for s in sets})
        object.__setattr__(self, "sets", sets)
        object.__setattr__(self, "glyphs", tuple(self.glyphs))
        if self.T_base_ref_nominal is None:
            object.__setattr__(self, "T_base_ref_nominal", pin.SE3(self.T_base_ref))
        if self.view is not None:
            v = np.array(self.view, dtype=float).reshape(4, 4)
            v.setflags(write=False)
            object.__setattr__(self, "view", v)

    @classmethod
    def from_model(
        cls,
        model: CalibrationModel,
        nominal: np.ndarray,
        values: np.ndarray,
        sets: Mapping[str, PoseSet | np.ndarray] | None = None,
        **options,
    ) -> ViewerScene:
        """The scene of a calibration (a ``CalibrationResult`` or a loaded result JSON).

        Args:
            model: Calibration model.
            nominal: Nominal parameter values [m, rad].
            values: Calibrated parameter values [m, rad].
            sets: Name -> pose set (measurements shown) or configurations ``(m, nq)``; default
                8 random configurations within 10 % of the joint ranges (seeds 0..7).
            **options: ``title``, ``notes``, ``view``, ``glyphs`` (see the class); the title
                defaults to robot and preset, the view to :func:`linkage_view` for the linkage.
        """
        robot = model.robot
        if not sets:
            q = np.array([robot.random_configuration(np.random.default_rng(k), 0.1) for k in range(8)])
            sets = {"configurations": q}
        options.setdefault("title", f"{robot.name} · preset {model.parameters.name}")
        options.setdefault("view", linkage_view() if robot.name == "linkage" else None)
        scene = cls(
            robot=robot,
            nominal=model.apply(np.asarray(nominal, dtype=float)),
            calibrated=model.apply(np.asarray(values, dtype=float)),
            T_base_ref=model.base_pose(np.asarray(values, dtype=float)),
            T_base_ref_nominal=model.base_pose(np.asarray(nominal, dtype=float)),
            sets=tuple(ViewerSet.of(n, p) for n, p in sets.items()),
            **options,
        )
        comp = compliances_of(model, np.asarray(values, dtype=float))
        if not len(comp):
            return scene
        sag = {s.name: _twin_sag(robot, comp, scene.twin_configurations(s.name)) for s in scene.sets}
        note = (
            f"errors after include the joints' sag under gravity ({len(comp)} compliances); the robot is drawn with "
            "the calibrated geometry at the commanded joints"
        )
        return replace(scene, sag=sag, notes=(*scene.notes, note))

    def calibrated_configurations(self, name: str) -> np.ndarray:
        """Where the calibrated model's joints sit for set ``name`` (the twin's, with :attr:`sag`)."""
        q = self.twin_configurations(name)
        return q + self.sag[name] if name in self.sag else q

    def _expand(self, s: ViewerSet) -> np.ndarray:
        robot = self.robot
        names = robot.joint_names if s.joint_names is None else tuple(s.joint_names)
        unknown = [j for j in names if j not in robot.joint_names]
        if unknown:
            raise ConfigurationError(
                f"set {s.name!r}: joints {', '.join(unknown)} are not independent joints of robot "
                f"{robot.name}, which has {', '.join(robot.joint_names)}"
            )
        if s.q.ndim != 2 or s.q.shape[1] != len(names) or len(s.q) == 0 or len(s.labels) != len(s.q):
            raise ConfigurationError(
                f"set {s.name!r}: configurations of shape {s.q.shape} with {len(s.labels)} labels, "
                f"expected (m > 0, {len(names)}) for joints {', '.join(names)}"
            )
        if names == robot.joint_names:
            return np.array([robot.expand(q) for q in s.q])
        # the robot with the joints the set lacks held at neutral; its twin's joints are a subset
        # of the full twin's, so copy its configuration over by joint name
        sub = robot.with_locked(tuple(j for j in robot.joint_names if j not in names))
        order = [names.index(j) for j in sub.joint_names]
        full, part = robot.twin, sub.twin
        out = np.tile(pin.neutral(full), (len(s.q), 1))
        for row, q in zip(out, s.q, strict=True):
            x = sub.expand(q[order])
            for j in range(1, part.njoints):
                src, dst = part.joints[j], full.joints[full.getJointId(part.names[j])]
                row[dst.idx_q : dst.idx_q + dst.nq] = x[src.idx_q : src.idx_q + src.nq]
        return out

    def __repr__(self) -> str:
        sets = ", ".join(f"{s.name} ({len(s.q)})" for s in self.sets)
        return f"ViewerScene({self.robot.name!r}, sets: {sets}{f', {len(self.glyphs)} glyphs' if self.glyphs else ''})"

    def twin_configurations(self, name: str) -> np.ndarray:
        """Configurations of the twin for set ``name``, shape ``(m, twin.nq)`` (dependent joints filled)."""
        return self._twin_q[name]  # type: ignore[attr-defined]

    @property
    def n_poses(self) -> int:
        """Number of configurations over all sets."""
        return sum(len(s.q) for s in self.sets)

    @property
    def T_ghost(self) -> pin.SE3:
        """Pose of the nominal ghost's base in scene coordinates: ``T_base_ref,cal T_base_ref,nom^-1``."""
        nominal = self.T_base_ref if self.T_base_ref_nominal is None else self.T_base_ref_nominal
        return self.T_base_ref * nominal.inverse()


def _twin_sag(robot: Robot, comp: Compliances, q_twin: np.ndarray) -> np.ndarray:
    """``-c tau`` of each compliant joint at each twin configuration, in the twin's coordinates."""
    idx_q = np.array([robot.twin.joints[robot.twin_joint_id(robot.joint_names[j])].idx_q for j in comp.joints])
    out = np.zeros_like(q_twin)
    out[:, idx_q] = -loads(robot, comp, q_twin)
    return out


def exaggerate(M_cal: pin.SE3, M_nom: pin.SE3, k: float) -> pin.SE3:
    """``M_cal * exp6(k * log6(M_cal^-1 M_nom))``: the deviation ``M_cal -> M_nom`` scaled by ``k``.

    ``k = 0`` gives ``M_cal``, ``k = 1`` gives ``M_nom``; the deviation is scaled in the Lie
    algebra, so that rotation and translation grow together along the same screw.
    """
    return M_cal * pin.exp6(k * pin.log6(M_cal.actInv(M_nom)))


def exaggerated_model(scene: ViewerScene, k: float) -> tuple[pin.Model, pin.SE3]:
    """The ghost at exaggeration ``k``: a twin model and the pose of its base in the scene.

    Every joint and frame placement is :func:`exaggerate`-d from the calibrated to the nominal one,
    and so is the base (``T_ghost``, from the identity). ``k = 1`` is the nominal model on
    ``T_ghost``, ``k = 0`` the calibrated model on the identity.
    """
    model = scene.calibrated.copy()
    for j in range(1, model.njoints):
        model.jointPlacements[j] = exaggerate(scene.calibrated.jointPlacements[j], scene.nominal.jointPlacements[j], k)
    for f in range(model.nframes):
        model.frames[f].placement = exaggerate(
            scene.calibrated.frames[f].placement, scene.nominal.frames[f].placement, k
        )
    return model, exaggerate(pin.SE3.Identity(), scene.T_ghost, k)


def frame_poses(model: pin.Model, base: pin.SE3, q_twin: np.ndarray, frames: Sequence[int]) -> np.ndarray:
    """Poses ``base * T_0_f(q)`` of ``frames`` in scene coordinates, shape ``(len(frames), 4, 4)``."""
    data = model.createData()
    pin.framesForwardKinematics(model, data, q_twin)
    return np.array([(base * data.oMf[f]).homogeneous for f in frames])


def linkage_view() -> np.ndarray:
    """Scene placement of the linkage: x0 ("fully extended downward") along -Z, base 1.5 m up."""
    c, s = math.cos(math.pi / 2), math.sin(math.pi / 2)
    T = np.eye(4)
    T[:3, :3] = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    T[2, 3] = 1.5
    return T
