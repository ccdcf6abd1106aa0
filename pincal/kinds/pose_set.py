"""Pose sets: joint readings with measured poses (or points), and their CSV form.

CSV contract (``DESIGN.md``): ``pose,<independent joints in model order>,x,y,z,qx,qy,qz,qw`` --
joints [rad or m] after joint-level calibration; the measured pose ``T_ref_ee`` of the tool
frame in the measurement reference frame, position [m], unit quaternion scalar-last. A
position-only pose set has ``x,y,z`` and no quaternion columns.

Optional covariance columns (``docs/formats.md``): the measurement's covariance in the
residual's own frames and SI units, the upper triangle of the 6x6 (3x3 for points) matrix
over ``px py pz`` (position error in ``ref`` [m]) and ``rx ry rz`` (rotation error in ``ee``
[rad]), named ``cov_<a>_<b>`` (``cov_px_px, cov_px_py, ..., cov_rz_rz``): all or none.
"""

from __future__ import annotations

import io
import logging
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path

import numpy as np
import pinocchio as pin

from pincal.exceptions import DataError, UsageError
from pincal.geometry.rigid import matrix_to_quat, quat_to_matrix
from pincal.io.text import CsvWriter, parse_number, read_csv_rows, read_numeric_table
from pincal.io.transaction import write_file
from pincal.kinds.validation import check_numbers, repeats
from pincal.model.calibration_model import CalibrationModel

log = logging.getLogger("pincal")

POSE_COLUMNS = ("x", "y", "z", "qx", "qy", "qz", "qw")
#: Quaternions whose norm is off by more than this are rejected; less, renormalised.
QUAT_NORM_TOL = 1e-2
#: Pose sets at least this large report reading progress at INFO (smaller ones at DEBUG).
PROGRESS_POSES = 20_000
#: The residual's components, in order: position error in ref [m], rotation error in ee [rad].
COV_AXES = ("px", "py", "pz", "rx", "ry", "rz")


#: Largest position noise a pose's covariance may state [m] (standard deviation in the worst
#: direction): above, it is a variance in mm^2 (a 0.1 mm noise written 0.01), not a tracker's.
MAX_POSITION_STD = 0.05
#: Smallest variance a pose's covariance may state in any direction [m^2, rad^2]: (1 nm)^2, (1 nrad)^2.
MIN_VARIANCE = 1e-18


def covariance_columns(k: int) -> tuple[str, ...]:
    """The covariance column names of a ``k``-row residual (6: poses, 3: points), upper triangle, row by row."""
    return tuple(f"cov_{COV_AXES[i]}_{COV_AXES[j]}" for i in range(k) for j in range(i, k))


