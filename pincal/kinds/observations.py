"""Observations of the measurement kinds beyond poses: their CSV (long format) and TOML settings.

One CSV per kind, a row per observation (``docs/formats.md``; DESIGN, "Measurement kinds")::

    points:  config,<joints>,marker,x,y,z        marker position in ref [m]
    plane:   config,<joints>,plane               the tool point touches plane <plane>
    sphere:  config,<joints>,sphere              the tool point is on sphere <sphere>
    pixels:  config,<joints>,camera,target,u,v   target point <target> seen at pixel (u, v) [px]

Rows with the same ``config`` label share one configuration (their joints must agree). A TOML
file beside the CSV (same name, ``.toml``) holds what the kind needs: the noise ``sigma`` [m, or
px for pixels], the probe radius, the sphere radii, the cameras (intrinsics, distortion, image
size, mount) and the target's points. Pose sets (``pose,<joints>,x,y,z[,qx..qw]``) stay in
:mod:`pincal.kinds.pose_set`; :func:`detect_kind` tells the two apart by the header.
"""

from __future__ import annotations

import csv
import io
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pincal.exceptions import DataError
from pincal.io.text import freeze_field, parse_number, read_csv_rows, read_text

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

#: The kinds this module reads, with their id and value columns.
COLUMNS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "points": (("marker",), ("x", "y", "z")),
    "plane": (("plane",), ()),
    "sphere": (("sphere",), ()),
    "pixels": (("camera", "target"), ("u", "v")),
}
KINDS = tuple(COLUMNS)
#: Default noise of each kind [m; px for pixels]: mocap marker, touch probe, ball bar, camera.
DEFAULT_SIGMA = {"points": 0.3e-3, "plane": 0.02e-3, "sphere": 0.02e-3, "pixels": 0.3}
#: Fewest observations of one object for it to be identified (3 contacts span a plane, ...).
MIN_PER_OBJECT = {"plane": 3, "sphere": 4}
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
class KindSettings:
    """What a kind needs besides its CSV (its TOML).

    Attributes:
        kind: The kind.
        sigma: Noise of one observation's coordinate [m; px for pixels], > 0.
        probe_radius: Radius of the probe sphere touching planes [m] (0: a point probe).
        radii: Known sphere radii [m] by sphere id (a sphere not listed has an unknown radius).
        cameras: The cameras (pixels).
        target: The target's points (pixels).
        source: The TOML read, if any.
    """

    kind: str
    sigma: float
    probe_radius: float = 0.0
    radii: Mapping[str, float] = field(default_factory=dict)
    cameras: tuple[Camera, ...] = ()
    target: TargetGeometry | None = None
    source: str | None = None

    def camera(self, name: str) -> Camera:
        """The camera ``name`` (KeyError if unknown)."""
        for c in self.cameras:
            if c.name == name:
                return c
        raise KeyError(name)


