"""Cartesian targets of the measured frame: the targets CSV of ``pincal compensate --poses``.

CSV (DESIGN, "Compensation"): ``config,x,y,z[,qx,qy,qz,qw]`` -- one row per target, in program
order: the pose ``T_ref_ee`` the measured frame should take in the measurement frame ``ref``,
position [m], unit quaternion scalar-last; without the quaternion columns the targets are
positions only. Optional joint columns (any other column, named after the robot's joints)
give a configuration near which to look for each target (the branch the program uses, as a
controller's configuration flags would); a pose set is accepted as it is (its ``pose`` column
is the label, its joint readings are such starting configurations).
"""

from __future__ import annotations

import io
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pincal.exceptions import DataError
from pincal.geometry.rigid import quat_to_matrix
from pincal.io.text import CsvWriter, freeze_field, read_csv_rows
from pincal.kinds.pose_set import POSE_COLUMNS, QUAT_NORM_TOL, PoseSet
from pincal.kinds.validation import check_numbers
from pincal.model.configurations import read_configurations

#: Label columns a targets reader accepts: its own, and a pose set's.
TARGET_LABELS = ("config", "pose")


@dataclass(frozen=True, eq=False)
class TargetSet:
    """Labelled target poses (or positions) of the measured frame in ``ref``.

    Attributes:
        labels: One label per target.
        position: Target positions ``p_ref_ee``, shape ``(n, 3)`` [m], read-only.
        quaternion: Target orientations ``(qx, qy, qz, qw)``, unit, shape ``(n, 4)``, or None
            for position-only targets.
        joint_names: Joints of the optional starting configurations (empty: none given).
        seeds: Starting configurations, shape ``(n, len(joint_names))`` [rad or m], or None.
        source: File read, if any.
    """

    labels: tuple[str, ...]
    position: np.ndarray
    quaternion: np.ndarray | None = None
    joint_names: tuple[str, ...] = ()
    seeds: np.ndarray | None = None
    source: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "labels", tuple(str(x) for x in self.labels))
        object.__setattr__(self, "joint_names", tuple(self.joint_names))
        n = len(self.labels)
        shapes = {"position": (n, 3), "quaternion": (n, 4), "seeds": (n, len(self.joint_names))}
        for name, shape in shapes.items():
            value = getattr(self, name)
            if value is None:
                continue
            arr = np.asarray(value, dtype=float)
            if arr.shape != shape:
                raise DataError(f"target {name}s have shape {arr.shape}, expected {shape}", self.source)
            if not np.isfinite(arr).all():
                bad = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
                raise DataError(f"target {self.labels[bad]}: non-finite {name}", self.source)
            if name == "quaternion":
                norms = np.linalg.norm(arr, axis=1)
                far = np.flatnonzero(np.abs(norms - 1.0) > QUAT_NORM_TOL)
                if far.size:
                    raise DataError(
                        f"target {self.labels[far[0]]}: quaternion norm {norms[far[0]]:.6f} is far from 1", self.source
                    )
                arr = arr / norms[:, None]
            object.__setattr__(self, name, arr)
            freeze_field(self, name)
        if (self.seeds is None) != (not self.joint_names):
            raise DataError("starting configurations need their joint names (and joint names their values)")

    def __len__(self) -> int:
        return len(self.labels)

    def __repr__(self) -> str:
        kind = "positions" if self.position_only else "poses"
        return f"TargetSet({len(self)} target {kind}, source={self.source!r})"

    @classmethod
    def from_pose_set(cls, poses: PoseSet) -> TargetSet:
        """The measured poses of a pose set as targets, its joint readings as their starts."""
        return cls(poses.labels, poses.position, poses.quaternion, poses.joint_names, poses.q, poses.source)

    @property
    def position_only(self) -> bool:
        """True when the targets have no orientations."""
        return self.quaternion is None

    @property
    def rotation(self) -> np.ndarray | None:
        """Target rotations ``R_ref_ee``, shape ``(n, 3, 3)``, or None (positions only)."""
        return None if self.quaternion is None else quat_to_matrix(self.quaternion)


def _target_columns(header: list[str], src: str) -> tuple[tuple[str, ...], list[str]]:
    """Pose columns and joint columns of a targets header."""
    if not header or header[0] not in TARGET_LABELS:
        raise DataError(f"first column must be 'config' (or a pose set's 'pose'), got {header[0]!r}", src)
    oriented = any(c in header for c in POSE_COLUMNS[3:])
    wanted = POSE_COLUMNS if oriented else POSE_COLUMNS[:3]
    missing = [c for c in wanted if c not in header]
    if missing:
        raise DataError(
            f"missing columns {', '.join(missing)}: expected config,x,y,z (positions) or config,x,y,z,qx,qy,qz,qw", src
        )
    return wanted, [c for c in header[1:] if c not in wanted]


def read_targets(path: str | Path) -> TargetSet:
    """Read a targets CSV (or a pose set).

    The rows are read by :func:`pincal.model.configurations.read_configurations` (labels, numbers,
    field counts), with the pose columns first and the joint columns after them.

    Raises:
        DataError: Missing or empty file, no label column, missing pose columns (an incomplete
            quaternion included), duplicated columns or labels, non-numeric or non-finite values
            (row and column named), quaternions far from unit norm, absurd numbers and positions
            that look like millimetres (:func:`pincal.kinds.validation.check_numbers`).
    """
    src = str(path)
    rows = read_csv_rows(path, "targets file", "a header 'config,x,y,z[,qx,qy,qz,qw]'")
    header = [c.strip() for c in rows[0][1]]
    pose_columns, joints = _target_columns(header, src)
    dup = sorted(c for c, k in Counter(header).items() if k > 1)
    if dup:
        raise DataError(f"duplicated columns {', '.join(dup)}", src)
    if len(rows) < 2:
        raise DataError("no targets after the header", src)
    table = read_configurations(path, [*pose_columns, *joints])
    values, k = table.q, len(pose_columns)
    # targets in millimetres would be "unreachable" or "at a joint limit": said as what they are,
    # as a pose set's (pincal.kinds.validation)
    lines = [line for line, _ in rows[1:]]
    check_numbers(values[:, k:], joints, lines, values[:, :3], POSE_COLUMNS[:3], lines, src)
    if k == 7:
        norms = np.linalg.norm(values[:, 3:7], axis=1)
        far = np.flatnonzero(np.abs(norms - 1.0) > QUAT_NORM_TOL)
        if far.size:
            raise DataError(
                f"row {rows[1 + far[0]][0]}: quaternion norm {norms[far[0]]:.6f} is far from 1 (a unit quaternion is)",
                src,
            )
    return TargetSet(
        table.labels,
        values[:, :3],
        values[:, 3:7] if k == 7 else None,
        tuple(joints),
        values[:, k:] if joints else None,
        src,
    )


def targets_csv(targets: TargetSet) -> str:
    """The CSV text of a target set (full precision; starting configurations after the pose)."""
    columns = POSE_COLUMNS[:3] if targets.quaternion is None else POSE_COLUMNS
    fh = io.StringIO()
    w = CsvWriter(fh)
    w.writerow(["config", *columns, *targets.joint_names])
    for i, label in enumerate(targets.labels):
        values = list(targets.position[i])
        if targets.quaternion is not None:
            values += list(targets.quaternion[i])
        if targets.seeds is not None:
            values += list(targets.seeds[i])
        w.writerow([label, *(repr(float(v)) for v in values)])
    return fh.getvalue()
