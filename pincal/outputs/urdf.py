"""Calibrated URDF export: the identified model written into a copy of the source robot description.

The source URDF (or ``.urdf.xacro``, expanded) is edited in place, so everything pincal does not
calibrate stays as it was: names, limits, mimic tags, transmissions, Gazebo and ros2_control
tags, comments and mesh references (``package://...`` or relative, verbatim). What changes:

* **Joint placements.** Pinocchio's twin places joint ``j`` at ``T_parent_j = F_1 ... F_k O_j``:
  the origins of the fixed joints between ``j``'s parent joint and ``j`` (merged by Pinocchio)
  times ``j``'s own origin ``O_j``. A calibrated placement ``T'_parent_j = T_parent_j D`` is
  written exactly as ``O_j <- O_j D``, or, when ``O_j`` is the identity and ``j`` hangs from a
  fixed joint (the linkage: every DH/Hayati row is a fixed joint ``row*``), as ``F_k <- F_k D``
  so that the named DH frames move with their rows.
* **The measured frame.** Kinematic parameters of the measured frame (the linkage's Hayati row
  4 -> ee) go into the fixed joint whose child it is. The registered *tool* (``tool.*``: the
  pose of what the tracker measures, e.g. a marker body, in the measured frame) never moves a
  frame of the robot: it becomes a new fixed joint :data:`TOOL_JOINT` from the measured frame
  to a new link :data:`TOOL_LINK`, the frame whose measurements pincal predicts.
* **The base.** The registered or identified base ``T_base_ref`` (the measurement frame in the
  robot's root link) becomes a new fixed joint :data:`REFERENCE_JOINT` from the root link to a
  new leaf link :data:`REFERENCE_LINK`; the robot's root stays its root.

So ``T_ref_meas = T_root_ref^-1 T_root_tool(q)`` of the exported file is pincal's prediction
``CalibrationModel.predict``; :func:`calibrated_urdf` checks it (Pinocchio on the written text,
1e-9 m / 1e-9 rad) before it returns. :func:`pincal.outputs.delta.delta_yaml` gives the same changes as
a small YAML file to apply on top of one's own xacro (``docs/ros.md``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
from lxml import etree

from pincal.calibration.results import CalibrationResult
from pincal.exceptions import RobotFileError
from pincal.io.transaction import write_file
from pincal.model.description import description_text, is_xacro
from pincal.model.parameters import Kind, Target, TargetKind

log = logging.getLogger(__name__)

#: The link of the calibrated measured frame (registered tool), and the fixed joint that holds it.
TOOL_LINK, TOOL_JOINT = "pincal_tool", "pincal_tool_joint"
#: The link of the measurement reference frame ``ref`` (T_base_ref), and its fixed joint.
REFERENCE_LINK, REFERENCE_JOINT = "pincal_reference", "pincal_reference_joint"
#: Largest FK difference between the written file and the calibrated model [m, rad].
EXACT = 1e-9


@dataclass(frozen=True, eq=False)
class OriginChange:
    """One joint origin the export changed or added.

    Attributes:
        joint: URDF joint name.
        parent: Parent link.
        child: Child link.
        role: ``joint`` (a calibrated placement), ``frame`` (the measured frame's fixed joint),
            ``tool`` (added: measured frame -> tool) or ``reference`` (added: root -> ``ref``).
        before: Origin in the source, 4x4 (identity for an added joint).
        after: Calibrated origin, 4x4 [m].
    """

    joint: str
    parent: str
    child: str
    role: str
    before: np.ndarray
    after: np.ndarray

    @property
    def added(self) -> bool:
        """Whether the export adds this joint (tool, reference)."""
        return self.role in ("tool", "reference")


@dataclass(frozen=True, eq=False)
class CalibratedUrdf:
    """The calibrated URDF and what it changed.

    Attributes:
        text: The URDF text.
        source: The source robot description.
        root: Root link (the robot's base; Pinocchio's world).
        measured_frame: Link whose pose in ``reference_frame`` pincal predicts.
        reference_frame: Link of the measurement frame ``ref`` (the root when the parameter set
            has no base).
        changes: Every origin changed or added, in file order.
    """

    text: str
    source: Path
    root: str
    measured_frame: str
    reference_frame: str
    changes: tuple[OriginChange, ...]


def xyz_rpy(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Translation and URDF rpy of a homogeneous matrix [m, rad]."""
    return np.asarray(M[:3, 3], dtype=float), np.asarray(pin.rpy.matrixToRpy(np.asarray(M[:3, :3])), dtype=float)


def numbers_text(v: np.ndarray) -> str:
    """Numbers at full precision, space-separated (an URDF attribute)."""
    return " ".join(repr(float(x)) for x in v)


class _Urdf:
    """The source XML, its joints and links by name, and the edits."""

    def __init__(self, path: Path, text: str):
        self.path = path
        parser = etree.XMLParser(remove_blank_text=False, encoding="utf-8")
        try:
            self.root = etree.fromstring(text.encode("utf-8"), parser)
        except etree.XMLSyntaxError as exc:
            raise RobotFileError(str(path), f"malformed XML ({exc})") from None
        self.joints = {j.get("name", ""): j for j in self.root.findall("joint")}  # not <transmission><joint>
        self.links = {k.get("name", "") for k in self.root.findall("link")}
        self.by_child = {self.child(j): j for j in self.joints.values()}
        roots = sorted(self.links - set(self.by_child))
        if len(roots) != 1:
            raise RobotFileError(str(path), f"a URDF has one root link, this one has {roots or 'none'}")
        self.base = roots[0]
        self.changes: list[OriginChange] = []

    @staticmethod
    def child(joint: etree._Element) -> str:
        el = joint.find("child")
        return "" if el is None else el.get("link", "")

    @staticmethod
    def parent(joint: etree._Element) -> str:
        el = joint.find("parent")
        return "" if el is None else el.get("link", "")

    @staticmethod
    def origin(joint: etree._Element) -> np.ndarray:
        el = joint.find("origin")
        if el is None:
            return np.eye(4)
        xyz = [float(x) for x in el.get("xyz", "0 0 0").split()]
        rpy = [float(x) for x in el.get("rpy", "0 0 0").split()]
        return pin.SE3(pin.rpy.rpyToMatrix(*rpy), np.array(xyz)).homogeneous

    def link_of(self, frame: str) -> str:
        """The link of a Pinocchio frame: a link itself, or the child link of a joint frame."""
        if frame in self.links:
            return frame
        if frame in self.joints:
            return self.child(self.joints[frame])
        raise RobotFileError(str(self.path), f"frame {frame!r} is neither a link nor a joint of the URDF")

    def set_origin(self, joint: etree._Element, M: np.ndarray, role: str) -> None:
        name = joint.get("name", "")
        if any(c.joint == name for c in self.changes):
            raise RobotFileError(str(self.path), f"joint {name!r} would take two calibrated placements")
        before = self.origin(joint)
        xyz, rpy = xyz_rpy(M)
        el = joint.find("origin")
        if el is None:
            el = etree.Element("origin")
            joint.insert(0, el)
        el.set("xyz", numbers_text(xyz))
        el.set("rpy", numbers_text(rpy))
        self.changes.append(OriginChange(name, self.parent(joint), self.child(joint), role, before, np.array(M)))

    def append(self, el: etree._Element) -> None:
        """Append ``el`` to ``<robot>``, indented like a top-level element."""
        if len(self.root):
            self.root[-1].tail = "\n  "
        else:
            self.root.text = "\n  "
        self.root.append(el)
        if isinstance(el.tag, str):  # an element, not a comment
            etree.indent(el, space="  ", level=1)
        el.tail = "\n"

    def unique(self, name: str) -> str:
        k, out = 1, name
        while out in self.links or out in self.joints:
            k += 1
            out = f"{name}_{k}"
        return out

    def add_frame(self, parent: str, link: str, joint: str, M: np.ndarray, role: str, note: str) -> str:
        """Add ``parent -> link`` as a fixed joint with origin ``M`` (``role`` tool or reference); returns the link."""
        link, joint = self.unique(link), self.unique(joint)
        el = etree.Element("joint", name=joint, type="fixed")
        etree.SubElement(el, "parent", link=parent)
        etree.SubElement(el, "child", link=link)
        xyz, rpy = xyz_rpy(M)
        etree.SubElement(el, "origin", xyz=numbers_text(xyz), rpy=numbers_text(rpy))
        for item in (etree.Comment(f" pincal: {note} "), el, etree.Element("link", name=link)):
            self.append(item)
        self.links.add(link)
        self.joints[joint] = el
        self.changes.append(OriginChange(joint, parent, link, role, np.eye(4), np.array(M)))
        return link


def _delta(T_urdf: pin.SE3, M_new: pin.SE3) -> np.ndarray | None:
    D = (T_urdf.inverse() * M_new).homogeneous
    return None if np.allclose(D, np.eye(4), rtol=0.0, atol=1e-15) else D


def _write_joint(urdf: _Urdf, name: str, D: np.ndarray) -> None:
    joint = urdf.joints.get(name)
    if joint is None:
        raise RobotFileError(str(urdf.path), f"joint {name!r} of the model is not in the URDF")
    holder = urdf.by_child.get(urdf.parent(joint))
    if np.allclose(urdf.origin(joint), np.eye(4), atol=1e-15) and holder is not None and holder.get("type") == "fixed":
        urdf.set_origin(holder, urdf.origin(holder) @ D, "joint")
    else:
        urdf.set_origin(joint, urdf.origin(joint) @ D, "joint")


def _write_frame(urdf: _Urdf, result: CalibrationResult, target: Target, D: np.ndarray | None) -> str:
    """The measured frame's calibrated placement; returns the link pincal's prediction is of."""
    link = urdf.link_of(target.name)
    if D is None:
        return link
    kinds = {p.kind for p in result.parameters if p.target == target}
    holder = urdf.by_child.get(link)
    if kinds != {Kind.TOOL} and holder is not None and holder.get("type") == "fixed":
        urdf.set_origin(holder, urdf.origin(holder) @ D, "frame")
        return link
    note = f"the calibrated measured frame: the registered tool in {link} (pincal's predictions are of this link)"
    return urdf.add_frame(link, TOOL_LINK, TOOL_JOINT, D, "tool", note)


def calibrated_urdf(result: CalibrationResult) -> CalibratedUrdf:
    """The calibrated URDF of ``result`` (see the module docstring), checked against the model.

    Raises:
        RobotFileError: The source cannot be read, or a calibrated placement has no place in it.
    """
    robot = result.model.robot
    # the text the robot was built from (a xacro file's expansion, a result's stored URDF): no file
    # is read again and no xacro is run
    if not robot.urdf and is_xacro(robot.urdf_path):
        raise RobotFileError(str(robot.urdf_path), "the robot holds no expanded URDF: load it with load_robot")
    urdf = _Urdf(robot.urdf_path, robot.urdf or description_text(robot.urdf_path))
    twin = robot.twin
    measured = urdf.link_of(robot.frame)
    reference = urdf.base
    for target, M_new in result.model.placements(result.values).items():
        if target.kind == TargetKind.JOINT:
            D = _delta(twin.jointPlacements[robot.twin_joint_id(target.name)], M_new)
            if D is not None:
                _write_joint(urdf, target.name, D)
        elif target.kind == TargetKind.FRAME:
            D = _delta(twin.frames[robot.frame_id(target.name)].placement, M_new)
            measured = _write_frame(urdf, result, target, D)
        else:
            note = (
                f"the measurement reference frame 'ref' (tracker, mocap) in the root link {urdf.base}: "
                "T_base_ref, registered or identified"
            )
            reference = urdf.add_frame(urdf.base, REFERENCE_LINK, REFERENCE_JOINT, M_new.homogeneous, "reference", note)
    text = etree.tostring(urdf.root, xml_declaration=True, encoding="utf-8").decode() + "\n"
    out = CalibratedUrdf(text, robot.urdf_path, urdf.base, measured, reference, tuple(urdf.changes))
    check_exported(out, result)
    return out


def exported_configuration(model: pin.Model, joint_names: tuple[str, ...], q: np.ndarray) -> np.ndarray:
    """A configuration of ``model`` (built from an exported URDF): ``q`` by joint name, others neutral."""
    out = np.array(pin.neutral(model))
    for name, value in zip(joint_names, np.atleast_1d(q), strict=True):
        out[model.joints[model.getJointId(name)].idx_q] = value
    return out


def check_exported(exported: CalibratedUrdf, result: CalibrationResult, n: int = 6) -> None:
    """Raise unless Pinocchio on ``exported.text`` predicts what the calibrated model predicts.

    The neutral configuration and ``n - 1`` seeded ones in the joint limits; ``T_ref_meas`` to
    :data:`EXACT` in metres and radians. Joint compliances are not geometry: the comparison is
    with the calibrated geometry alone (gains at zero), which is what a URDF can carry.
    """
    robot = result.model.robot
    model = pin.buildModelFromXML(exported.text, mimic=bool(robot.couplings))
    data = model.createData()
    rng = np.random.default_rng(0)
    qs = np.vstack([robot.neutral(), robot.random_configuration(rng, 0.05, size=n - 1)])
    geometry = np.array(result.values, dtype=float)
    geometry[[i for i, p in enumerate(result.parameters) if p.kind.value == "compliance"]] = 0.0
    R_pred, p_pred = result.model.predict(geometry, qs)
    f_meas, f_ref = model.getFrameId(exported.measured_frame), model.getFrameId(exported.reference_frame)
    worst = 0.0
    for k, q in enumerate(qs):
        pin.framesForwardKinematics(model, data, exported_configuration(model, robot.joint_names, q))
        T = data.oMf[f_ref].actInv(data.oMf[f_meas])
        rot = float(np.linalg.norm(pin.log3(R_pred[k].T @ T.rotation)))
        worst = max(worst, float(np.linalg.norm(T.translation - p_pred[k])), rot)
    if not worst <= EXACT:
        raise RobotFileError(
            str(exported.source),
            f"the calibrated URDF would differ from the calibrated model by {worst:.3g} (m or rad); "
            "not written (please report this)",
        )


def calibrated_urdf_text(result: CalibrationResult, output: Path | None = None) -> str:
    """Text of :func:`calibrated_urdf`; notes when relative mesh references will not resolve from ``output``."""
    exported = calibrated_urdf(result)
    if output is not None:
        note_meshes(exported, Path(output))
    note_compliances(result)
    return exported.text


def note_compliances(result: CalibrationResult, what: str = "the URDF") -> None:
    """Warn that ``what`` holds the geometry only when ``result`` identified joint compliances.

    The geometry was fitted together with the compliances: without them it is not the calibrated
    model, and can predict worse than the nominal one (TIAGo: docs/benchmarks.md).
    """
    compliances = [
        f"{p.owner} {result.values[i] * 1e3:.3g} {'mm/N' if p.motion.is_translation else 'mrad/Nm'}"
        for i, p in enumerate(result.parameters)
        if p.kind.value == "compliance" and result.values[i] != 0.0
    ]
    if compliances:
        log.warning(
            "%s carries the calibrated geometry only: %d joint compliance(s) (%s) are in the result JSON, and the "
            "geometry was fitted with them; without them it is not the calibrated model (it can be worse than "
            "the nominal one). pincal compensate RESULT.json corrects commands for them; for a URDF alone "
            "calibrate with --preset placements --regularize workspace (--preset auto leaves compliance out "
            "when --urdf or --delta is asked)",
            what,
            len(compliances),
            ", ".join(compliances),
        )


def note_meshes(exported: CalibratedUrdf, output: Path) -> None:
    """Log a note when relative mesh references of the source will not resolve from ``output``."""
    if str(output) == "-":
        return
    src_dir = exported.source.resolve().parent
    if output.resolve().parent == src_dir:
        return
    refs = {m.get("filename", "") for m in etree.fromstring(exported.text.encode()).iter("mesh")}
    relative = sorted(r for r in refs if r and "://" not in r and not r.startswith("/"))
    if relative:
        log.info(
            "%s: %d mesh reference(s) are kept relative to %s as in the source (e.g. %s); "
            "put the file beside the source or copy the meshes to see them",
            output,
            len(relative),
            src_dir,
            relative[0],
        )


def export_urdf(result: CalibrationResult, output: str | Path) -> Path:
    """Write the calibrated URDF atomically (never over the input URDF).

    Raises:
        UsageError: ``output`` is the input URDF.
    """
    output = Path(output)
    text = calibrated_urdf_text(result, output)
    write_file(output, text, inputs=(result.model.robot.urdf_path,))
    return output