@dataclass(frozen=True, eq=False)
class PoseSet:
    """Measured poses.

    Attributes:
        joint_names: Joint column names, in model order.
        labels: One label per pose (the ``pose`` column).
        q: Joint readings, shape ``(m, n_joints)`` [rad or m].
        position: Measured positions ``p_ref_ee``, shape ``(m, 3)`` [m].
        quaternion: Measured orientations ``(qx, qy, qz, qw)``, shape ``(m, 4)``, or ``None``
            for a position-only set.
        source: File the set was read from, if any.
        lines: The file's line number of each pose (empty when not read from a file).
        covariance: The covariance of each pose's residual ``[p_meas - p_pred (ref),
            log3(R_pred^T R_meas) (ee)]``, shape ``(m, 6, 6)`` (``(m, 3, 3)`` for points)
            [m^2, m rad, rad^2], or ``None`` (the noise model is then the calibration's).
        noise: Where ``covariance`` comes from (a file's columns, a tracker's marker noise
            through the tools), for reports.
    """

    joint_names: tuple[str, ...]
    labels: tuple[str, ...]
    q: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray | None = None
    source: str | None = None
    lines: tuple[int, ...] = ()
    covariance: np.ndarray | None = None
    noise: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "joint_names", tuple(self.joint_names))
        object.__setattr__(self, "labels", tuple(map(str, self.labels)))  # (map: C loops, 1M labels in 0.05 s)
        object.__setattr__(self, "lines", tuple(map(int, self.lines)))
        if self.lines and len(self.lines) != len(self.labels):
            raise DataError(f"{len(self.lines)} line numbers for {len(self.labels)} poses", self.source)
        m, nj = len(self.labels), len(self.joint_names)
        q = _array(self.q, (m, nj), "joint readings", self.source)
        p = _array(self.position, (m, 3), "positions", self.source)
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "position", p)
        checks = [("joint", q), ("position", p)]
        if self.quaternion is not None:
            quat = _array(self.quaternion, (m, 4), "quaternions", self.source)
            checks.append(("quaternion", quat))
            with np.errstate(over="ignore"):  # absurd values: an inf norm, refused below
                norms = np.linalg.norm(quat, axis=1)
            zero = np.flatnonzero(np.isfinite(norms) & (norms < 0.5))
            if zero.size:
                raise DataError(
                    f"quaternions of norm {norms[zero[0]]:.3g} (not rotations) in poses "
                    f"{', '.join(self.labels[i] for i in zero[:10])}",
                    self.source,
                )
            if np.any(np.abs(norms - 1.0) > 1e-9):
                quat = quat / norms[:, None]
            quat.setflags(write=False)
            object.__setattr__(self, "quaternion", quat)
        for name, arr in checks:
            bad = np.flatnonzero(~np.all(np.isfinite(arr), axis=1))
            if bad.size:
                raise DataError(
                    f"non-finite {name} values in poses {', '.join(self.labels[i] for i in bad[:10])}",
                    self.source,
                )
        if self.covariance is not None:
            object.__setattr__(self, "covariance", _covariance(self.covariance, self))

    def __len__(self) -> int:
        return len(self.labels)

    def __repr__(self) -> str:
        joints = ", ".join(self.joint_names[:8]) + (", ..." if len(self.joint_names) > 8 else "")
        kind = "points" if self.quaternion is None else "poses"
        return f"PoseSet({len(self)} {kind}, joints [{joints}], source={self.source!r})"

    @property
    def position_only(self) -> bool:
        """True when the set has no orientations."""
        return self.quaternion is None

    @property
    def kind(self) -> str:
        """``point`` for a position-only set, ``pose`` otherwise."""
        return "point" if self.quaternion is None else "pose"

    @property
    def configurations(self) -> int:
        """Number of configurations (one per pose)."""
        return len(self.labels)

    def of_configurations(self, keep: np.ndarray) -> PoseSet:
        """The poses of the configurations ``keep`` (:meth:`subset`)."""
        return self.subset(keep)

    @cached_property
    def rotation(self) -> np.ndarray:
        """Measured rotations ``R_ref_ee``, shape ``(m, 3, 3)`` (read-only).

        Converted from the quaternions once: every evaluation of a calibration reads them.
        """
        if self.quaternion is None:
            raise DataError("this pose set is position-only: it has no orientations", self.source)
        R = quat_to_matrix(self.quaternion)
        R.setflags(write=False)
        return R

    @cached_property
    def _duplicates(self) -> tuple[tuple[str, str], ...]:
        # found once: a set is checked by every calibration that uses it (its arrays are read-only)
        return _find_duplicates(self)

    def where(self, i: int) -> str:
        """Pose ``i`` for messages: its label and, when read from a file, its row."""
        row = f" (row {self.lines[i]})" if self.lines else ""
        return f"pose {self.labels[i]!r}{row}"

    def subset(self, indices: Sequence[int] | np.ndarray) -> PoseSet:
        """The poses at ``indices``."""
        idx = np.asarray(indices, dtype=int)
        return PoseSet(
            self.joint_names,
            tuple(self.labels[i] for i in idx),
            self.q[idx],
            self.position[idx],
            None if self.quaternion is None else self.quaternion[idx],
            self.source,
            tuple(self.lines[i] for i in idx) if self.lines else (),
            None if self.covariance is None else self.covariance[idx],
            self.noise,
        )

    def with_covariance(self, covariance: np.ndarray | None, noise: str = "") -> PoseSet:
        """The same poses with ``covariance`` (``(m, k, k)``, see the class; None: none) from ``noise``."""
        return replace(self, covariance=covariance, noise=noise if covariance is not None else "")

    def reordered(self, joint_names: Sequence[str]) -> PoseSet:
        """The same poses with the joint columns in the order ``joint_names`` (a permutation).

        Raises:
            DataError: ``joint_names`` is not a permutation of this set's joints.
        """
        names = tuple(joint_names)
        if sorted(names) != sorted(self.joint_names):
            raise DataError(
                f"joint columns {', '.join(self.joint_names)} do not match the joints {', '.join(names)}",
                self.source,
            )
        idx = [self.joint_names.index(j) for j in names]
        return replace(self, joint_names=names, q=self.q[:, idx])