@dataclass(frozen=True, eq=False)
class Observations:
    """Observations of one kind: configurations and, per row, ids and values.

    Attributes:
        kind: ``points``, ``plane``, ``sphere`` or ``pixels``.
        joint_names: Joint columns.
        labels: Configuration labels (unique), in first-appearance order.
        q: Joints per configuration, shape ``(n_configs, n_joints)`` [rad or m].
        config: Configuration index of each observation, shape ``(n,)``.
        ids: Per id column of the kind, the id of each observation.
        values: Measured values, shape ``(n, len(value columns))`` [m or px].
        settings: The kind's settings.
        source: CSV read, if any.
        lines: File line of each observation (for messages).
    """

    kind: str
    joint_names: tuple[str, ...]
    labels: tuple[str, ...]
    q: np.ndarray
    config: np.ndarray
    ids: tuple[tuple[str, ...], ...]
    values: np.ndarray
    settings: KindSettings
    source: str | None = None
    lines: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        n = len(self.config)
        if not self.lines:
            object.__setattr__(self, "lines", tuple(range(2, 2 + n)))
        for name in ("q", "config", "values"):
            freeze_field(self, name)
        if self.values.shape != (n, len(COLUMNS[self.kind][1])):
            raise DataError(f"{self.kind} values have shape {self.values.shape}", self.source)

    def __len__(self) -> int:
        return len(self.config)

    def __repr__(self) -> str:
        return f"Observations({self.kind}: {len(self)} rows, {len(self.labels)} configurations, source={self.source!r})"

    def column(self, name: str) -> tuple[str, ...]:
        """The ids of id column ``name`` (``marker``, ``plane``, ``camera``, ...)."""
        return self.ids[COLUMNS[self.kind][0].index(name)]

    def objects(self, name: str) -> tuple[str, ...]:
        """The distinct ids of column ``name``, in first-appearance order."""
        return tuple(dict.fromkeys(self.column(name)))

    def reordered(self, joint_names: Sequence[str]) -> Observations:
        """The same observations with the joint columns in the order ``joint_names``."""
        names = tuple(joint_names)
        if sorted(names) != sorted(self.joint_names):
            raise DataError(
                f"joint columns {', '.join(self.joint_names)} do not match the joints {', '.join(names)}", self.source
            )
        idx = [self.joint_names.index(j) for j in names]
        return Observations(
            self.kind,
            names,
            self.labels,
            self.q[:, idx],
            self.config,
            self.ids,
            self.values,
            self.settings,
            self.source,
            self.lines,
        )


def detect_kind(header: Sequence[str]) -> str | None:
    """The kind of a CSV header: ``pose``/``point`` (pose set), a kind of :data:`KINDS`, or None."""
    cols = [c.strip() for c in header]
    if cols and cols[0] == "pose":
        return "pose" if "qw" in cols else "point"
    if not cols or cols[0] != "config":
        return None
    for kind, (ids, values) in COLUMNS.items():
        if all(c in cols for c in ids + values):
            return kind
    return None


def settings_path(csv_path: str | Path) -> Path:
    """The TOML beside a CSV: same name, ``.toml``."""
    return Path(csv_path).with_suffix(".toml")


# -- settings (TOML) ---------------------------------------------------------------------------


