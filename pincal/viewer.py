"""Meshcat viewer: the calibrated robot beside a translucent nominal ghost, measured frames, errors.

The scene (under ``/pincal``):

* ``calibrated/<link>`` -- the link meshes of the URDF placed by the calibrated model;
* ``nominal/<link>`` -- the same meshes, translucent, placed by the nominal model;
* ``measured/<pose>`` -- a triad at each measured tool frame ``T_base_ref T_ref_ee,meas``;
* ``errors/calibrated``, ``errors/nominal`` -- segments from each predicted tool position to
  the measured one (lengths true to scale);
* an animation stepping through the poses, one per second.

With ``html`` the page is written offline (meshcat's ``static_html``, which asks its server for
the scene; the server is a subprocess on loopback and is terminated afterwards). Without it,
the viewer serves on loopback and prints its URL.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from pincal.exceptions import RobotFileError
from pincal.io_utils import write_text
from pincal.robot import resolve_mesh

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Visual:
    """One visual of a link: geometry file or primitive, placement in the link, colour."""

    link: str
    kind: str  # "stl", "dae", "obj", "box", "cylinder", "sphere"
    path: Path | None
    size: tuple[float, ...]
    origin: np.ndarray
    rgba: tuple[float, float, float, float]


def link_visuals(urdf_path: Path) -> list[Visual]:
    """Visuals of every link of a URDF (meshes resolved; unresolvable ones skipped, one warning)."""
    import yourdfpy  # noqa: PLC0415

    try:
        urdf = yourdfpy.URDF.load(
            str(urdf_path),
            build_scene_graph=False,
            load_meshes=False,
            build_collision_scene_graph=False,
            load_collision_meshes=False,
        )
    except Exception as exc:
        raise RobotFileError(str(urdf_path), f"yourdfpy could not read it ({exc})") from exc
    out, missing = [], []
    materials = {m.name: m for m in urdf.robot.materials}
    for link in urdf.robot.links:
        for v in link.visuals:
            g = v.geometry
            origin = np.eye(4) if v.origin is None else np.array(v.origin, dtype=float)
            rgba = (0.7, 0.7, 0.7, 1.0)
            mat = v.material
            if mat is not None and mat.color is None and mat.name in materials:
                mat = materials[mat.name]
            if mat is not None and mat.color is not None:
                rgba = tuple(float(c) for c in mat.color.rgba)  # type: ignore[assignment]
            if g.mesh is not None:
                path = resolve_mesh(g.mesh.filename, urdf_path)
                if path is None or not path.is_file():
                    missing.append(g.mesh.filename)
                    continue
                kind = path.suffix.lower().lstrip(".")
                if kind not in ("stl", "dae", "obj"):
                    missing.append(g.mesh.filename)
                    continue
                scale = tuple(g.mesh.scale) if g.mesh.scale is not None else (1.0, 1.0, 1.0)
                out.append(
                    Visual(link.name, kind, path, tuple(float(s) for s in np.broadcast_to(scale, 3)), origin, rgba)
                )
            elif g.box is not None:
                out.append(Visual(link.name, "box", None, tuple(g.box.size), origin, rgba))
            elif g.cylinder is not None:
                out.append(Visual(link.name, "cylinder", None, (g.cylinder.radius, g.cylinder.length), origin, rgba))
            elif g.sphere is not None:
                out.append(Visual(link.name, "sphere", None, (g.sphere.radius,), origin, rgba))
    if missing:
        log.warning(
            "%s: %d visual mesh(es) not found or not displayable (e.g. %s); they are left out of the view",
            urdf_path,
            len(missing),
            missing[0],
        )
    return out


def _geometry(v: Visual):
    import meshcat.geometry as mg  # noqa: PLC0415

    if v.kind == "stl":
        return mg.StlMeshGeometry.from_file(str(v.path))
    if v.kind == "dae":
        return mg.DaeMeshGeometry.from_file(str(v.path))
    if v.kind == "obj":
        return mg.ObjMeshGeometry.from_file(str(v.path))
    if v.kind == "box":
        return mg.Box(list(v.size))
    if v.kind == "cylinder":
        return mg.Cylinder(v.size[1], v.size[0])
    return mg.Sphere(v.size[0])


def _color(rgba: tuple[float, ...]) -> int:
    r, g, b = (int(round(255 * max(0.0, min(1.0, c)))) for c in rgba[:3])
    return (r << 16) + (g << 8) + b


def _link_poses(model: pin.Model, q_twin: np.ndarray, links: set[str]) -> dict[str, np.ndarray]:
    data = model.createData()
    pin.framesForwardKinematics(model, data, q_twin)
    out = {}
    for name in links:
        if model.existFrame(name):
            out[name] = data.oMf[model.getFrameId(name)].homogeneous
    return out


@contextmanager
def meshcat_visualizer() -> Iterator:
    """A meshcat Visualizer whose server subprocess (loopback) is terminated on exit."""
    import contextlib  # noqa: PLC0415
    import io  # noqa: PLC0415

    import meshcat  # noqa: PLC0415

    with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints its URL; callers decide
        vis = meshcat.Visualizer()
    try:
        yield vis
    finally:
        proc = getattr(vis.window, "server_proc", None)
        if proc is not None:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except Exception:  # noqa: BLE001 -- last resort
                proc.kill()


def build_scene(  # noqa: C901 -- rewritten with the viewer of issue 17
    vis,
    robot,
    nominal: pin.Model,
    calibrated: pin.Model,
    q: np.ndarray,
    measured: list[pin.SE3] | None = None,
    view: np.ndarray | None = None,
    fps: int = 30,
) -> None:
    """Fill ``vis`` with the nominal ghost, the calibrated robot, measurements and an animation."""
    import meshcat.animation as ma  # noqa: PLC0415
    import meshcat.geometry as mg  # noqa: PLC0415

    root = vis["pincal"]
    root.delete()
    if view is not None:
        root.set_transform(view)
    visuals = link_visuals(robot.urdf_path)
    links = {v.link for v in visuals}
    for k, v in enumerate(visuals):
        geom = _geometry(v)
        for layer, opacity in (("calibrated", 1.0), ("nominal", 0.25)):
            node = root[layer][v.link][f"v{k}"]
            node.set_object(
                geom, mg.MeshLambertMaterial(color=_color(v.rgba), opacity=opacity, transparent=opacity < 1.0)
            )
            M = v.origin.copy()
            if v.kind in ("stl", "dae", "obj"):
                M = M @ np.diag([*v.size, 1.0])
            node.set_transform(M)
    qt = [robot.expand(qi) for qi in q]
    fid = robot.frame_id(robot.frame)

    def tool_positions(model: pin.Model) -> np.ndarray:
        data = model.createData()
        out = []
        for x in qt:
            pin.framesForwardKinematics(model, data, x)
            out.append(data.oMf[fid].translation.copy())
        return np.array(out)

    if measured:
        for k, T in enumerate(measured):
            node = root["measured"][f"p{k + 1:03d}"]
            node.set_object(mg.triad(0.05))
            node.set_transform(T.homogeneous)
        meas = np.array([T.translation for T in measured])
        for layer, model, color in (("calibrated", calibrated, 0x1F77B4), ("nominal", nominal, 0xD62728)):
            pred = tool_positions(model)
            seg = np.empty((3, 2 * len(meas)))
            seg[:, 0::2] = pred.T
            seg[:, 1::2] = meas.T
            root["errors"][layer].set_object(
                mg.LineSegments(mg.PointsGeometry(seg), mg.LineBasicMaterial(color=color, linewidth=3))
            )
    # first pose as the static state, then one pose per second in the animation
    for layer, model in (("calibrated", calibrated), ("nominal", nominal)):
        for link, M in _link_poses(model, qt[0], links).items():
            root[layer][link].set_transform(M)
    if len(qt) > 1:
        anim = ma.Animation(default_framerate=fps)
        for k, x in enumerate(qt):
            with anim.at_frame(vis, k * fps) as frame:
                for layer, model in (("calibrated", calibrated), ("nominal", nominal)):
                    for link, M in _link_poses(model, x, links).items():
                        frame["pincal"][layer][link].set_transform(M)
        vis.set_animation(anim, play=False)


def write_static_html(path: Path, **scene) -> Path:
    """Build the scene in a private meshcat server and write its offline page atomically."""
    with meshcat_visualizer() as vis:
        build_scene(vis, **scene)
        html = vis.static_html()
    write_text(path, html)
    return path


def linkage_view() -> np.ndarray:
    """Scene placement of the linkage: x0 ("fully extended downward") along -Z, base 1.5 m up."""
    c, s = math.cos(math.pi / 2), math.sin(math.pi / 2)
    T = np.eye(4)
    T[:3, :3] = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    T[2, 3] = 1.5
    return T