def _covariance(value: object, poses: PoseSet) -> np.ndarray:
    """``value`` checked as one symmetric positive-definite ``(k, k)`` matrix per pose (read-only)."""
    m, k = len(poses.labels), 3 if poses.quaternion is None else 6
    try:
        C = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise DataError("covariances are not numbers", poses.source) from None
    if C.shape != (m, k, k):
        raise DataError(f"covariances have shape {C.shape}, expected {(m, k, k)}", poses.source)
    bad = np.flatnonzero(~np.isfinite(C).reshape(m, -1).all(axis=1))
    if bad.size:
        raise DataError(f"non-finite covariance in {poses.where(int(bad[0]))}", poses.source)
    scale = np.abs(C).reshape(m, -1).max(axis=1)
    asym = np.abs(C - np.transpose(C, (0, 2, 1))).reshape(m, -1).max(axis=1)
    bad = np.flatnonzero(asym > 1e-9 * np.maximum(scale, 1e-300))
    if bad.size:
        raise DataError(f"the covariance of {poses.where(int(bad[0]))} is not symmetric", poses.source)
    C = 0.5 * (C + np.transpose(C, (0, 2, 1)))
    eig = np.linalg.eigvalsh(C)
    bad = np.flatnonzero(~(eig[:, 0] > 1e-12 * np.maximum(eig[:, -1], 1e-300)))
    if bad.size:
        i = int(bad[0])
        raise DataError(
            f"the covariance of {poses.where(i)} is not positive definite (smallest eigenvalue "
            f"{eig[i, 0]:.3g}, largest {eig[i, -1]:.3g}); a covariance is in m^2, m rad and rad^2 "
            "and every direction has some noise",
            poses.source,
        )
    tiny = np.flatnonzero(eig[:, 0] < MIN_VARIANCE)
    if tiny.size:
        i = int(tiny[0])
        raise DataError(
            f"the covariance of {poses.where(i)} states a noise of {np.sqrt(max(eig[i, 0], 0.0)):.3g} (m or rad) in "
            f"some direction, below {np.sqrt(MIN_VARIANCE):.0e}: no tracker measures that well; a covariance is in "
            "m^2, m rad and rad^2 (mm^2 would be a million times too large, not too small)",
            poses.source,
        )
    C.setflags(write=False)
    return C


def _array(value: object, shape: tuple[int, int], what: str, source: str | None) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise DataError(f"{what} are not numbers", source) from None
    if arr.shape != shape:
        raise DataError(f"{what} have shape {arr.shape}, expected {shape}", source)
    arr.setflags(write=False)
    return arr


def _parse_fast(body: list[list[str]], columns: list[int], width: int) -> np.ndarray | None:
    """The numbers of ``columns`` of every row in one numpy conversion, or None if any is bad."""
    if any(len(row) != width for row in body):
        return None
    try:
        # one flat list converts faster than a nested one
        values = np.array([row[i] for row in body for i in columns], dtype=float).reshape(len(body), len(columns))
    except ValueError:
        return None
    return values if np.isfinite(values).all() else None