def _num(doc: Mapping[str, Any], key: str, where: str, default: float | None = None) -> float:
    if key not in doc:
        if default is None:
            raise DataError(f"{where}: missing {key!r}")
        return default
    v = doc[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise DataError(f"{where}: {key} must be a finite number, got {v!r}")
    return float(v)


def _vector(value: object, n: int, what: str) -> tuple[float, ...]:
    items = list(value) if isinstance(value, list) else []
    if len(items) != n or not all(not isinstance(x, bool) and isinstance(x, (int, float)) for x in items):
        raise DataError(f"{what} must be a list of {n} numbers, got {value!r}")
    return tuple(float(x) for x in items)


def _mount(doc: Mapping[str, Any], where: str, default: str) -> str:
    mount = doc.get("mount", default)
    if mount not in MOUNTS:
        raise DataError(f"{where}: mount must be one of {', '.join(MOUNTS)}, got {mount!r}")
    return str(mount)


def _camera(name: str, doc: object, where: str) -> Camera:
    if not isinstance(doc, Mapping):
        raise DataError(f"{where}: [camera.{name}] must be a table")
    at = f"{where}: camera {name}"
    K = tuple(_num(doc, k, at) for k in ("fx", "fy", "cx", "cy"))
    dist = tuple(_num(doc, k, at, 0.0) for k in ("k1", "k2", "p1", "p2", "k3"))
    width, height = _num(doc, "width", at), _num(doc, "height", at)
    if K[0] <= 0 or K[1] <= 0 or width < 1 or height < 1:
        raise DataError(f"{at}: fx, fy, width and height must be > 0")
    pose = _vector(doc.get("pose", [0.0] * 6), 6, f"{at}: pose [x, y, z, rx, ry, rz]")
    return Camera(name, K, dist, int(width), int(height), _mount(doc, at, "fixed"), pose)  # type: ignore[arg-type]


def _target(doc: object, where: str) -> TargetGeometry:
    if not isinstance(doc, Mapping):
        raise DataError(f"{where}: [target] must be a table")
    points = doc.get("points")
    if isinstance(points, Mapping) and points:
        ids = tuple(str(k) for k in points)
        xyz = np.array([_vector(points[k], 3, f"{where}: target point {k}") for k in points])
    elif isinstance(doc.get("grid"), Mapping):
        grid = doc["grid"]
        rows, cols = int(_num(grid, "rows", f"{where}: grid")), int(_num(grid, "cols", f"{where}: grid"))
        square = _num(grid, "square", f"{where}: grid")
        ids = tuple(str(k) for k in range(rows * cols))
        xyz = np.array([[square * (k % cols), square * (k // cols), 0.0] for k in range(rows * cols)])
    else:
        raise DataError(
            f"{where}: [target] needs points = {{ id = [x, y, z], ... }} or grid = {{ rows, cols, square }}"
        )
    pose = _vector(doc.get("pose", [0.0] * 6), 6, f"{where}: target pose [x, y, z, rx, ry, rz]")
    return TargetGeometry(ids, xyz, _mount(doc, f"{where}: target", "flange"), pose)


_KEYS = {"kind", "sigma", "probe_radius", "radius", "camera", "target"}


def parse_settings(doc: Mapping[str, Any], kind: str, source: str | None = None) -> KindSettings:
    """Settings of ``kind`` from a TOML document (see ``docs/formats.md``).

    Raises:
        DataError: Unknown keys, a wrong kind, values of the wrong type, pixels without cameras
            or target (each names the file).
    """
    where = source or "settings"
    unknown = sorted(set(doc) - _KEYS)
    if unknown:
        raise DataError(f"{where}: unknown keys {unknown}; allowed: {sorted(_KEYS)}")
    if doc.get("kind", kind) != kind:
        raise DataError(f"{where}: settings of kind {doc['kind']!r} for a {kind} file")
    sigma = _num(doc, "sigma", where, DEFAULT_SIGMA[kind])
    if not sigma > 0:
        raise DataError(f"{where}: sigma must be > 0, got {sigma}")
    probe = _num(doc, "probe_radius", where, 0.0)
    radius = doc.get("radius", {})
    if not isinstance(radius, Mapping):
        raise DataError(f"{where}: [radius] must be a table of sphere id = radius [m]")
    radii = {str(k): _num(radius, k, f"{where}: radius") for k in radius}
    cameras: tuple[Camera, ...] = ()
    target: TargetGeometry | None = None
    if kind == "pixels":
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
    return KindSettings(kind, sigma, probe, radii, cameras, target, source)


def read_settings(path: str | Path, kind: str) -> KindSettings:
    """Read the TOML settings of ``kind`` (defaults when ``path`` does not exist and the kind allows it).

    Raises:
        DataError: Invalid TOML or settings; pixels without a settings file.
    """
    path = Path(path)
    if not path.exists():
        if kind == "pixels":
            raise DataError(f"pixels need their settings (cameras, target) in {path}")
        return KindSettings(kind, DEFAULT_SIGMA[kind])
    try:
        doc = tomllib.loads(read_text(path, "settings file"))
    except tomllib.TOMLDecodeError as exc:
        raise DataError(f"not valid TOML ({exc})", str(path)) from None
    return parse_settings(doc, kind, str(path))


# -- CSV --------------------------------------------------------------------------------------


def _configurations(body: list[tuple[int, list[str]]], joint_idx: list[int], joints: list[str], src: str):
    """Labels, joints per configuration and the configuration of each row (joints must agree)."""
    index: dict[str, int] = {}
    first_line: dict[str, int] = {}
    qs: list[np.ndarray] = []
    config = np.empty(len(body), dtype=int)
    for r, (line, row) in enumerate(body):
        label = row[0].strip()
        if not label:
            raise DataError(f"row {line}, column config: missing configuration label", src)
        q = np.array([parse_number(row[i], line, j, src) for i, j in zip(joint_idx, joints, strict=True)])
        if label not in index:
            index[label] = len(qs)
            first_line[label] = line
            qs.append(q)
        elif not np.array_equal(qs[index[label]], q):
            k = int(np.flatnonzero(qs[index[label]] != q)[0])
            raise DataError(
                f"row {line}, column {joints[k]}: configuration {label} has other joint values than at row "
                f"{first_line[label]} (rows with the same config share one configuration)",
                src,
            )
        config[r] = index[label]
    return tuple(index), np.array(qs), config


def _check_rows(kind: str, ids: tuple[tuple[str, ...], ...], values: np.ndarray, lines, settings, src, minimum) -> None:
    id_cols = COLUMNS[kind][0]
    if kind in MIN_PER_OBJECT and minimum:
        need = MIN_PER_OBJECT[kind]
        for obj in dict.fromkeys(ids[0]):
            rows = [lines[i] for i, x in enumerate(ids[0]) if x == obj]
            if len(rows) < need:
                raise DataError(
                    f"rows {', '.join(map(str, rows))}, column {id_cols[0]}: {kind} {obj} has {len(rows)} "
                    f"observation(s); a {kind} needs at least {need} (configurations spread over it)",
                    src,
                )
    if kind != "pixels":
        return
    target = settings.target
    for i, (cam, tgt) in enumerate(zip(ids[0], ids[1], strict=True)):
        try:
            c = settings.camera(cam)
        except KeyError:
            names = ", ".join(x.name for x in settings.cameras)
            raise DataError(
                f"row {lines[i]}, column camera: unknown camera {cam!r}; {settings.source} defines {names}", src
            ) from None
        if tgt not in target.ids:
            raise DataError(
                f"row {lines[i]}, column target: unknown target point {tgt!r}; the target has points "
                f"{', '.join(target.ids[:10])}{' ...' if len(target.ids) > 10 else ''}",
                src,
            )
        u, v = values[i]
        for col, x, size in (("u", u, c.width), ("v", v, c.height)):
            if not 0.0 <= x < size:
                raise DataError(
                    f"row {lines[i]}, column {col}: {x:g} px is outside the image of camera {cam} "
                    f"(0 <= {col} < {size})",
                    src,
                )


def read_observations(
    path: str | Path,
    settings: KindSettings | str | Path | None = None,
    joint_names: Sequence[str] | None = None,
    minimum: bool = True,
) -> Observations:
    """Read a kind's CSV (and its TOML: given, or beside the CSV).

    Args:
        path: The CSV.
        settings: Its settings, or the TOML's path; default :func:`settings_path`.
        joint_names: The joints wanted, in this order (default: every other column).
        minimum: Require enough observations of each plane and sphere to identify it (off for
            a verification set, whose objects the identification knows).

    Raises:
        DataError: An unknown header, missing ids, a configuration whose joints differ between
            rows, too few observations of a plane or sphere, an unknown camera or target point,
            a pixel outside the image (file, row and column named).
    """
    src = str(path)
    rows = read_csv_rows(path, "measurement file", "a header 'config,<joints>,<kind columns>'")
    header = [c.strip() for c in rows[0][1]]
    kind = detect_kind(header)
    if kind not in COLUMNS:
        shapes = "; ".join(f"{k}: config,<joints>,{','.join(a + b)}" for k, (a, b) in COLUMNS.items())
        raise DataError(f"header {','.join(header)} is no measurement kind ({shapes})", src)
    id_cols, value_cols = COLUMNS[kind]
    if not isinstance(settings, KindSettings):
        settings = read_settings(settings_path(path) if settings is None else Path(settings), kind)
    joints = [c for c in header[1:] if c not in id_cols + value_cols] if joint_names is None else list(joint_names)
    missing = [j for j in joints if j not in header]
    if missing or not joints:
        raise DataError(
            f"missing joint columns {', '.join(missing) or '(none)'}; the file has {', '.join(header)}", src
        )
    body = rows[1:]
    if not body:
        raise DataError("no observations after the header", src)
    for line, row in body:
        if len(row) != len(header):
            raise DataError(f"row {line} has {len(row)} fields, the header has {len(header)}", src)
    labels, q, config = _configurations(body, [header.index(j) for j in joints], joints, src)
    ids = []
    for col in id_cols:
        k = header.index(col)
        column = tuple(row[k].strip() for _, row in body)
        for (line, _), x in zip(body, column, strict=True):
            if not x:
                raise DataError(f"row {line}, column {col}: missing {col} id", src)
        ids.append(column)
    values = np.array(
        [[parse_number(row[header.index(c)], line, c, src) for c in value_cols] for line, row in body]
    ).reshape(len(body), len(value_cols))
    lines = tuple(line for line, _ in body)
    _check_rows(kind, tuple(ids), values, lines, settings, src, minimum)
    return Observations(kind, tuple(joints), labels, q, config, tuple(ids), values, settings, src, lines)


def observations_csv(obs: Observations) -> str:
    """The CSV text of observations (full precision)."""
    id_cols, value_cols = COLUMNS[obs.kind]
    fh = io.StringIO()
    w = csv.writer(fh, lineterminator="\n")
    w.writerow(["config", *obs.joint_names, *id_cols, *value_cols])
    for i, c in enumerate(obs.config):
        ids = [col[i] for col in obs.ids]
        w.writerow([obs.labels[c], *(repr(float(v)) for v in obs.q[c]), *ids, *(repr(float(v)) for v in obs.values[i])])
    return fh.getvalue()


def _toml_list(values: Sequence[float]) -> str:
    return "[" + ", ".join(repr(float(v)) for v in values) + "]"


def settings_toml(settings: KindSettings) -> str:
    """The TOML text of settings (what :func:`parse_settings` reads back)."""
    lines = [f'kind = "{settings.kind}"', f"sigma = {settings.sigma!r}"]
    if settings.probe_radius:
        lines.append(f"probe_radius = {settings.probe_radius!r}")
    if settings.radii:
        lines += ["", "[radius]"] + [f'"{k}" = {v!r}' for k, v in settings.radii.items()]
    for c in settings.cameras:
        lines += ["", f'[camera."{c.name}"]', f'mount = "{c.mount}"']
        lines += [f"{k} = {v!r}" for k, v in zip(("fx", "fy", "cx", "cy"), c.K, strict=True)]
        lines += [f"{k} = {v!r}" for k, v in zip(("k1", "k2", "p1", "p2", "k3"), c.distortion, strict=True)]
        lines += [f"width = {c.width}", f"height = {c.height}", f"pose = {_toml_list(c.pose)}"]
    if settings.target is not None:
        t = settings.target
        lines += ["", "[target]", f'mount = "{t.mount}"', f"pose = {_toml_list(t.pose)}", "", "[target.points]"]
        lines += [f'"{i}" = {_toml_list(p)}' for i, p in zip(t.ids, t.points, strict=True)]
    return "\n".join(lines) + "\n"


def read_measurement(path: str | Path, joint_names: Sequence[str] | None = None, minimum: bool = True):
    """A pose set or a kind's observations (:func:`read_observations`), told apart by the header (:func:`detect_kind`).

    Raises:
        DataError: A header that is neither (the expected shapes are listed).
    """
    from pincal.kinds.pose_set import read_pose_set

    rows = read_csv_rows(path, "measurement file", "a header 'pose,...' or 'config,<joints>,<kind columns>'")
    kind = detect_kind(rows[0][1])
    if kind in ("pose", "point"):
        return read_pose_set(path, joint_names)
    return read_observations(path, None, joint_names, minimum)
