"""The viewer page of a :class:`pincal.outputs.viewer.ViewerScene`: data, meshes, HTML, loopback server.

The page is meshcat's JavaScript bundle (three.js, orbit controls, lights, grid; no websocket),
the scene as one JSON document and ``viewer_assets/viewer.js``, which builds the three.js
objects and runs the controls. What goes into the JSON:

* per twin joint its parent, the kind of its motion (a rotation or translation along a fixed
  axis, else a full transform per pose), its calibrated placement and the twist
  ``log6(M_cal^-1 M_nom)`` of its deviation; per shown frame the same; the ghost base's twist.
  The page composes ``M_j(k) = M_cal exp6(k twist)`` for any exaggeration k (a continuous
  slider, up to :func:`on_screen_limit`) and ``T_0_j = T_0_parent * M_j(k) * X_j(q)`` itself,
  so that the page grows with ``joints``, not ``poses x links x levels``;
* per set and pose the joint motions, the measured frame in scene coordinates and the errors
  (DESIGN's metrics: ``|p_meas - p_pred|`` [mm], ``|log3(R_pred^T R_meas)|`` [mrad]);
* every mesh file once, as base64 little-endian float32 vertices and uint16/uint32 triangle
  indices with its material colours, referenced by every node that uses it.
"""

from __future__ import annotations

import base64
import html
import importlib.util
import io
import json
import logging
import math
import signal
import sys
from dataclasses import dataclass
from functools import lru_cache
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from pincal.exceptions import RobotFileError, UsageError
from pincal.io.interrupts import import_trimesh, kept_signals
from pincal.io.progress import track
from pincal.io.transaction import write_file
from pincal.model.robot import Robot
from pincal.outputs.viewer import LEVELS, ViewerScene, exaggerated_model, frame_poses

log = logging.getLogger(__name__)

#: Colours of the page's layers (CSS), shared by the legend and the JavaScript.
COLOURS = {"ghost": "#e69500", "skeleton": "#3a3f47", "measured": "#111111"}
#: Colour scale of the error magnitudes, from 0 to the scale's top.
COLOUR_SCALE = ("#2166ac", "#4393c3", "#b2abd2", "#f4a582", "#d6604d", "#67001f")


@dataclass(frozen=True)
class Visual:
    """One visual of a link: geometry file or primitive, placement in the link, colour.

    Attributes:
        link: Link name.
        kind: ``stl``, ``dae``, ``obj`` (a mesh file) or ``box``, ``cylinder``, ``sphere``.
        path: Mesh file, resolved.
        size: Mesh scale [-], box size [m], cylinder (radius, length) [m] or sphere radius [m].
        origin: Placement of the visual in the link frame, 4x4.
        rgba: URDF material colour, or ``None`` (the mesh file's own colours).
    """

    link: str
    kind: str
    path: Path | None
    size: tuple[float, ...]
    origin: np.ndarray
    rgba: tuple[float, ...] | None


def link_visuals(robot: Robot) -> tuple[list[Visual], int]:
    """Visuals of every link of a robot's URDF (:attr:`Robot.urdf`, not read again) and how many meshes are left out.

    Meshes are resolved by the robot's :class:`pincal.model.description.MeshSearch` (its folder,
    its package, ``--package-path`` and ``ROS_PACKAGE_PATH`` folders): a reference it does not allow
    (``file:///etc/...``, ``../../..``, a link out of those folders) or cannot find is left out
    (the robot's loading already said so, with where it looked: here at DEBUG); a file of a kind
    the page cannot draw is a warning.
    """
    with kept_signals():  # yourdfpy imports trimesh
        import_trimesh()
        import yourdfpy

    urdf_path = robot.urdf_path
    text = robot.urdf if robot.urdf else urdf_path.read_text(encoding="utf-8", errors="replace")
    try:
        urdf = yourdfpy.URDF.load(
            io.BytesIO(text.encode("utf-8")),
            build_scene_graph=False,
            load_meshes=False,
            build_collision_scene_graph=False,
            load_collision_meshes=False,
        )
    except Exception as exc:
        raise RobotFileError(str(urdf_path), f"yourdfpy could not read it ({exc})") from exc
    out: list[Visual] = []
    missing: list[tuple[str, str]] = []
    odd: list[str] = []
    search = robot.mesh_search
    materials = {m.name: m for m in urdf.robot.materials}
    for link in urdf.robot.links:
        for v in link.visuals:
            g = v.geometry
            origin = np.eye(4) if v.origin is None else np.array(v.origin, dtype=float)
            rgba: tuple[float, ...] | None = None
            mat = v.material
            if mat is not None and mat.color is None and mat.name in materials:
                mat = materials[mat.name]
            if mat is not None and mat.color is not None:
                rgba = tuple(float(c) for c in mat.color.rgba)
            if g.mesh is not None:
                path, why = search.resolve(g.mesh.filename)
                kind = "" if path is None else path.suffix.lower().lstrip(".")
                if path is None:
                    missing.append((g.mesh.filename, why))
                    continue
                if kind not in ("stl", "dae", "obj"):
                    odd.append(g.mesh.filename)
                    continue
                scale = np.broadcast_to(g.mesh.scale if g.mesh.scale is not None else 1.0, 3)
                out.append(Visual(link.name, kind, path, tuple(float(s) for s in scale), origin, rgba))
            elif g.box is not None:
                out.append(Visual(link.name, "box", None, tuple(float(s) for s in g.box.size), origin, rgba))
            elif g.cylinder is not None:
                size = (float(g.cylinder.radius), float(g.cylinder.length))
                out.append(Visual(link.name, "cylinder", None, size, origin, rgba))
            elif g.sphere is not None:
                out.append(Visual(link.name, "sphere", None, (float(g.sphere.radius),), origin, rgba))
    _note_left_out(urdf_path, missing, odd)
    return out, len(missing) + len(odd)


