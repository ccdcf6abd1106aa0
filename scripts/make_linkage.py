"""Generate ``robot/linkage.urdf`` and its light meshes from Table 1 and Table 4 of the paper.

The constraining linkage (rigid branch) of Notash, Horne and Lee (2008) is written as a URDF
whose revolute joints have identity origins and whose fixed joints ``row*`` carry the constant
part of each row of Table 1 (eq. (1) for DH rows, eq. (2) for Hayati rows)::

    A_{i-1,i} = Rot(z, theta_i) * S_i,   S_i = Trans(z, d_i) Trans(x, a_i) Rot(x, alpha_i)  (1)
                                         S_i = Trans(x, a_i) Rot(x, alpha_i) Rot(y, beta_i)  (2)

so that every DH frame of the paper (1, 2, 3', 3, 4 and ``ee``) is a link of the URDF, and the
parallelogram's dependent joint ``j3`` is a ``<mimic joint="j2" multiplier="-1"/>``.

Usage::

    python scripts/make_linkage.py            # (re)write robot/linkage.urdf and robot/meshes/
    python scripts/make_linkage.py --check    # exit 1 if the committed files are out of date
"""

from __future__ import annotations

import argparse
import io
import math
import sys
from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1]

MM = 1e-3
DEG = math.pi / 180.0

# Nominal values: Table 1 structure with Table 4 "Nominal" values [m, rad].
NOMINAL = {
    "d1": 104.85 * MM,
    "a1": 0.0,
    "alpha1": 90.0 * DEG,
    "a2": 607.9 * MM,
    "alpha2": 0.0,
    "beta2": 0.0,
    "d3": -104.85 * MM,
    "a3": 0.0,
    "alpha3": -90.0 * DEG,
    "d3p": 0.0,
    "a4": 482.75 * MM,
    "alpha4": 0.0,
    "beta4": 0.0,
    "a5": 118.6 * MM,
    "alpha5": 0.0,
    "beta5": 0.0,
}

# Platform tool markers in the ee frame (paper section 4) [m].
MARKERS = {
    "marker_a": (0.0, -24.5 * MM, 0.0),
    "marker_b": (-34.231 * MM, -24.5 * MM, -84.272 * MM),
    "marker_c": (-118.570 * MM, -24.5 * MM, 118.569 * MM),
}

# Joint limits fitting the prototype's workspace [rad] (Table 2 uses up to 30 deg on j1, j2,
# j4 and -90 deg on j5).
LIMITS = {
    "j1": (-1.05, 1.05),
    "j2": (-0.80, 0.80),
    "j3": (-0.80, 0.80),
    "j4": (-1.05, 1.05),
    "j5": (-1.75, 1.75),
}


