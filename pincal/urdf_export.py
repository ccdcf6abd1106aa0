"""Calibrated URDF export: identified placements written into a copy of the input URDF.

Pinocchio's twin places joint ``j`` at ``T_parent_j = F_1 ... F_k O_j``: the origins of the
fixed joints between ``j``'s parent joint and ``j`` (merged by Pinocchio) times ``j``'s own
origin ``O_j``. A calibrated placement ``T'_parent_j = T_parent_j D`` is written exactly as
``O_j <- O_j D``, or, when ``O_j`` is the identity and ``j`` hangs from a fixed joint (the
linkage: every DH/Hayati row is a fixed joint ``row*``), as ``F_k <- F_k D`` so that the named
DH frames move with their rows. The measured frame's placement goes into the fixed joint whose
child it is. The mimic joint, meshes (paths rewritten relative to the output), limits and names
are kept; the measurement reference frame stays out of the robot's URDF (it is in the result).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import yourdfpy
from lxml import etree

from pincal.exceptions import RobotFileError
from pincal.io_utils import write_text
from pincal.parameters import TargetKind
from pincal.results import CalibrationResult


def _load(path: Path) -> yourdfpy.URDF:
    try:
        return yourdfpy.URDF.load(
            str(path),
            build_scene_graph=False,
            load_meshes=False,
            build_collision_scene_graph=False,
            load_collision_meshes=False,
        )
    except Exception as exc:  # yourdfpy raises assorted errors on bad files
        raise RobotFileError(str(path), f"yourdfpy could not read it ({exc})") from exc


def _origin(joint) -> np.ndarray:
    return np.eye(4) if joint.origin is None else np.array(joint.origin, dtype=float)


def calibrated_urdf_text(result: CalibrationResult, output: Path) -> str:
    """URDF text of the calibrated robot, with mesh paths valid from ``output``'s folder."""
    robot = result.model.robot
    src = robot.urdf_path
    urdf = _load(src)
    joints = {j.name: j for j in urdf.robot.joints}
    by_child = {j.child: j for j in urdf.robot.joints}
    nominal = result.model.placements(result.nominal)
    calibrated = result.model.placements(result.values)
    for target, M_new in calibrated.items():
        if target.kind == TargetKind.BASE:
            continue
        M_nom = nominal[target]
        D = (M_nom.inverse() * M_new).homogeneous
        if np.allclose(D, np.eye(4), atol=1e-15):
            continue
        if target.kind == TargetKind.JOINT:
            joint = joints[target.name]
            parent_fixed = by_child.get(joint.parent)
            if (
                np.allclose(_origin(joint), np.eye(4), atol=1e-15)
                and parent_fixed is not None
                and parent_fixed.type == "fixed"
            ):
                parent_fixed.origin = _origin(parent_fixed) @ D
            else:
                joint.origin = _origin(joint) @ D
        else:
            frame = target.name
            holder = by_child.get(frame)
            if holder is None or holder.type != "fixed":
                raise RobotFileError(
                    str(src),
                    f"the measured frame {frame!r} is not the child of a fixed "
                    "joint: its calibrated placement cannot be written into the URDF",
                )
            holder.origin = _origin(holder) @ D
    out_dir = output.resolve().parent
    for link in urdf.robot.links:
        for item in list(link.visuals) + list(link.collisions):
            mesh = item.geometry.mesh if item.geometry is not None else None
            if mesh is None or mesh.filename.startswith(("package://", "file://")):
                continue
            target = (src.parent / mesh.filename).resolve()
            mesh.filename = os.path.relpath(target, out_dir)
    xml = urdf.write_xml()
    # yourdfpy 0.0.x reads <mimic> but its joint writer drops it: put it back.
    for element in xml.getroot().iter("joint"):
        joint = joints.get(element.get("name", ""))
        if joint is not None and joint.mimic is not None and element.find("mimic") is None:
            urdf._write_mimic(element, joint.mimic)
    return etree.tostring(xml, pretty_print=True, xml_declaration=True, encoding="utf-8").decode()


def export_urdf(result: CalibrationResult, output: str | Path) -> Path:
    """Write the calibrated URDF atomically (never over the input URDF).

    Raises:
        UsageError: ``output`` is the input URDF.
    """
    output = Path(output)
    text = calibrated_urdf_text(result, output)
    write_text(output, text, inputs=(result.model.robot.urdf_path,))
    return output