def _note_left_out(urdf_path: Path, missing: list[tuple[str, str]], odd: list[str]) -> None:
    """One warning for meshes refused (outside the allowed folders) or undrawable; not found: the loading said so."""
    refused = [m for m in missing if not m[1].startswith("not found")]
    if refused:
        log.warning(
            "%s: %d visual mesh(es) left out of the view (e.g. %s: %s); the page draws the joints instead",
            urdf_path,
            len(refused),
            *refused[0],
        )
    elif missing:
        log.debug(
            "%s: %d visual meshes not read (e.g. %s: %s); the page draws the skeleton",
            urdf_path,
            len(missing),
            *missing[0],
        )
    if odd:
        log.warning(
            "%s: %d visual meshes of a kind the viewer cannot draw (e.g. %s; it draws .stl, .dae and .obj); "
            "they are left out of the view",
            urdf_path,
            len(odd),
            odd[0],
        )


def _hex(rgb) -> str:
    r, g, b = (int(round(max(0.0, min(255.0, float(c))))) for c in rgb[:3])
    return f"#{r:02x}{g:02x}{b:02x}"


def _b64(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a).tobytes()).decode("ascii")


@lru_cache(maxsize=64)
def _encoded_mesh(path: Path) -> dict | None:
    """A mesh file as ``{positions, index, index_type, groups: [[start, count, colour]]}``."""
    trimesh = import_trimesh()
    try:
        with kept_signals():  # trimesh's loaders import lazily inside except BaseException
            loaded: Any = trimesh.load(str(path), force="scene", process=False)
    except Exception as exc:
        log.warning("%s: could not read the mesh (%s); it is left out of the view", path, exc)
        return None
    positions, faces, groups, n_vert, n_index = [], [], [], 0, 0
    for node in loaded.graph.nodes_geometry:
        T, name = loaded.graph[node]
        m = loaded.geometry[name]
        if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
            continue
        v = np.asarray(m.vertices, dtype=float) @ T[:3, :3].T + T[:3, 3]
        colour = None
        visual: Any = m.visual
        if visual.kind == "texture" and getattr(visual, "material", None) is not None:
            colour = _hex(visual.material.main_color)
        elif visual.kind in ("face", "vertex"):
            colour = _hex(visual.main_color)
        positions.append(v.astype("<f4"))
        faces.append(np.asarray(m.faces, dtype=np.int64) + n_vert)
        groups.append([n_index, 3 * len(m.faces), colour])
        n_vert += len(v)
        n_index += 3 * len(m.faces)
    if not positions:
        return None
    index = np.concatenate(faces).ravel()
    index_type = "u16" if n_vert < 65536 else "u32"
    return {
        "positions": _b64(np.concatenate(positions)),
        "index": _b64(index.astype("<u2" if index_type == "u16" else "<u4")),
        "index_type": index_type,
        "groups": groups,
    }


def _m12(M: pin.SE3 | np.ndarray) -> list[float]:
    """Rows of ``[R | t]`` (12 numbers, row-major), the page's rigid transform."""
    H = M.homogeneous if isinstance(M, pin.SE3) else np.asarray(M, dtype=float)
    return [float(x) for x in H[:3, :].ravel()]