def _rot(axis: str, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    T = np.eye(4)
    if axis == "x":
        T[1:3, 1:3] = [[c, -s], [s, c]]
    elif axis == "y":
        T[0, 0], T[0, 2], T[2, 0], T[2, 2] = c, s, -s, c
    else:
        T[0:2, 0:2] = [[c, -s], [s, c]]
    return T


def _trans(axis: str, dist: float) -> np.ndarray:
    T = np.eye(4)
    T["xyz".index(axis), 3] = dist
    return T


def row_transforms(p: dict[str, float]) -> dict[str, np.ndarray]:
    """Constant part S_i of each row of Table 1 (joint angle excluded)."""
    return {
        "row1": _trans("z", p["d1"]) @ _trans("x", p["a1"]) @ _rot("x", p["alpha1"]),
        "row2": _trans("x", p["a2"]) @ _rot("x", p["alpha2"]) @ _rot("y", p["beta2"]),
        "row3": _trans("z", p["d3"]) @ _trans("x", p["a3"]) @ _rot("x", p["alpha3"]),
        "row3p": _trans("z", p["d3p"]),
        "row4": _trans("x", p["a4"]) @ _rot("x", p["alpha4"]) @ _rot("y", p["beta4"]),
        "row5": _trans("x", p["a5"]) @ _rot("x", p["alpha5"]) @ _rot("y", p["beta5"]),
    }


def _rpy(R: np.ndarray) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw with R = Rz(yaw) Ry(pitch) Rx(roll)."""
    pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    roll = math.atan2(R[2, 1], R[2, 2])
    yaw = math.atan2(R[1, 0], R[0, 0])
    return roll, pitch, yaw


def _num(x: float) -> str:
    x = 0.0 if abs(x) < 1e-15 else x
    return repr(float(x))


def _origin(T: np.ndarray) -> str:
    xyz = " ".join(_num(v) for v in T[:3, 3])
    rpy = " ".join(_num(v) for v in _rpy(T[:3, :3]))
    return f'<origin xyz="{xyz}" rpy="{rpy}"/>'


# Visual meshes: (link, mesh file, origin of the mesh in the link frame, RGBA).
VISUALS = [
    ("base_link", "base.stl", np.eye(4), "0.35 0.35 0.38 1"),
    ("link1", "yoke.stl", np.eye(4), "0.80 0.45 0.10 1"),
    ("link2", "crank.stl", np.eye(4), "0.20 0.45 0.80 1"),
    ("link3", "coupler.stl", np.eye(4), "0.25 0.65 0.35 1"),
    ("link4", "intermediate.stl", np.eye(4), "0.75 0.25 0.25 1"),
    ("link5", "platform_arm.stl", np.eye(4), "0.60 0.60 0.20 1"),
    ("ee", "platform.stl", np.eye(4), "0.85 0.85 0.85 1"),
]


def _box(extents: tuple[float, float, float], center: tuple[float, float, float]) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=extents, transform=trimesh.transformations.translation_matrix(center))


def _cyl(radius: float, length: float, axis: str, center: tuple[float, float, float]) -> trimesh.Trimesh:
    T = trimesh.transformations.translation_matrix(center)
    if axis == "x":
        T = T @ trimesh.transformations.rotation_matrix(math.pi / 2, [0, 1, 0])
    elif axis == "y":
        T = T @ trimesh.transformations.rotation_matrix(math.pi / 2, [1, 0, 0])
    return trimesh.creation.cylinder(radius=radius, height=length, sections=16, transform=T)


def make_meshes(p: dict[str, float]) -> dict[str, trimesh.Trimesh]:
    """Light visual meshes [m], each in its link's frame."""
    a2, d3, a4, a5 = p["a2"], p["d3"], p["a4"], p["a5"]
    d1 = p["d1"]
    # Link frames: link1 = after j1 (z along joint 1); link2 = after j2, bar along +x, out-of-plane
    # axis z (= -y0); link3 = after j3, offset d3 along its z; link4 after j4 (z = z0);
    # link5 after j5; ee = platform frame.
    meshes = {
        "base.stl": trimesh.util.concatenate(
            [_box((0.16, 0.16, 0.04), (0.0, 0.0, -0.06)), _cyl(0.03, 0.08, "z", (0.0, 0.0, 0.0))]
        ),
        "yoke.stl": trimesh.util.concatenate(
            [_cyl(0.025, d1, "z", (0.0, 0.0, d1 / 2)), _box((0.06, 0.06, 0.02), (0.0, 0.0, d1))]
        ),
        "crank.stl": trimesh.util.concatenate(
            [
                _box((a2, 0.03, 0.02), (a2 / 2, 0.0, 0.0)),
                _box((a2, 0.02, 0.015), (a2 / 2, 0.08, 0.0)),
                _cyl(0.02, 0.04, "z", (0.0, 0.0, 0.0)),
                _cyl(0.02, 0.04, "z", (a2, 0.0, 0.0)),
            ]
        ),
        "coupler.stl": trimesh.util.concatenate(
            [_cyl(0.018, abs(d3), "z", (0.0, 0.0, d3 / 2)), _box((0.03, 0.11, 0.02), (0.0, 0.04, 0.0))]
        ),
        "intermediate.stl": trimesh.util.concatenate(
            [_box((a4, 0.03, 0.03), (a4 / 2, 0.0, 0.0)), _cyl(0.02, 0.05, "z", (a4, 0.0, 0.0))]
        ),
        "platform_arm.stl": _box((a5, 0.025, 0.02), (a5 / 2, 0.0, 0.0)),
        "platform.stl": trimesh.util.concatenate(
            [
                _box((0.26, 0.012, 0.26), (-0.06, -0.012, 0.0)),
                _cyl(0.006, 0.02, "y", (0.0, -0.0245, 0.0)),
            ]
        ),
    }
    return meshes


def make_urdf(p: dict[str, float]) -> str:
    """The URDF text of the linkage for parameter values ``p``."""
    rows = row_transforms(p)
    lines = [
        '<?xml version="1.0"?>',
        "<!-- Generated by scripts/make_linkage.py from Table 1 / Table 4 of Notash, Horne and",
        "     Lee (2008); do not edit by hand. Units: m, rad. base_link is frame 0 (x0 y0 z0). -->",
        '<robot name="linkage">',
    ]
    visuals = {link: (mesh, T, rgba) for link, mesh, T, rgba in VISUALS}
    links = [
        "base_link",
        "link1",
        "frame1",
        "link2",
        "frame2",
        "link3",
        "frame3p",
        "frame3",
        "link4",
        "frame4",
        "link5",
        "ee",
        *MARKERS,
    ]
    for link in links:
        if link in visuals:
            mesh, T, rgba = visuals[link]
            lines += [
                f'  <link name="{link}">',
                "    <visual>",
                f"      {_origin(T)}",
                f'      <geometry><mesh filename="meshes/{mesh}"/></geometry>',
                f'      <material name="{link}_color"><color rgba="{rgba}"/></material>',
                "    </visual>",
                "  </link>",
            ]
        else:
            lines.append(f'  <link name="{link}"/>')

    def revolute(name: str, parent: str, child: str, mimic: str | None = None) -> None:
        lo, hi = LIMITS[name]
        lines.append(f'  <joint name="{name}" type="revolute">')
        lines.append(f'    <parent link="{parent}"/>')
        lines.append(f'    <child link="{child}"/>')
        lines.append('    <origin xyz="0 0 0" rpy="0 0 0"/>')
        lines.append('    <axis xyz="0 0 1"/>')
        lines.append(f'    <limit lower="{lo}" upper="{hi}" effort="50" velocity="1.0"/>')
        if mimic:
            lines.append(f'    <mimic joint="{mimic}" multiplier="-1" offset="0"/>')
        lines.append("  </joint>")

    def fixed(name: str, parent: str, child: str, T: np.ndarray) -> None:
        lines.append(f'  <joint name="{name}" type="fixed">')
        lines.append(f'    <parent link="{parent}"/>')
        lines.append(f'    <child link="{child}"/>')
        lines.append(f"    {_origin(T)}")
        lines.append("  </joint>")

    revolute("j1", "base_link", "link1")
    fixed("row1", "link1", "frame1", rows["row1"])
    revolute("j2", "frame1", "link2")
    fixed("row2", "link2", "frame2", rows["row2"])
    # The parallelogram keeps the coupler parallel to the base link: theta3 = -theta2.
    revolute("j3", "frame2", "link3", mimic="j2")
    fixed("row3", "link3", "frame3p", rows["row3"])
    fixed("row3p", "frame3p", "frame3", rows["row3p"])
    revolute("j4", "frame3", "link4")
    fixed("row4", "link4", "frame4", rows["row4"])
    revolute("j5", "frame4", "link5")
    fixed("row5", "link5", "ee", rows["row5"])
    for name, xyz in MARKERS.items():
        T = np.eye(4)
        T[:3, 3] = xyz
        fixed(f"{name}_joint", "ee", name, T)
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def _stl_bytes(mesh: trimesh.Trimesh) -> bytes:
    buf = io.BytesIO()
    mesh.export(buf, file_type="stl")
    return buf.getvalue()


def main() -> int:
    """Write or check the linkage URDF and meshes."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--check", action="store_true", help="only check the files are current")
    parser.add_argument("--out", type=Path, default=ROOT / "robot", help="robot folder")
    parser.add_argument("--seed", type=int, default=0, help="unused; kept for script uniformity")
    args = parser.parse_args()

    files = {args.out / "linkage.urdf": make_urdf(NOMINAL).encode()}
    for name, mesh in make_meshes(NOMINAL).items():
        files[args.out / "meshes" / name] = _stl_bytes(mesh)
    stale = [path for path, data in files.items() if not path.exists() or path.read_bytes() != data]
    if args.check:
        for path in stale:
            print(f"out of date: {path}")
        return 1 if stale else 0
    for path, data in files.items():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    print(f"wrote {len(files)} files under {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
