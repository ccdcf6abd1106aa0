"""Joint configurations: the configurations CSV, and drawing configurations a robot can really take.

Configurations CSV (DESIGN): ``config,<joint names>`` [rad or m], one row per configuration, in
the order to measure them. Readers also accept a pose set (its ``pose`` column is the label,
its measurement columns are ignored), so the configurations of a measured set can be reused,
and the output of ``pincal compensate`` (its error, status and filtered-target columns are ignored).

A configuration is *valid* when it is inside the joint limits and, where the URDF has collision
geometry, the robot touches neither itself nor the floor (Pinocchio's collision model, coal's
distance queries). Self-collision pairs are every pair of link geometries except (i) geometries
of the same or of adjacent joints and (ii) pairs already in contact at the neutral
configuration, which are permanent contacts of the mesh model, not collisions (the same rule
MoveIt's setup assistant applies to build its "disable collisions" list). The floor is the
plane ``z = floor`` of the robot's root frame; geometries of links fixed to the root stand on
it and are not checked against it.
"""

from __future__ import annotations

import io
import logging
import xml.etree.ElementTree as ET
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pinocchio as pin

from pincal.exceptions import DataError, UsageError
from pincal.io.progress import progress
from pincal.io.text import CsvWriter, NumericTable, freeze_field, parse_number, read_csv_rows, read_numeric_table
from pincal.io.transaction import write_file
from pincal.model.robot import Robot

log = logging.getLogger(__name__)

#: Label columns a configurations reader accepts: its own, and a pose set's.
LABEL_COLUMNS = ("config", "pose")
#: Columns that ``pincal compensate`` appends to a configurations CSV (not joints; readers skip them).
COMPENSATION_COLUMNS = (
    "position_error_m",
    "rotation_error_rad",
    "iterations",
    "status",
    "fx",
    "fy",
    "fz",
    "fqx",
    "fqy",
    "fqz",
    "fqw",
)