def _motions(scene: ViewerScene) -> list[dict]:
    """Per twin joint: parent, kind ``R``/``P`` (fixed axis, value = the joint coordinate) or ``M``."""
    twin = scene.calibrated
    data = twin.createData()
    out = []
    for j in range(1, twin.njoints):
        jm = twin.joints[j]
        kind, axis = "M", [0.0, 0.0, 0.0]
        if jm.nq == 1 and jm.nv == 1:
            q = pin.neutral(twin)
            q[jm.idx_q] = 1.0
            pin.forwardKinematics(twin, data, q)
            X = twin.jointPlacements[j].actInv(data.liMi[j])
            w = pin.log3(X.rotation)
            if np.linalg.norm(X.translation) < 1e-12 and abs(np.linalg.norm(w) - 1.0) < 1e-9:
                kind, axis = "R", w.tolist()
            elif np.linalg.norm(w) < 1e-12 and abs(np.linalg.norm(X.translation) - 1.0) < 1e-9:
                kind, axis = "P", X.translation.tolist()
        out.append({"parent": int(twin.parents[j]), "kind": kind, "axis": axis, "idx_q": int(jm.idx_q)})
    offset = 0
    for m in out:
        m["offset"] = offset
        offset += 12 if m["kind"] == "M" else 1
    return out


def _motion_values(scene: ViewerScene, motions: list[dict], q_twin: np.ndarray) -> list[float]:
    twin = scene.calibrated
    data = None
    values: list[float] = []
    for j, m in enumerate(motions, start=1):
        if m["kind"] == "M":
            if data is None:
                data = twin.createData()
                pin.forwardKinematics(twin, data, q_twin)
            values += _m12(twin.jointPlacements[j].actInv(data.liMi[j]))
        else:
            values.append(float(q_twin[m["idx_q"]]))
    return values


def _set_data(scene: ViewerScene, s, motions, tool: int, ghost1) -> tuple[dict, np.ndarray, list[float]]:
    """A set's page data, its points for the camera, and its before-error magnitudes [m]."""
    robot = scene.robot
    B = scene.T_base_ref
    q_twin = scene.twin_configurations(s.name)
    q_cal = scene.calibrated_configurations(s.name)  # (with the joints' sag, for a compliance result)
    pred = np.array([frame_poses(scene.calibrated, pin.SE3.Identity(), x, [tool])[0] for x in q_cal])
    pred_nom = np.array([frame_poses(ghost1[0], ghost1[1], x, [tool])[0] for x in q_twin])
    names = robot.joint_names if s.joint_names is None else s.joint_names
    prismatic = [robot.model.joints[robot.model.getJointId(n)].shortname().startswith("JointModelP") for n in names]
    q_shown = s.q * np.where(prismatic, 1e3, 180.0 / math.pi)  # mm and degrees
    units = ["mm" if p else "°" for p in prismatic]
    d: dict = {
        "name": s.name,
        "labels": list(s.labels),
        "motions": [_motion_values(scene, motions, x) for x in q_twin],
        "q": np.round(q_shown, 4).tolist(),
        "joint_names": list(names),
        "q_units": units,
        "measured": None,
    }
    points = [pred[:, :3, 3], pred_nom[:, :3, 3]]
    before = []
    if s.position is not None:
        p_meas = s.position @ B.rotation.T + B.translation
        d_after = p_meas - pred[:, :3, 3]
        d_before = p_meas - pred_nom[:, :3, 3]
        err = {
            "after_mm": (np.linalg.norm(d_after, axis=1) * 1e3).tolist(),
            "before_mm": (np.linalg.norm(d_before, axis=1) * 1e3).tolist(),
            # position errors in ref (notation.md): p_meas - p_pred = R_base_ref^T (scene difference)
            "after_xyz_mm": (d_after @ B.rotation * 1e3).tolist(),
            "before_xyz_mm": (d_before @ B.rotation * 1e3).tolist(),
            "after_mrad": None,
            "before_mrad": None,
        }
        R_meas = None
        if s.rotation is not None:
            R_meas = np.einsum("ij,mjk->mik", B.rotation, s.rotation)
            for key, P in (("after_mrad", pred), ("before_mrad", pred_nom)):
                err[key] = [float(np.linalg.norm(pin.log3(P[i, :3, :3].T @ R_meas[i])) * 1e3) for i in range(len(s.q))]
        d["measured"] = {
            "p": p_meas.tolist(),
            "R": None if R_meas is None else R_meas.reshape(len(s.q), 9).tolist(),
        }
        d["errors"] = err
        d["rms"] = {
            k: (None if err[k] is None else float(np.sqrt(np.mean(np.square(err[k])))))
            for k in ("before_mm", "after_mm", "before_mrad", "after_mrad")
        }
        points.append(p_meas)
        before = err["before_mm"]
    return d, np.concatenate(points), [b * 1e-3 for b in before]