def _columns(
    header: list[str], joint_names: Sequence[str] | None, src: str
) -> tuple[list[str], tuple[str, ...], tuple[str, ...]]:
    """Joint columns (in model order when ``joint_names`` is given), pose and covariance columns of a header."""
    if not header or header[0] != "pose":
        raise DataError(f"first column must be 'pose', got {header[0] if header else ''!r}", src)
    dup = sorted(c for c, n in Counter(header).items() if n > 1)
    if dup:
        raise DataError(f"duplicated columns {', '.join(dup)}", src)
    has_quat = all(c in header for c in POSE_COLUMNS[3:])
    if any(c in header for c in POSE_COLUMNS[3:]) and not has_quat:
        missing = [c for c in POSE_COLUMNS[3:] if c not in header]
        raise DataError(f"incomplete quaternion: missing columns {', '.join(missing)}", src)
    pose_cols = POSE_COLUMNS if has_quat else POSE_COLUMNS[:3]
    missing = [c for c in pose_cols[:3] if c not in header]
    if missing:
        raise DataError(f"missing columns {', '.join(missing)}", src)
    k = 6 if has_quat else 3
    cov_given = [c for c in header[1:] if c.startswith("cov_")]
    cov_cols = covariance_columns(k) if cov_given else ()
    if cov_given and sorted(cov_given) != sorted(cov_cols):
        unknown = sorted(set(cov_given) - set(cov_cols))
        absent = [c for c in cov_cols if c not in cov_given]
        raise DataError(
            f"covariance columns are all or none: the {len(cov_cols)} columns of a "
            f"{'pose' if has_quat else 'point'} set's residual ({cov_cols[0]} .. {cov_cols[-1]}, see docs/formats.md)"
            + (f"; unknown {', '.join(unknown[:6])}" if unknown else "")
            + (f"; missing {', '.join(absent[:6])}" + (" ..." if len(absent) > 6 else "") if absent else ""),
            src,
        )
    file_joints = [c for c in header[1:] if c not in pose_cols and c not in cov_cols]
    if joint_names is not None:
        expected = list(joint_names)
        if sorted(file_joints) != sorted(expected):
            raise DataError(
                f"joint columns {', '.join(file_joints) or '(none)'} do not match the robot's "
                f"independent joints {', '.join(expected)}",
                src,
            )
        file_joints = expected
    if not file_joints:
        raise DataError("no joint columns", src)
    return file_joints, pose_cols, cov_cols


def _read_precisely(
    path: str | Path, joint_names: Sequence[str] | None, src: str
) -> tuple[list[str], np.ndarray, list[str], np.ndarray, list[str], tuple[str, ...], tuple[str, ...], int]:
    """The pose set cell by cell: the first bad row and column named (``read_pose_set``'s slow path)."""
    rows = read_csv_rows(path, "pose set", "a header 'pose,<joints>,x,y,z[,qx,qy,qz,qw]'")
    level = logging.INFO if len(rows) > PROGRESS_POSES else logging.DEBUG
    log.log(level, "reading %d poses from %s ...", len(rows) - 1, src)
    header = [c.strip() for c in rows[0][1]]
    file_joints, pose_cols, cov_cols = _columns(header, joint_names, src)
    col = {c: i for i, c in enumerate(header)}
    body = rows[1:]
    if not body:
        raise DataError("no poses: the file has a header only", src)
    names = file_joints + list(pose_cols) + list(cov_cols)
    lines = np.array([line for line, _ in body])
    values = _parse_fast([row for _, row in body], [col[name] for name in names], len(header))
    if values is None:
        # the cell-by-cell parse finds the first bad row and column and says what is wrong
        values = np.empty((len(body), len(names)))
        for r, (line, row) in enumerate(body):
            if len(row) != len(header):
                raise DataError(f"row {line} has {len(row)} fields, the header has {len(header)}", src)
            for k, name in enumerate(names):
                if name.startswith("cov_") and not row[col[name]].strip():
                    raise DataError(
                        f"row {line}, column {name}: empty; the covariance columns are all or none, and when a file "
                        "has them every row fills them (drop the columns to weigh every pose alike)",
                        src,
                    )
                values[r, k] = parse_number(row[col[name]], line, name, src)
    labels = [row[0].strip() or str(r + 1) for r, (_, row) in enumerate(body)]
    return header, lines, labels, values, file_joints, pose_cols, cov_cols, level