@dataclass(frozen=True, eq=False)
class ConfigurationSet:
    """Labelled joint configurations.

    Attributes:
        joint_names: Joint columns, in order.
        labels: One label per configuration.
        q: Joint values, shape ``(n, len(joint_names))`` [rad or m], read-only.
        source: File read, if any.
    """

    joint_names: tuple[str, ...]
    labels: tuple[str, ...]
    q: np.ndarray
    source: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "joint_names", tuple(self.joint_names))
        object.__setattr__(self, "labels", tuple(str(x) for x in self.labels))
        q = np.asarray(self.q, dtype=float)
        if q.shape != (len(self.labels), len(self.joint_names)):
            raise DataError(
                f"configurations have shape {q.shape}, expected ({len(self.labels)}, {len(self.joint_names)})",
                self.source,
            )
        if not np.isfinite(q).all():
            bad = int(np.flatnonzero(~np.isfinite(q).all(axis=1))[0])
            raise DataError(f"configuration {self.labels[bad]} is not finite", self.source)
        freeze_field(self, "q")

    def __len__(self) -> int:
        return len(self.labels)

    def __repr__(self) -> str:
        return f"ConfigurationSet({len(self)} configurations of {', '.join(self.joint_names)}, source={self.source!r})"

    def subset(self, indices: Sequence[int] | np.ndarray) -> ConfigurationSet:
        """The configurations at ``indices``, in that order."""
        idx = np.asarray(indices, dtype=int)
        return replace(self, labels=tuple(self.labels[i] for i in idx), q=self.q[idx])

    @classmethod
    def of(cls, joint_names: Sequence[str], q: np.ndarray, prefix: str = "c") -> ConfigurationSet:
        """Configurations ``q`` labelled ``c001``, ``c002``, ..."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        return cls(tuple(joint_names), tuple(f"{prefix}{i + 1:03d}" for i in range(len(q))), q)


def read_configurations(path: str | Path, joint_names: Sequence[str] | None = None) -> ConfigurationSet:
    """Read a configurations CSV (or a pose set).

    Args:
        path: The file.
        joint_names: The joints wanted, in this order (the file may hold more columns); default
            every column but the label and a pose set's measurement columns.

    Raises:
        DataError: Missing or empty file, no label column, missing joint columns (listed with
            what the file has), non-numeric or non-finite values (row and column named),
            duplicated labels.
    """
    src = str(path)
    fast = read_numeric_table(path, "configurations file")
    if fast is not None and fast.header[0] in LABEL_COLUMNS:  # one vectorised pass
        return _configurations_of_table(fast, joint_names, src)
    rows = read_csv_rows(path, "configurations file", "a header 'config,<joint names>'")
    header = [c.strip() for c in rows[0][1]]
    if not header or header[0] not in LABEL_COLUMNS:
        raise DataError(f"first column must be 'config' (or a pose set's 'pose'), got {header[0]!r}", src)
    columns = _joint_columns(header, joint_names, src)
    if len(rows) < 2:
        raise DataError("no configurations after the header", src)
    index = [header.index(j) for j in columns]
    labels, q = [], np.empty((len(rows) - 1, len(columns)))
    for r, (line, row) in enumerate(rows[1:]):
        if len(row) != len(header):
            raise DataError(f"row {line} has {len(row)} fields, the header has {len(header)}", src)
        labels.append(row[0].strip() or str(r + 1))
        for k, (i, j) in enumerate(zip(index, columns, strict=True)):
            q[r, k] = parse_number(row[i], line, j, src)
    seen: set[str] = set()
    for label in labels:
        if label in seen:
            raise DataError(f"duplicated configuration label {label!r}", src)
        seen.add(label)
    return ConfigurationSet(tuple(columns), tuple(labels), q, src)


def _joint_columns(header: list[str], joint_names: Sequence[str] | None, src: str) -> list[str]:
    """The joint columns of a header: ``joint_names``, or all but the label and the measured columns.

    The measured columns are a pose set's position, quaternion and covariance (``cov_*``) and a
    compensation's outputs.
    """
    measured = {"x", "y", "z", "qx", "qy", "qz", "qw", *COMPENSATION_COLUMNS}
    columns = (
        [c for c in header[1:] if c not in measured and not c.startswith("cov_")]
        if joint_names is None
        else list(joint_names)
    )
    missing = [j for j in columns if j not in header]
    if missing:
        raise DataError(f"missing joint columns {', '.join(missing)}; the file has {', '.join(header)}", src)
    if not columns:
        raise DataError("no joint columns", src)
    return columns


def _configurations_of_table(table: NumericTable, joint_names: Sequence[str] | None, src: str) -> ConfigurationSet:
    """:func:`read_configurations` of a file the vectorised reader took (every field after the label a number)."""
    header = table.header
    columns = _joint_columns(header, joint_names, src)
    q = table.values[:, [header.index(j) - 1 for j in columns]]
    labels = [t[0] or str(r + 1) for r, t in enumerate(table.text)]
    if len(set(labels)) != len(labels):
        seen: set[str] = set()
        for label in labels:  # the first one repeated, as the cell-by-cell reader names it
            if label in seen:
                raise DataError(f"duplicated configuration label {label!r}", src)
            seen.add(label)
    return ConfigurationSet(tuple(columns), tuple(labels), q, src)


def configurations_csv(configurations: ConfigurationSet) -> str:
    """The CSV text of a configuration set (full precision)."""
    fh = io.StringIO()
    w = CsvWriter(fh)
    w.writerow(["config", *configurations.joint_names])
    for label, q in zip(configurations.labels, configurations.q, strict=True):
        w.writerow([label, *(repr(float(v)) for v in q)])
    return fh.getvalue()


def write_configurations(path: str | Path, configurations: ConfigurationSet, inputs: tuple[Path, ...] = ()) -> None:
    """Write a configurations CSV atomically, never over one of ``inputs``."""
    write_file(path, configurations_csv(configurations), inputs)


def collision_urdf(robot: Robot) -> str:
    """The robot's URDF with each collision mesh reference replaced by the file it may be read from.

    Meshes are found by the robot's :class:`pincal.model.description.MeshSearch` (beside the
    description, its packages, the folders named), never through a search of every folder above.

    Raises:
        ValueError: A collision mesh that is not read (not found, or outside those folders).
    """
    root = ET.fromstring(robot.urdf or robot.urdf_path.read_text(encoding="utf-8", errors="replace"))
    search = robot.mesh_search
    for collision in root.iter("collision"):
        for mesh in collision.iter("mesh"):
            name = mesh.get("filename", "")
            found, why = search.resolve(name)
            if found is None:
                raise ValueError(f"collision mesh {name}: {why}")
            mesh.set("filename", str(found))
    return ET.tostring(root, encoding="unicode")


class CollisionChecker:
    """Self-collision and floor checks of a robot's configurations (Pinocchio's collision model).

    Args:
        robot: The robot; its URDF's ``<collision>`` geometry is used (none: nothing collides).
        floor: Height of the floor plane in the robot's root frame [m], or None for no floor.

    When the URDF's collision meshes cannot be found, a warning says so and only the joint
    limits are checked (``available`` is False).
    """

    def __init__(self, robot: Robot, floor: float | None = 0.0):
        self.robot = robot
        self.floor = floor
        self.model = robot.twin
        self.geometry = self._geometry()
        self.available = self.geometry.ngeoms > (0 if floor is None else 1)
        self._data = self.model.createData()
        self._add_pairs()
        self._geom_data = pin.GeometryData(self.geometry)

    def __repr__(self) -> str:
        return (
            f"CollisionChecker({self.robot.name}: {self.geometry.ngeoms} geometries, "
            f"{len(self.geometry.collisionPairs)} pairs, floor={self.floor})"
        )

    def _geometry(self) -> pin.GeometryModel:
        try:
            text = collision_urdf(self.robot)
            geometry = pin.buildGeomFromUrdfString(self.model, text, pin.COLLISION)
        except ValueError as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            log.warning(
                "%s: collision geometry cannot be read (%s); configurations are checked against the joint limits only",
                self.robot.urdf_path,
                first,
            )
            geometry = pin.GeometryModel()
            self.floor = None
        if self.floor is not None:
            import coal

            plane = coal.Halfspace(np.array([0.0, 0.0, 1.0]), float(self.floor))
            geometry.addGeometryObject(pin.GeometryObject("floor", 0, pin.SE3.Identity(), plane))
        return geometry

    def _add_pairs(self) -> None:
        g, parents = self.geometry, self.model.parents
        objects = list(g.geometryObjects)
        floor = len(objects) - 1 if self.floor is not None else -1
        self_pairs = []
        for i in range(len(objects)):
            for j in range(i + 1, len(objects)):
                a, b = objects[i].parentJoint, objects[j].parentJoint
                if j == floor:
                    if a > 0:  # links fixed to the root (joint 0) stand on the floor
                        g.addCollisionPair(pin.CollisionPair(i, j))
                    continue
                if a == b or parents[a] == b or parents[b] == a:
                    continue
                self_pairs.append((i, j))
        for i, j in self_pairs:
            g.addCollisionPair(pin.CollisionPair(i, j))
        # pairs in contact at the neutral configuration are the mesh model's permanent contacts
        data = pin.GeometryData(g)
        pin.computeCollisions(self.model, self._data, g, data, self.robot.expand(self.robot.neutral()), False)
        permanent = [
            k
            for k, res in enumerate(data.collisionResults)
            if res.isCollision() and floor not in (g.collisionPairs[k].first, g.collisionPairs[k].second)
        ]
        for k in sorted(permanent, reverse=True):
            pair = g.collisionPairs[k]
            log.debug("permanent contact %s - %s", objects[pair.first].name, objects[pair.second].name)
            g.removeCollisionPair(pair)

    def collision(self, q: np.ndarray) -> str | None:
        """What collides at the independent configuration ``q`` (``"link_a and floor"``), or None."""
        if not self.available:
            return None
        pin.computeCollisions(self.model, self._data, self.geometry, self._geom_data, self.robot.expand(q), True)
        for k, res in enumerate(self._geom_data.collisionResults):
            if res.isCollision():
                pair = self.geometry.collisionPairs[k]
                a, b = self.geometry.geometryObjects[pair.first], self.geometry.geometryObjects[pair.second]
                return f"{a.name} and {b.name}"
        return None

    def valid(self, q: np.ndarray) -> np.ndarray:
        """Which configurations of ``q`` (shape ``(n, nq)``) are free of collisions.

        The answers of :meth:`collision` (``is None``), for a batch at once:
        :class:`pincal.model.collision_screen.CollisionScreen` settles the floor and the pairs far
        apart in closed form and asks coal about the rest only.
        """
        q = np.atleast_2d(np.asarray(q, dtype=float))
        if not self.available:
            return np.ones(len(q), dtype=bool)
        screen = self.__dict__.get("_screen")
        if screen is None:
            from pincal.model.collision_screen import CollisionScreen

            floor = self.geometry.ngeoms - 1 if self.floor is not None else -1
            screen = CollisionScreen(self.model, self.geometry, floor, self.robot.expand_many)
            self._screen = screen
        if not screen.usable:
            return np.array([self.collision(x) is None for x in q], dtype=bool)
        return screen.valid(q)


def within_limits(robot: Robot, q: np.ndarray, tolerance: float = 0.0) -> np.ndarray:
    """Which configurations of ``q`` (shape ``(n, nq)``) lie inside the joint limits (+- ``tolerance``)."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    lo = np.array(robot.model.lowerPositionLimit, dtype=float)
    hi = np.array(robot.model.upperPositionLimit, dtype=float)
    return np.all((q >= lo - tolerance) & (q <= hi + tolerance), axis=1)