def _camera(points: np.ndarray, view: np.ndarray | None) -> dict:
    """Frame ``points`` (scene coordinates): centre, radius [m], viewing direction (Z up)."""
    if view is not None:
        points = points @ view[:3, :3].T + view[:3, 3]
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre = (lo + hi) / 2
    radius = max(float(np.max(np.linalg.norm(points - centre, axis=1))), 0.1)
    # look along the direction in which the points spread least (a planar mechanism is seen
    # face-on), kept horizontal, then raised by 25 degrees
    _, _, Vt = np.linalg.svd(points - points.mean(axis=0), full_matrices=False)
    d = Vt[-1].copy() if len(points) >= 3 else np.array([1.0, -1.0, 0.0])
    d[2] = 0.0
    if np.linalg.norm(d) < 0.3:
        d = np.array([1.0, -1.0, 0.0])
    d /= np.linalg.norm(d)
    if d[0] - d[1] < 0:  # a fixed side: from +x, -y
        d = -d
    e = math.radians(25.0)
    direction = np.array([d[0] * math.cos(e), d[1] * math.cos(e), math.sin(e)])
    return {"centre": centre.tolist(), "radius": radius, "direction": direction.tolist()}


def _nice(x: float) -> float:
    """The smallest of 1, 2, 2.5, 5 x 10^n not below ``x``."""
    if x <= 0:
        return 1.0
    e = 10 ** math.floor(math.log10(x))
    return next(m * e for m in (1, 2, 2.5, 5, 10) if m * e >= x * (1 - 1e-12))


def _twist(M_cal: pin.SE3, M_nom: pin.SE3) -> list[float]:
    """``log6(M_cal^-1 M_nom)`` as ``[v, w]`` (Pinocchio's order): the deviation the page scales by k."""
    return [float(x) for x in pin.log6(M_cal.actInv(M_nom)).vector]


#: How far from the camera's centre a ghost joint may go [camera radii] (:func:`on_screen_limit`).
ON_SCREEN = 1.25

#: Exaggerations tried for the on-screen limit (log-spaced, the page's slider range).
_K_GRID = np.geomspace(1.0, float(LEVELS[-1]), 61)


def on_screen_limit(scene: ViewerScene, camera: dict, samples: int = 24) -> float:
    """The largest exaggeration k that keeps the ghost on screen, at least 1.

    On screen: at every sampled pose each joint of the ghost stays within :data:`ON_SCREEN` radii of
    the centre the camera frames at load (``camera``: centre and radius, in page coordinates; the
    camera shows 1.05 radii in the narrower direction, more in the wider), and (a robot standing on
    the floor, no ``view``) none goes more than 0.05 radii below the lowest of the calibrated
    robot and the floor.
    """
    twin, radius = scene.calibrated, camera["radius"]
    centre = np.asarray(camera["centre"])
    view = np.eye(4) if scene.view is None else np.asarray(scene.view)
    q = np.concatenate([scene.twin_configurations(s.name) for s in scene.sets])
    q = q[np.linspace(0, len(q) - 1, min(samples, len(q))).astype(int)]
    data = twin.createData()

    def joints(model: pin.Model, base: pin.SE3, x: np.ndarray) -> np.ndarray:
        d = data if model is twin else model.createData()
        pin.forwardKinematics(model, d, x)
        return np.array([(base * d.oMi[j]).translation for j in range(1, model.njoints)])

    cal = [joints(twin, pin.SE3.Identity(), x) for x in q]
    floor = min(0.0, min(float(c[:, 2].min()) for c in cal)) - 0.05 * radius
    best = 1.0
    for k in _K_GRID:
        model, base = exaggerated_model(scene, float(k))
        for x in q:
            g = joints(model, base, x)
            out = np.max(np.linalg.norm(g @ view[:3, :3].T + view[:3, 3] - centre, axis=1)) > ON_SCREEN * radius
            if out or (scene.view is None and g[:, 2].min() < floor):
                return best
        best = float(k)
    return best


def _visual_data(twin: pin.Model, visuals: list[Visual], frame_index: dict[int, int]) -> tuple[list[dict], list[dict]]:
    """Every mesh file once (encoded) and every visual referring to its mesh or primitive and its frame."""
    meshes: dict[str, int] = {}
    mesh_data: list[dict] = []
    vis: list[dict] = []
    for v in visuals:
        if not twin.existFrame(v.link, pin.BODY):
            continue
        entry = {"frame": frame_index[twin.getFrameId(v.link, pin.BODY)], "origin": _m12(v.origin)}
        entry["colour"] = None if v.rgba is None else _hex([255 * c for c in v.rgba[:3]])
        if v.path is not None:
            key = str(v.path)
            if key not in meshes:
                enc = _encoded_mesh(v.path)
                if enc is None:
                    continue
                meshes[key] = len(mesh_data)
                mesh_data.append(enc)
            entry.update(mesh=meshes[key], scale=list(v.size))
        else:
            entry.update(primitive=v.kind, size=list(v.size))
        vis.append(entry)
    return mesh_data, vis


