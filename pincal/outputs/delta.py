"""The calibration as a YAML delta on the source robot description, for a ROS xacro (``docs/ros.md``).

Per joint the corrected origin, then the registered tool and base, in SI units (m, rad; rpy as
URDF's fixed-axis roll-pitch-yaw), as numbers and as ``xyz``/``rpy`` strings for
``<origin xyz="${...}" rpy="${...}"/>`` in a xacro that loads the file with ``xacro.load_yaml``.
"""

from __future__ import annotations

import json

from pincal.outputs.urdf import CalibratedUrdf, OriginChange, numbers_text, xyz_rpy


def delta_yaml(exported: CalibratedUrdf, robot: str = "", version: str = "") -> str:
    """The calibration as a delta on the source: per joint the corrected origin, the tool and the base.

    YAML (every number in m and rad; rpy as URDF's fixed-axis roll-pitch-yaw). ``xyz``/``rpy``
    are also strings ready for ``<origin xyz="${...}" rpy="${...}"/>`` in a xacro that loads
    the file with ``xacro.load_yaml`` (``docs/ros.md``).
    """
    lines = [
        "# pincal calibration delta (docs/ros.md): corrected joint origins of the source robot",
        "# description, the registered tool and base. SI units: m, rad (URDF rpy).",
        f"pincal_version: {json.dumps(version)}",
        f"robot: {json.dumps(robot)}",
        f"source: {json.dumps(str(exported.source))}",
        f"root: {json.dumps(exported.root)}",
        f"measured_frame: {json.dumps(exported.measured_frame)}",
        f"reference_frame: {json.dumps(exported.reference_frame)}",
        "joints:" + ("" if any(c.role in ("joint", "frame") for c in exported.changes) else " {}"),
    ]
    for c in exported.changes:
        if not c.added:
            lines += [f"  {json.dumps(c.joint)}:", *_origin_yaml(c, "    ", nominal=True)]
    for role in ("tool", "reference"):
        found = [c for c in exported.changes if c.role == role]
        lines.append(f"{role}:" + ("" if found else " null"))
        for c in found:
            lines += [f"  joint: {json.dumps(c.joint)}", *_origin_yaml(c, "  ", nominal=False)]
    return "\n".join(lines) + "\n"


def _origin_yaml(c: OriginChange, pad: str, nominal: bool) -> list[str]:
    xyz, rpy = xyz_rpy(c.after)
    out = [f"{pad}parent: {json.dumps(c.parent)}", f"{pad}child: {json.dumps(c.child)}"]
    out += [f'{pad}xyz: "{numbers_text(xyz)}"', f'{pad}rpy: "{numbers_text(rpy)}"']
    for name, v in zip(("x", "y", "z", "roll", "pitch", "yaw"), (*xyz, *rpy), strict=True):
        out.append(f"{pad}{name}: {float(v)!r}")
    if nominal:
        xyz0, rpy0 = xyz_rpy(c.before)
        out += [f'{pad}nominal_xyz: "{numbers_text(xyz0)}"', f'{pad}nominal_rpy: "{numbers_text(rpy0)}"']
    return out
