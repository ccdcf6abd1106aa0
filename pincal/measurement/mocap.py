"""Motion-capture exports of static postures (FIGAROH's TIAGo layout) -> pose sets.

Input columns: ``x1,y1,z1 ... xK,yK,zK`` -- K points of one rigid body [m] in a mocap frame
fixed to the robot's base -- then joint columns named as in the URDF (``torso_lift_joint`` [m],
``arm_1_joint`` ... [rad]); ``marker_std_mm``, where the file has it, is each posture's marker
noise (standard deviation of one coordinate [mm]); other columns (timing, ``shipped_row``) are
ignored.

With ``marker_std_mm`` and ``noise`` (``import-mocap --marker-noise``) the pose set carries each
posture's covariance (``docs/formats.md``):
``std^2 I`` for one point; for the full pose, the Kabsch fit of the body's points at that noise
(:func:`pincal.measurement.noise.tool_covariance`), position in the mocap frame, rotation in the body's.

* One point (``points=(1,)``): a position-only pose set, the point's position.
* All points: the full pose of the body. The body's point coordinates are the generalised
  Procrustes mean over all postures (each posture registered onto the current mean by Kabsch,
  three passes); its frame is defined by the points alone -- origin at the first point, x
  towards the second, z normal to the plane of the first three (right-handed) -- so that two
  exports of the same body (two days, two sessions) give the same frame, up to the markers'
  noise. Each posture's pose is the registration of that mean onto its points. Position stays
  the first point, so point errors remain comparable.

Postures whose inter-point distances depart from the median body by more than ``rigid_tol``
are reported by row: the points do not form a rigid body there.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pincal.exceptions import DataError
from pincal.geometry.rigid import kabsch, matrix_to_quat
from pincal.io.display import html_repr, short_repr
from pincal.io.text import freeze_field, parse_number, read_csv_rows
from pincal.kinds.pose_set import PoseSet
from pincal.measurement.noise import tool_covariance

IGNORED = {"t_start_robot", "t_end_robot", "marker_std_mm", "shipped_row", "pose", "time_s"}
RIGID_TOL = 0.005  # [m]


@dataclass(frozen=True, eq=False)
class MocapPostures:
    """Static postures from a mocap export.

    Attributes:
        points: Point positions, shape ``(n, K, 3)`` [m].
        joints: Joint column names.
        q: Joint values, shape ``(n, n_joints)``.
        source: File read.
        lines: The file's line number of each posture (for messages).
        std: Each posture's marker noise per coordinate [m] (``marker_std_mm``), or None.
    """

    __repr__ = short_repr
    _repr_html_ = html_repr

    points: np.ndarray
    joints: tuple[str, ...]
    q: np.ndarray
    source: str | None = None
    lines: tuple[int, ...] = ()
    std: np.ndarray | None = None

    def __post_init__(self) -> None:
        freeze_field(self, "points", float)
        freeze_field(self, "q", float)
        if not self.lines:
            object.__setattr__(self, "lines", tuple(range(2, 2 + len(self.q))))


def read_mocap_csv(path: str | Path) -> MocapPostures:
    """Read a mocap export.

    Raises:
        DataError: Missing file, no point columns, incomplete x/y/z triples, NaN values (row
            and column named).
    """
    src = str(path)
    rows = read_csv_rows(path, "mocap file", "a header x1,y1,z1,...,<joints>")
    if len(rows) < 2:
        raise DataError("expected a header and at least one posture", src)
    header = [c.strip() for c in rows[0][1]]
    twice = sorted({c for c in header if header.count(c) > 1})
    if twice:  # (the last one would be read silently)
        cols = [i + 1 for i, c in enumerate(header) if c == twice[0]]
        raise DataError(
            f"column {twice[0]} appears {len(cols)} times in the header (columns {', '.join(map(str, cols))}); "
            "each point coordinate and joint needs one column",
            src,
        )
    idx = {c: i for i, c in enumerate(header)}
    ks = sorted({int(m.group(1)) for c in header if (m := re.fullmatch(r"[xyz](\d+)", c))})
    if not ks:
        raise DataError("no point columns x1,y1,z1,...", src)
    for k in ks:
        missing = [f"{a}{k}" for a in "xyz" if f"{a}{k}" not in idx]
        if missing:
            raise DataError(f"point {k} lacks columns {', '.join(missing)}", src)
    point_cols = [f"{a}{k}" for k in ks for a in "xyz"]
    joints = [c for c in header if c not in point_cols and c not in IGNORED]
    if not joints:
        raise DataError("no joint columns", src)
    values = np.empty((len(rows) - 1, len(point_cols) + len(joints)))
    for r, (line, row) in enumerate(rows[1:]):
        for j, c in enumerate(point_cols + joints):
            text = row[idx[c]] if idx[c] < len(row) else ""
            values[r, j] = parse_number(text, line, c, src)
    pts = values[:, : len(point_cols)].reshape(-1, len(ks), 3)
    lines = tuple(line for line, _ in rows[1:])
    return MocapPostures(pts, tuple(joints), values[:, len(point_cols) :], src, lines, _std(rows, idx, src))


def _std(rows: list, idx: dict[str, int], src: str) -> np.ndarray | None:
    """``marker_std_mm`` of each row in metres, or None without the column (row named if not > 0)."""
    if "marker_std_mm" not in idx:
        return None
    i = idx["marker_std_mm"]
    out = np.empty(len(rows) - 1)
    for r, (line, row) in enumerate(rows[1:]):
        v = parse_number(row[i] if i < len(row) else "", line, "marker_std_mm", src)
        if not 1e-4 <= v < 50:
            raise DataError(
                f"row {line}, column marker_std_mm: {v:g} is not a marker noise in [0.0001, 50) mm (metres?)", src
            )
        out[r] = v * 1e-3
    return out


def check_rigid(m: MocapPostures, tol: float = RIGID_TOL) -> None:
    """Raise DataError naming the rows whose inter-point distances break rigidity by > ``tol``."""
    K = m.points.shape[1]
    if K < 2:
        return
    iu = np.triu_indices(K, 1)
    d = np.linalg.norm(m.points[:, :, None, :] - m.points[:, None, :, :], axis=3)[:, iu[0], iu[1]]
    dev = np.abs(d - np.median(d, axis=0)).max(axis=1)
    bad = np.flatnonzero(dev > tol)
    if bad.size:
        rows = ", ".join(f"{m.lines[i]} ({dev[i] * 1e3:.1f} mm)" for i in bad[:10])
        raise DataError(
            f"the points do not form a rigid body in rows {rows}"
            f"{' ...' if bad.size > 10 else ''}: inter-point distances differ from the "
            f"median body by more than {tol * 1e3:.1f} mm",
            m.source,
        )


def body_template(points: np.ndarray, passes: int = 3) -> np.ndarray:
    """Point coordinates in the body frame (see the module docstring), shape ``(K, 3)`` [m].

    Raises:
        DataError: The first three points are (nearly) collinear: they define no frame.
    """
    template = points[0] - points[0, 0]
    for _ in range(passes):
        local = []
        for P in points:
            T_mocap_body, _ = kabsch(template, P)
            local.append((P - T_mocap_body.translation) @ T_mocap_body.rotation)
        template = np.mean(local, axis=0)
    return _canonical(template)


def _canonical(template: np.ndarray) -> np.ndarray:
    """``template`` in the frame of its points: origin p1, x to p2, z normal to (p1, p2, p3)."""
    d = template - template[0]
    x = d[1] / np.linalg.norm(d[1])
    z = np.cross(x, d[2])
    if np.linalg.norm(z) < 1e-6 * np.linalg.norm(d[2]) or np.linalg.norm(d[2]) == 0:
        raise DataError("the first three points are collinear: they define no body frame")
    z /= np.linalg.norm(z)
    R_body_template = np.stack([x, np.cross(z, x), z])  # rows: the body axes in template coordinates
    return d @ R_body_template.T


def to_pose_set(m: MocapPostures, points: tuple[int, ...] = (1,), prefix: str = "m", noise: bool = False) -> PoseSet:
    """Pose set (position-only for one point, full pose for all points); see the module doc.

    With ``noise`` and the export's ``marker_std_mm``, each posture's covariance (module doc).

    Raises:
        DataError: Unknown point numbers, or 2 points (a pose needs 1 or at least 3).
    """
    K = m.points.shape[1]
    if any(p < 1 or p > K for p in points):
        raise DataError(f"points {points} not in 1..{K}", m.source)
    labels = tuple(f"{prefix}{i + 1:03d}" for i in range(len(m.q)))
    what = f"marker_std_mm of {Path(m.source).name if m.source else 'the export'}"
    if len(points) == 1:
        poses = PoseSet(m.joints, labels, m.q, m.points[:, points[0] - 1], None, m.source)
        if m.std is None or not noise:
            return poses
        return poses.with_covariance(m.std[:, None, None] ** 2 * np.eye(3), what)
    if len(points) < 3:
        raise DataError("a full pose needs at least 3 points (or use one point)", m.source)
    sel = m.points[:, [p - 1 for p in points]]
    if points[0] != 1:
        raise DataError("the body frame's origin is point 1: list it first", m.source)
    template = body_template(sel)
    P, Q = [], []
    for X in sel:
        T_mocap_body, _ = kabsch(template, X)
        P.append(T_mocap_body.translation)
        Q.append(matrix_to_quat(T_mocap_body.rotation[None])[0])
    poses = PoseSet(m.joints, labels, m.q, np.array(P), np.array(Q), m.source)
    if m.std is None or not noise:
        return poses
    # the body's Kabsch fit at each posture's noise: position of point 1 (the origin) in the mocap
    # frame, rotation in the body frame (a tool's covariance, constant in the body frame)
    unit = tool_covariance(template, 1.0)
    A = np.zeros((len(P), 6, 6))
    A[:, :3, :3] = poses.rotation
    A[:, 3:, 3:] = np.eye(3)
    cov = m.std[:, None, None] ** 2 * (A @ unit @ np.transpose(A, (0, 2, 1)))
    return poses.with_covariance(cov, what)


def import_mocap(path: str | Path, points: tuple[int, ...] = (1,)) -> PoseSet:
    """A pose set from a motion-capture postures CSV (FIGAROH's TIAGo layout): ``pincal import-mocap``.

    Args:
        path: The CSV (``x1,y1,z1,...,<joints>,...``).
        points: ``(1,)``: point 1 only, a position-only set; ``(1, 2, 3, 4)``: the rigid body of the
            four points, a full pose whose origin is point 1.

    Raises:
        DataError: An unreadable file, points that stop being a rigid body (rows named).
    """
    postures = read_mocap_csv(path)
    check_rigid(postures)
    return to_pose_set(postures, tuple(points))