def _kinematics_data(scene: ViewerScene, frames: list[int]) -> dict:
    """The calibrated placements and the twists of their deviations (the ghost at any k, in the page)."""
    twin, nom = scene.calibrated, scene.nominal
    return {
        # the ghost at any k: M_cal * exp6(k * twist), twist = log6(M_cal^-1 M_nom) (viewer.exaggerate)
        "placements": [_m12(twin.jointPlacements[j]) for j in range(1, twin.njoints)],
        "twists": [_twist(twin.jointPlacements[j], nom.jointPlacements[j]) for j in range(1, twin.njoints)],
        "base_twist": _twist(pin.SE3.Identity(), scene.T_ghost),
        "frames": [
            {
                "name": twin.frames[f].name,
                "parent": int(twin.frames[f].parentJoint),
                "placement": _m12(twin.frames[f].placement),
                "twist": _twist(twin.frames[f].placement, nom.frames[f].placement),
            }
            for f in frames
        ],
    }


def page_data(scene: ViewerScene) -> dict:
    """The JSON document the page's script reads (see the module docstring)."""
    robot, twin = scene.robot, scene.calibrated
    tool = robot.frame_id(robot.frame)
    models = [(scene.calibrated, pin.SE3.Identity()), exaggerated_model(scene, 1.0)]
    motions = _motions(scene)
    visuals, missing = link_visuals(robot)
    frames = sorted({twin.getFrameId(v.link, pin.BODY) for v in visuals if twin.existFrame(v.link, pin.BODY)} | {tool})
    frame_index = {f: i for i, f in enumerate(frames)}
    mesh_data, vis = _visual_data(twin, visuals, frame_index)
    sets, points, before = [], [], []
    for s in track(scene.sets, "viewer: pose sets", unit="set"):
        d, p, b = _set_data(scene, s, motions, tool, models[1])
        sets.append(d)
        points.append(p)
        before += b
    for m, base in models[:2]:  # the robot itself, calibrated and nominal, at every pose
        for s in scene.sets:
            for x in track(scene.twin_configurations(s.name), f"viewer: framing {s.name}", unit="pose"):
                points.append(frame_poses(m, base, x, range(twin.nframes))[:, :3, 3])
    points.append(np.array([g.T_base_glyph[:3, 3] for g in scene.glyphs]).reshape(-1, 3))
    all_points = np.concatenate(points)
    camera = _camera(all_points, scene.view)
    # default exaggeration: the largest that keeps the RMS error before within 25 % of the scene
    if not before:  # no measurements: scale by how far the ghost's measured frame is off
        for s in scene.sets:
            for x in scene.twin_configurations(s.name):
                p_nom = frame_poses(models[1][0], models[1][1], x, [tool])[0, :3, 3]
                p_cal = frame_poses(twin, pin.SE3.Identity(), x, [tool])[0, :3, 3]
                before.append(float(np.linalg.norm(p_nom - p_cal)))
    rms = float(np.sqrt(np.mean(np.square(before)))) if before else 0.0
    k_max = on_screen_limit(scene, camera)
    default = next((k for k in reversed(LEVELS) if k * rms <= 0.25 * camera["radius"] and k <= k_max), LEVELS[0])
    scales = {}
    for key in ("before", "after"):
        errors = [e for d in sets if d.get("errors") for e in d["errors"][f"{key}_mm"]]
        scales[key] = _nice(max(errors)) if errors else 1.0
    return {
        "title": scene.title,
        "levels": list(LEVELS),
        "default_level": default,
        "k_max": k_max,
        # more than 100 poses in a set: its worst 50 at first (all of them would be a hairball)
        "default_show": "all" if max(len(s.q) for s in scene.sets) <= 100 else "50",
        "view": None if scene.view is None else _m12(scene.view),
        "camera": camera,
        "joints": motions,
        **_kinematics_data(scene, frames),
        "tool": frame_index[tool],
        "meshes": mesh_data,
        "visuals": vis,
        # the joint chain is drawn whenever a mesh is missing (a cloud of primitives says nothing)
        "skeleton": missing > 0 or len({v["frame"] for v in vis}) < max(1, (twin.njoints - 1)) / 2,
        "missing_meshes": missing,
        "sets": sets,
        "glyphs": [{"kind": g.kind, "T": _m12(g.T_base_glyph), "size": g.size, "label": g.label} for g in scene.glyphs],
        "scales_mm": scales,
        "colours": COLOURS,
        "colour_scale": list(COLOUR_SCALE),
    }


def _asset(name: str) -> str:
    return resources.files("pincal.outputs").joinpath("viewer_assets").joinpath(name).read_text(encoding="utf-8")