def read_pose_set(path: str | Path, joint_names: Sequence[str] | None = None) -> PoseSet:
    """Read a pose-set CSV.

    Args:
        path: CSV file.
        joint_names: Expected joint columns in model order; when given, the file must have
            exactly these (in any order) and the result is in this order.

    Raises:
        DataError: Missing file, missing or unknown columns, non-numeric, NaN or infinite
            values, quaternions far from unit norm (each names the file, row and column; rows
            are the file's line numbers).
    """
    src = str(path)
    t0 = time.perf_counter()
    fast = read_numeric_table(path, "pose set")
    if fast is not None:  # one vectorised pass; the precise reader below explains a file it refuses
        level = logging.INFO if len(fast.lines) >= PROGRESS_POSES else logging.DEBUG
        log.log(level, "reading %d poses from %s ...", len(fast.lines), src)
        header = fast.header
        file_joints, pose_cols, cov_cols = _columns(header, joint_names, src)
        names = file_joints + list(pose_cols) + list(cov_cols)
        col = {c: i - 1 for i, c in enumerate(header)}  # the numbers start after the label
        values = fast.values[:, [col[name] for name in names]]
        lines = fast.lines
        labels = [t[0] or str(r + 1) for r, t in enumerate(fast.text)]
    else:
        header, lines, labels, values, file_joints, pose_cols, cov_cols, level = _read_precisely(path, joint_names, src)
    has_quat = len(pose_cols) == len(POSE_COLUMNS)
    # Counter, not labels.count: the latter made reading 200k poses take ten minutes
    dup_labels = sorted(x for x, k in Counter(labels).items() if k > 1)
    if dup_labels:
        raise DataError(f"duplicated pose labels {', '.join(dup_labels[:10])}", src)
    nj = len(file_joints)
    quat = None
    if has_quat:
        quat = values[:, nj + 3 : nj + 7]
        with np.errstate(over="ignore"):  # absurd values: an inf norm, refused as far from 1
            norms = np.linalg.norm(quat, axis=1)
        far = np.flatnonzero(np.abs(norms - 1.0) > QUAT_NORM_TOL)
        if far.size:
            i = far[0]
            raise DataError(
                f"row {lines[i]}: quaternion norm {norms[i]:.6f} is far from 1 "
                f"({far.size} row(s) off by more than {QUAT_NORM_TOL})",
                src,
            )
        off = np.flatnonzero(np.abs(norms - 1.0) > 1e-6)
        if off.size:
            log.warning(
                "%s: %d quaternion(s) slightly off unit norm renormalised (largest deviation %.2e, row %d)",
                src,
                off.size,
                np.abs(norms - 1).max(),
                lines[off[0]],
            )
    _check_plausible(values[:, :nj], values[:, nj : nj + 3], file_joints, lines, src)
    cov = None
    if cov_cols:
        k = 6 if has_quat else 3
        cov = _covariance_of(values[:, nj + len(pose_cols) :], k, lines, src)
    poses = PoseSet(
        tuple(file_joints),
        tuple(labels),
        values[:, :nj],
        values[:, nj : nj + 3],
        quat,
        src,
        tuple(lines.tolist()),
        cov,
        f"covariance columns of {Path(src).name}" if cov is not None else "",
    )
    log.log(level, "      read %d poses in %.1f s", len(poses), time.perf_counter() - t0)
    return poses


def _check_plausible(q: np.ndarray, p: np.ndarray, joints: list[str], lines: np.ndarray, src: str) -> None:
    """Refuse absurd numbers and data that look like the wrong units (:func:`pincal.kinds.validation.check_numbers`)."""
    check_numbers(q, joints, lines, p, ("x", "y", "z"), lines, src)


def _covariance_of(values: np.ndarray, k: int, lines: np.ndarray, src: str) -> np.ndarray:
    """The ``(m, k, k)`` covariances from their upper-triangle columns, checked (naming the row)."""
    iu = np.triu_indices(k)
    C = np.zeros((values.shape[0], k, k))
    C[:, iu[0], iu[1]] = values
    C[:, iu[1], iu[0]] = values
    eig = np.linalg.eigvalsh(C)
    bad = np.flatnonzero(~(eig[:, 0] > 1e-12 * np.maximum(eig[:, -1], 1e-300)))
    if bad.size:
        i = int(bad[0])
        largest = float(np.sqrt(max(eig[i, -1], 0.0)))
        hint = " (a standard deviation above 1 m or 1 rad: millimetres?)" if largest > 1.0 else ""
        raise DataError(
            f"row {lines[i]}: the covariance columns are not a positive-definite matrix (eigenvalues "
            f"{eig[i, 0]:.3g} .. {eig[i, -1]:.3g}){hint}; give variances in m^2, m rad and rad^2, "
            f"{len(bad)} row(s) affected",
            src,
        )
    position = np.linalg.eigvalsh(C[:, :3, :3])[:, -1]
    loose = np.flatnonzero(np.sqrt(position) > MAX_POSITION_STD)
    if loose.size:
        j = int(loose[0])
        raise DataError(
            f"row {lines[j]}: a position noise of {np.sqrt(position[j]) * 1e3:.3g} mm (standard deviation) is not a "
            f"pose tracker's (above {MAX_POSITION_STD * 1e3:.0f} mm): variances are in m^2, not mm^2 (0.1 mm is "
            "1e-8 m^2)",
            src,
        )
    big = np.flatnonzero(np.sqrt(eig[:, -1]) > 1.0)
    if big.size:
        j = int(big[0])
        raise DataError(
            f"row {lines[j]}: a standard deviation of {np.sqrt(eig[j, -1]):.3g} m or rad is not a "
            "measurement's noise (variances are in m^2, m rad and rad^2, not mm^2)",
            src,
        )
    return C