#: Slack of the joint-limit check, as a fraction of each joint's range: encoders read slightly
#: past a URDF's limits (TIAGo's torso reads 0.35018 m against a 0.35 m limit) and a calibration
#: may move a joint's zero; a reading further out (degrees for radians, a wrong column) is an error.
LIMIT_TOLERANCE = 0.01


def check_limits(
    robot: Robot,
    q: np.ndarray,
    where: Callable[[int], str],
    source: str | None = None,
    allow: bool = False,
) -> int:
    """Refuse (or, with ``allow``, log) joint readings outside the robot's joint limits.

    A reading less than :data:`LIMIT_TOLERANCE` of the joint's range past a limit is accepted.

    Args:
        robot: The robot (its independent joints, in the order of ``q``'s columns).
        q: Configurations, shape ``(n, nq)``.
        where: Names configuration ``i`` for messages (``pose 'p017' (row 19)``).
        source: The file, for messages.
        allow: Log a warning instead of refusing.

    Returns:
        How many configurations are outside the limits.

    Raises:
        DataError: A reading outside the limits (row, joint, value and limits named; a hint
            when it looks like degrees), unless ``allow``.
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    lo = np.array(robot.model.lowerPositionLimit, dtype=float)
    hi = np.array(robot.model.upperPositionLimit, dtype=float)
    slack = np.where(np.isfinite(hi - lo), LIMIT_TOLERANCE * (hi - lo), 0.0)
    outside = (q < lo - slack) | (q > hi + slack)
    rows = np.flatnonzero(outside.any(axis=1))
    if not rows.size:
        return 0
    i = int(rows[0])
    k = int(np.flatnonzero(outside[i])[0])
    joint, value = robot.joint_names[k], q[i, k]
    hint = ""
    if robot.model.joints[robot.model.getJointId(joint)].shortname().startswith("JointModelR") and abs(value) > 6.3:
        hint = "; it looks like degrees: joint readings are in radians (metres for prismatic joints)"
    message = (
        f"{where(i)}, joint {joint}: {value:.6g} is outside the joint limits [{lo[k]:.6g}, {hi[k]:.6g}]"
        f"{hint} ({rows.size} configuration(s) outside the limits)"
    )
    if not allow:
        raise DataError(message + "; --allow-outside-limits accepts them", source)
    log.warning("%s%s (allowed)", f"{source}: " if source else "", message)
    return int(rows.size)


def draw_configurations(
    robot: Robot,
    n: int,
    rng: np.random.Generator,
    margin: float = 0.0,
    checker: CollisionChecker | None = None,
    max_draws: int | None = None,
) -> np.ndarray:
    """``n`` configurations uniform in the joint limits (shrunk by ``margin``), free of collisions.

    Args:
        robot: The robot.
        n: How many.
        rng: Random generator.
        margin: Fraction of each joint range left out at both ends [-].
        checker: Collision checks (None: joint limits only).
        max_draws: Give up after this many draws (default ``200 n + 1000``).

    Raises:
        UsageError: Fewer than ``n`` valid configurations in ``max_draws`` draws (says how many).
    """
    if n < 0:
        raise UsageError(f"the number of configurations must be >= 0, got {n}")
    limit = max_draws if max_draws is not None else 200 * n + 1000
    out: list[np.ndarray] = []
    draws = 0
    with progress("drawing configurations free of collisions", n, "config") as bar:
        while len(out) < n and draws < limit:
            batch = robot.random_configuration(rng, margin, size=max(8, 2 * (n - len(out))))
            # the whole batch checked at once (the same draws and answers as one by one)
            free = np.ones(len(batch), dtype=bool) if checker is None else checker.valid(batch)
            for q, ok in zip(batch, free, strict=True):
                draws += 1
                if ok:
                    out.append(q)
                    bar.update(1)
                    if len(out) == n:
                        break
    if len(out) < n:
        raise UsageError(
            f"only {len(out)} of {n} configurations free of collisions in {draws} draws inside the joint limits"
        )
    return np.array(out).reshape(n, robot.nq)