def _meshcat_js() -> str:
    """The meshcat bundle (three.js and its viewer), found without importing meshcat (and zmq)."""
    spec = importlib.util.find_spec("meshcat")
    if spec is None or not spec.submodule_search_locations:
        raise UsageError("the viewer needs the meshcat package (pip install meshcat)")
    folder = Path(next(iter(spec.submodule_search_locations)))
    return (folder / "viewer" / "dist" / "main.min.js").read_text(encoding="utf-8")


def _legend(data: dict) -> str:
    e = html.escape
    c = data["colours"]
    kinds = {"frame"} if any(s["measured"] and s["measured"]["R"] for s in data["sets"]) else set()
    if any(s["measured"] and not s["measured"]["R"] for s in data["sets"]):
        kinds.add("point")
    rows = [
        ("calibrated", '<span class="sw solid"></span>', "calibrated robot (after)"),
        ("ghost", f'<span class="sw ghost" style="background:{c["ghost"]}"></span>', "nominal ghost (before)"),
        ("skeleton", f'<span class="sw line" style="background:{c["skeleton"]}"></span>', "joint chain (origins)"),
    ]
    if "frame" in kinds:
        rows.append(("measured", '<span class="sw triad"></span>', "measured frame (x y z = red green blue)"))
    if "point" in kinds:
        rows.append(("measured", '<span class="sw dot"></span>', "measured point"))
    if kinds:
        rows += [
            ("after", '<span class="sw tube"></span>', "error after: calibrated prediction → measured"),
            ("before", '<span class="sw tube thin"></span>', "error before: nominal prediction → measured"),
        ]
    for g in sorted({g["kind"] for g in data["glyphs"]}):
        rows.append((f"glyph-{g}", '<span class="sw dot"></span>', f"measured {g}s"))
    items = "".join(
        f'<li><label><input type="checkbox" data-layer="{e(k)}" checked>{sw} {e(t)}</label></li>' for k, sw, t in rows
    )
    scale = ""
    if kinds:  # one scale each: the after-errors are often ten times smaller than the before-errors
        stops = ", ".join(data["colour_scale"])
        for key in ("after", "before"):
            top = data["scales_mm"][key]
            scale += (
                f'<div class="scale" id="pc-scale-{key}"><div class="scale-title">|error| {key} [mm] '
                f'(colour of the {key}-tubes)</div><div class="bar" style="background:linear-gradient(to right, '
                f'{stops})"></div><div class="ticks"><span>0</span><span>{top / 2:g}</span><span>{top:g}</span>'
                "</div></div>"
            )
    return f'<ul id="pc-legend" class="legend">{items}</ul>{scale}'


def _summary(data: dict) -> str:
    lines = []
    for s in data["sets"]:
        n = len(s["labels"])
        if s.get("rms"):
            r = s["rms"]
            text = f"{s['name']}, {n} poses: {r['before_mm']:.3f} → {r['after_mm']:.3f} mm"
            if r["after_mrad"] is not None:
                text += f", {r['before_mrad']:.2f} → {r['after_mrad']:.2f} mrad"
        else:
            text = f"{s['name']}: {n} configurations (no measurements)"
        lines.append(f"<li>{html.escape(text)}</li>")
    measured = any(s.get("rms") for s in data["sets"])
    caption = "<p class='note'>RMS error before → after calibration</p>" if measured else ""
    return f'{caption}<ul id="pc-rms" class="rms">{"".join(lines)}</ul>'