def pose_set_csv(poses: PoseSet) -> str:
    """The CSV text of a pose set (full precision), with its covariance columns when it has them."""
    cols = POSE_COLUMNS if poses.quaternion is not None else POSE_COLUMNS[:3]
    k = 6 if poses.quaternion is not None else 3
    cov_cols = covariance_columns(k) if poses.covariance is not None else ()
    iu = np.triu_indices(k)
    fh = io.StringIO()
    w = CsvWriter(fh)
    w.writerow(["pose", *poses.joint_names, *cols, *cov_cols])
    for i, label in enumerate(poses.labels):
        vals = list(poses.q[i]) + list(poses.position[i])
        if poses.quaternion is not None:
            vals += list(poses.quaternion[i])
        if poses.covariance is not None:
            vals += list(poses.covariance[i][iu])
        w.writerow([label, *(repr(float(v)) for v in vals)])
    return fh.getvalue()


def write_pose_set(path: str | Path, poses: PoseSet, inputs: tuple[Path, ...] = ()) -> None:
    """Write a pose-set CSV atomically (full precision), never over one of ``inputs``."""
    write_file(path, pose_set_csv(poses), inputs)


def find_duplicates(poses: PoseSet) -> list[tuple[str, str]]:
    """Pairs of poses whose joint readings and measurement are identical."""
    return list(poses._duplicates)


def _find_duplicates(poses: PoseSet) -> tuple[tuple[str, str], ...]:
    data = [poses.q, poses.position] + ([poses.quaternion] if poses.quaternion is not None else [])
    first = repeats(*data)
    dup = np.flatnonzero(first != np.arange(len(first)))
    return tuple((poses.labels[first[i]], poses.labels[i]) for i in dup)


def simulate_pose_set(
    model: CalibrationModel,
    theta: np.ndarray,
    q: np.ndarray,
    rng: np.random.Generator | None = None,
    sigma_t: float = 0.0,
    sigma_r: float = 0.0,
    position_only: bool = False,
    prefix: str = "p",
) -> PoseSet:
    """Measurements of the configurations ``q`` under the true parameters ``theta``.

    The true predictions ``T_ref_ee`` perturbed by isotropic Gaussian noise:
    ``p + N(0, sigma_t^2 I)`` and ``R exp3(N(0, sigma_r^2 I))``.

    Args:
        model: Calibration model (robot + parameter set).
        theta: True parameter values [m, rad].
        q: Configurations, shape ``(m, nq)`` [rad or m].
        rng: Random generator (needed when a noise level is > 0).
        sigma_t: Position noise per axis [m].
        sigma_r: Orientation noise per axis [rad].
        position_only: Produce a position-only pose set.
        prefix: Pose label prefix.
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    m = q.shape[0]
    labels = tuple(f"{prefix}{i + 1:03d}" for i in range(m))
    R, p = model.predict(theta, q)
    if sigma_t > 0 or sigma_r > 0:
        if rng is None:
            raise UsageError("a random generator is needed for noisy measurements")
        p = p + rng.normal(scale=sigma_t, size=p.shape)
        if sigma_r > 0 and not position_only:
            R = R @ np.array([pin.exp3(v) for v in rng.normal(scale=sigma_r, size=(m, 3))])
    quat = None if position_only else matrix_to_quat(R)
    return PoseSet(model.robot.joint_names, labels, q, p, quat)