def viewer_html(scene: ViewerScene) -> str:
    """The page of ``scene``: one HTML document, no external resource."""
    data = page_data(scene)
    e = html.escape
    notes = "".join(f"<p class='note'>{e(n)}</p>" for n in scene.notes)

    def level(k: int) -> str:
        active = " class=active" if k == data["default_level"] else ""
        off = " disabled title='the ghost would leave the screen'" if k > data["k_max"] * (1 + 1e-9) else ""
        return f'<button type="button" data-level="{k}"{active}{off}>×{k}</button>'

    levels = "".join(level(k) for k in data["levels"])
    sets = "".join(
        f'<label><input type="checkbox" data-set="{e(s["name"])}" checked> {e(s["name"])}</label>' for s in data["sets"]
    )
    panel = f"""
<aside id="pc-panel">
  <header><h1 id="pc-title">{e(scene.title or scene.robot.name)}</h1>{notes}{_summary(data)}</header>
  <section><h2 title="The ghost's placements and the measured frames are drawn k times farther from the
calibrated robot than they are">Exaggeration of every deviation</h2>
  <div id="pc-levels" class="buttons">{levels}</div>
  <div class="row"><input type="range" id="pc-k" min="0" max="{math.log10(data["k_max"]):.4f}" step="0.01"
  value="{math.log10(data["default_level"]):.4f}" aria-label="exaggeration">
  <span id="pc-k-value" class="value"></span></div>
  <p class="hint" id="pc-k-hint">up to ×{data["k_max"]:.3g}: beyond it the ghost would leave the screen</p></section>
  <section><h2>Legend and layers</h2>{_legend(data)}
  <div class="row sets">{sets}<label><input type="checkbox" data-layer="grid" checked> grid</label></div></section>
  <section><h2>Poses</h2>
  <div class="row"><label for="pc-show">show</label><select id="pc-show" aria-label="poses shown">
  <option value="all">all poses</option><option value="10">the worst 10 of each set</option>
  <option value="50">the worst 50 of each set</option><option value="current">the current pose only</option>
  </select></div>
  <div class="row"><label for="pc-order">order</label><select id="pc-order" aria-label="order of the poses">
  <option value="file">as in the file</option><option value="after">by error after, worst first</option>
  <option value="before">by error before, worst first</option></select></div>
  <div class="row"><select id="pc-set" aria-label="pose set"></select>
  <button type="button" id="pc-prev" aria-label="previous pose">◀</button>
  <button type="button" id="pc-play">Play</button>
  <button type="button" id="pc-next" aria-label="next pose">▶</button></div>
  <input type="range" id="pc-pose" min="0" max="0" value="0" aria-label="pose">
  <label><input type="checkbox" id="pc-follow" checked> camera follows the current pose</label>
  <div id="pc-readout" class="readout"></div></section>
  <p class="hint"><button type="button" id="pc-frame">reset view</button> Drag to orbit, right-drag to pan,
  wheel to zoom; ← → step through the poses, space plays.</p>
</aside>"""
    # no "<" at all inside the script element (no "</script>", no "<!--"): JSON allows \u003c
    payload = json.dumps(data, separators=(",", ":"), allow_nan=False).replace("<", "\\u003c")
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>{e(scene.title or scene.robot.name)} · pincal viewer</title>"
        '<link rel="icon" href="data:,">'
        f"<style>{_asset('viewer.css')}</style></head><body>{panel}"
        '<div id="meshcat-pane"></div>'
        f"<script>{_meshcat_js()}</script>"
        f'<script id="pincal-data" type="application/json">{payload}</script>'
        f"<script>{_asset('viewer.js')}</script></body></html>\n"
    )


#: Host names the viewer answers to (DNS rebinding: a page of another site whose name resolves to
#: 127.0.0.1 sends its own name in ``Host``, and is refused).
LOOPBACK_HOSTS = ("127.0.0.1", "localhost")
#: Paths that serve the page.
PAGE_PATHS = ("/", "/index.html", "/viewer.html")


def allowed_host(header: str | None, port: int) -> bool:
    """Whether a request's ``Host`` header names the viewer: ``127.0.0.1`` or ``localhost``, with its port or none."""
    if not header:
        return False
    host, sep, given = header.strip().lower().rpartition(":") if ":" in header else (header.strip().lower(), "", "")
    return host in LOOPBACK_HOSTS and (not sep or given == str(port))


class _Server(ThreadingHTTPServer):
    """The loopback server: a client that goes away mid-answer is not an error worth a traceback."""

    daemon_threads = True

    def handle_error(self, request: Any, client_address: Any) -> None:  # noqa: ARG002 - socketserver's signature
        """Stay silent for a client that disconnected; one line for anything else."""
        exc = sys.exc_info()[1]
        if isinstance(exc, (ConnectionError, TimeoutError)):
            return
        print(
            f"pincal: viewer: a request from {client_address[0]} failed ({type(exc).__name__}: {exc})", file=sys.stderr
        )


def serve_page(page: bytes, port: int = 0, announce=None) -> int:
    """Serve ``page`` at ``http://127.0.0.1:PORT/`` until SIGINT or SIGTERM; returns 0.

    Only ``GET`` and ``HEAD`` of :data:`PAGE_PATHS` with a ``Host`` of :data:`LOOPBACK_HOSTS`
    (DNS rebinding) get the page; other hosts get 403, other paths 404, other methods 501.
    """

    class Handler(BaseHTTPRequestHandler):
        timeout = 30

        def _answer(self, body: bool) -> None:
            if not allowed_host(self.headers.get("Host"), bound_port):
                self._refuse(403, b"pincal viewer: this page is served to http://127.0.0.1 and http://localhost only\n")
                return
            if self.path.split("?")[0] not in PAGE_PATHS:
                self._refuse(404, b"pincal viewer: not found; the page is at /\n")
                return
            self.send_response(200)
            self.send_header("Content-Type", "text/html; charset=utf-8")
            self.send_header("Content-Length", str(len(page)))
            self.send_header("Cache-Control", "no-store")
            self.send_header("X-Content-Type-Options", "nosniff")
            self.end_headers()
            if body:
                self.wfile.write(page)

        def _refuse(self, status: int, text: bytes) -> None:
            self.send_response(status)
            self.send_header("Content-Type", "text/plain; charset=utf-8")
            self.send_header("Content-Length", str(len(text)))
            self.end_headers()
            if self.command != "HEAD":
                self.wfile.write(text)

        def do_GET(self) -> None:
            self._answer(body=True)

        def do_HEAD(self) -> None:
            self._answer(body=False)

        def log_message(self, *args) -> None:  # quiet: the command prints one line
            pass

    def stop(*_: object) -> None:
        raise KeyboardInterrupt

    server = _Server(("127.0.0.1", port), Handler)
    bound_port = server.server_port
    previous = signal.signal(signal.SIGTERM, stop)
    try:
        line = f"viewer at http://127.0.0.1:{bound_port}/ (loopback only); Ctrl-C to stop"
        if announce is None:
            print(line, flush=True)
        else:
            announce(line)
            sys.stdout.flush()
        server.serve_forever(poll_interval=0.2)
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
        signal.signal(signal.SIGTERM, previous)
    return 0


def write_viewer_page(path: str | Path, scene: ViewerScene) -> Path:
    """Write the self-contained viewer page of ``scene`` to ``path`` (atomically).

    Returns:
        ``path``.
    """
    path = Path(path)
    write_file(path, viewer_html(scene))
    return path


def serve(scene: ViewerScene, port: int = 0, announce=print) -> int:
    """Serve the viewer page on ``127.0.0.1:port`` (0: a free port) until SIGINT or SIGTERM.

    ``announce`` gets the line ``viewer at http://127.0.0.1:PORT/ (loopback only); Ctrl-C to
    stop`` once the server listens. Returns 0 (stopping is the normal end).
    """
    return serve_page(viewer_html(scene).encode("utf-8"), port, announce)


def view(
    result: Any,
    poses: Any = None,
    html_path: str | Path | None = None,
    *,
    package_path: Any = None,
    **options: Any,
) -> Viewer:
    """The before/after viewer of a calibration, in one call (``pincal view``); in a notebook it shows itself.

    Args:
        result: A :class:`~pincal.calibration.pipeline.Calibration` (its pose sets shown by
            default), a :class:`~pincal.calibration.results.CalibrationResult` or the path of a
            result JSON.
        poses: Pose sets to show: a mapping name -> pose set, or a list of pose sets or CSV paths
            (named by their file stem or ``set k``); default: the calibration's own.
        html_path: Write the self-contained page here too (all or nothing).
        package_path: Folders of ``package://`` meshes (a result JSON's robot is loaded with them).
        **options: :class:`ViewerScene` options (``title``, ``notes``, ``view``, ``glyphs``).

    Returns:
        The viewer: its scene, ``html()``, ``serve()``; in a notebook, the page itself.
    """
    from pincal.calibration.result_file import load_result
    from pincal.kinds.pose_set import PoseSet, read_pose_set

    sets: dict[str, Any] = {}
    if isinstance(result, (str, Path)):
        result = load_result(result, package_path=package_path)
    elif hasattr(result, "result") and hasattr(result, "measurements"):  # a pipeline run: its pose sets
        for role, data in (("identification", result.measurements), ("verification", result.verification)):
            found = [m for m in data if isinstance(m, PoseSet)]
            for i, m in enumerate(found):
                sets[role if len(found) == 1 else f"{role} {i + 1}"] = m
        result = result.result
    if poses is not None:
        items = poses.items() if isinstance(poses, dict) else enumerate(poses if isinstance(poses, list) else [poses])
        sets = {}
        for key, p in items:
            if isinstance(p, (str, Path)):
                sets[Path(p).stem if isinstance(key, int) else str(key)] = read_pose_set(p)
            else:
                sets[f"set {key + 1}" if isinstance(key, int) else str(key)] = p
    scene = ViewerScene.from_model(result.model, result.nominal, result.values, sets, **options)
    if html_path is not None:
        write_viewer_page(html_path, scene)
    return Viewer(scene)


@dataclass(frozen=True, eq=False)
class Viewer:
    """A viewer page of a scene (what :func:`view` returns).

    Attributes:
        scene: What the page shows.
    """

    scene: ViewerScene

    def __repr__(self) -> str:
        return f"Viewer({self.scene!r})"

    def html(self) -> str:
        """The self-contained page."""
        return viewer_html(self.scene)

    def serve(self, port: int = 0) -> int:
        """Serve the page on loopback until Ctrl-C (:func:`serve`)."""
        return serve(self.scene, port)

    def _repr_html_(self) -> str:
        """The page in a frame (Jupyter)."""
        page = html.escape(self.html(), quote=True)
        return f'<iframe srcdoc="{page}" style="width:100%;height:600px;border:0"></iframe>'
