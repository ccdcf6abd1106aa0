"""What a measurement kind is: its file, what it sees of the robot, its residual block, its simulation.

A *measurement kind* is what one device measures: tool poses or points from a tracker, markers
from a motion-capture system, probe contacts on planes, a ball bar, pixels of a camera, lengths
of a wire. Each kind is one module of :mod:`pincal.kinds` defining one or more
:class:`MeasurementKind` objects in its ``KINDS`` tuple; :mod:`pincal.kinds.registry` finds them.
A kind owns, in that one module:

* its file: :meth:`MeasurementKind.detect` (by the header), :meth:`MeasurementKind.read` (with
  its validation), :meth:`MeasurementKind.files` (what :meth:`read` reads back);
* what it sees of the robot: :attr:`MeasurementKind.base_frame` (whether it measures in a
  tracker's frame, so that the base frame ``T_base_ref`` is a parameter) and
  :attr:`MeasurementKind.tool` (how many tool parameters it sees: 0, 3 or 6);
* its nuisance parameters and their closed-form start (:meth:`MeasurementKind.start`), and its
  residual block (:meth:`MeasurementKind.block`): the rows, whitened by the kind's noise, and
  their exact Jacobian over the robot's and its own parameters;
* its simulation (:meth:`MeasurementKind.simulate`) and its rows for experiment design
  (:meth:`MeasurementKind.design_block`, at configurations with no measurements);
* what it cannot see, in words (:attr:`MeasurementKind.blind_spots`).

The generic code (the calibration, its pipeline, the command line, the simulator, the design)
reads only this interface: a new kind is a new module.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Protocol

import numpy as np
import pinocchio as pin

from pincal.estimation.problem import Rows
from pincal.exceptions import UsageError
from pincal.kinds.errors import ErrorStats
from pincal.kinds.nuisance import NuisanceChain
from pincal.kinds.observations import (
    KindSettings,
    Observations,
    observations_csv,
    read_table,
    settings_path,
    settings_toml,
)
from pincal.model.calibration_model import CalibrationModel
from pincal.model.configurations import CollisionChecker, draw_configurations, within_limits
from pincal.model.parameters import Parameter


class Measurement(Protocol):
    """What every kind's data gives: configurations (their labels and joints) and observations.

    :class:`pincal.kinds.pose_set.PoseSet` (one observation per configuration) and
    :class:`pincal.kinds.observations.Observations` are measurements.
    """

    @property
    def kind(self) -> str:
        """The kind's name."""
        ...

    joint_names: tuple[str, ...]
    labels: tuple[str, ...]
    q: np.ndarray
    source: str | None

    @property
    def configurations(self) -> int:
        """Number of configurations."""
        ...

    def __len__(self) -> int:
        """Number of observations."""
        ...

    def reordered(self, joint_names: Sequence[str]) -> Any:
        """The same data with the joint columns in this order."""
        ...

    def of_configurations(self, keep: np.ndarray) -> Any:
        """The observations of the configurations ``keep`` (for cross-validation folds)."""
        ...

    def where(self, configuration: int) -> str:
        """Where configuration ``configuration`` is in the file (``row N``), for messages."""
        ...


class MeasurementBlock(Protocol):
    """The residual block of one measurement (the rows of :class:`pincal.estimation.problem.ResidualBlock`).

    Attributes:
        name: What the rows are (``poses``, ``plane2``, ``verification pixels``, ...).
        kind: The kind's name.
        unit: Unit of the unweighted residual (``m`` or ``px``).
        sigma: The noise dividing the rows [unit], or None (rows unweighted: a pose set alone).
        data: The measurement.
        measurement: True (rows of measured data, not priors).
    """

    @property
    def name(self) -> str:
        """What the rows are."""
        ...

    @property
    def kind(self) -> str:
        """The kind's name."""
        ...

    @property
    def unit(self) -> str:
        """Unit of the unweighted residual."""
        ...

    @property
    def sigma(self) -> float | None:
        """The noise dividing the rows, or None."""
        ...

    @property
    def data(self) -> Any:
        """The measurement."""
        ...

    @property
    def measurement(self) -> bool:
        """True: rows of measured data."""
        ...

    @property
    def rows(self) -> int:
        """Number of residual rows."""
        ...

    def __len__(self) -> int:
        """Number of observations."""
        ...

    def evaluate(self, theta: np.ndarray, columns: np.ndarray, jacobian: bool = True, kinematic: bool = False) -> Rows:
        """Rows at ``theta`` and their Jacobian over ``columns`` (:class:`pincal.estimation.problem.ResidualBlock`)."""
        ...

    def rows_function(
        self, columns: np.ndarray, jacobian: bool = True, kinematic: bool = False
    ) -> Callable[[np.ndarray], Rows]:
        """``theta -> Rows`` for a solve's evaluations, prepared once."""
        ...

    def errors(self, theta: np.ndarray) -> np.ndarray:
        """Unweighted residual of each observation, shape ``(n, k)`` [unit]."""
        ...

    def error_stats(self, theta: np.ndarray) -> ErrorStats:
        """Each observation's error in metres (and radians) and their RMS."""
        ...

    def check(self) -> None:
        """Raise :class:`pincal.exceptions.DataError` for data a calibration must not use (duplicated poses)."""
        ...


@dataclass
class Simulation:
    """What a kind's simulation reads: the true robot, its world, the noise and a seeded generator.

    Attributes:
        model: A calibration model of the robot; ``theta`` its true values (for kinds without a
            tracker the base parameters are zero: ``ref`` is the robot's base).
        theta: The true parameter values.
        rng: The generator (every draw of an experiment comes from it, in order).
        checker: Self-collision and floor checks of the configurations.
        sigma: The noise of the measurement [m, or px].
        options: Kind-specific choices (``eye`` of a camera: ``to-hand`` or ``in-hand``).
        world: The objects each kind placed (planes, a pivot, a camera), kept between the
            identification and the verification sets so that both measure the same objects.
        truth: What was true of the objects, JSON-ready (written to ``truth.json``).
    """

    model: CalibrationModel
    theta: np.ndarray
    rng: np.random.Generator
    checker: CollisionChecker
    sigma: float
    options: Mapping[str, Any] = field(default_factory=dict)
    world: dict[str, Any] = field(default_factory=dict)
    truth: dict[str, Any] = field(default_factory=dict)

    def draw(self, n: int) -> np.ndarray:
        """``n`` configurations inside the joint limits (5 % margin) without collisions."""
        return draw_configurations(self.model.robot, n, self.rng, margin=0.05, checker=self.checker)

    def valid(self, q: np.ndarray) -> bool:
        """Whether ``q`` is inside the joint limits and free of collisions."""
        return bool(within_limits(self.model.robot, q[None])[0]) and self.checker.collision(q) is None

    def true_kinematics(self) -> TrueKinematics:
        """The true robot's tool point and its joint Jacobian (made once)."""
        kin = self.world.get("_kinematics")
        if kin is None:
            kin = self.world["_kinematics"] = TrueKinematics(self.model, self.theta)
        return kin

    def observations(
        self,
        kind: TableKind,
        q: np.ndarray,
        config: np.ndarray,
        ids: tuple[tuple[str, ...], ...],
        values: np.ndarray,
        settings: KindSettings,
        prefix: str,
    ) -> Observations:
        """Observations of ``kind``; configurations where nothing was seen are left out of the file."""
        used = np.unique(config)
        q, config = np.asarray(q)[used], np.searchsorted(used, config)
        labels = tuple(f"{prefix}{i + 1:03d}" for i in range(len(q)))
        robot = self.model.robot
        return Observations(
            kind.name, robot.joint_names, labels, q, config, ids, values, settings, kind.id_columns, kind.value_columns
        )


class TrueKinematics:
    """The true robot's tool point and its joint Jacobian (for contacts), in the robot's base.

    Args:
        model: A calibration model of the robot.
        theta: The true parameter values.
    """

    def __init__(self, model: CalibrationModel, theta: np.ndarray):
        self.robot = model.robot
        self.twin = model.apply(theta)
        self.data = self.twin.createData()
        self.fid = self.robot.frame_id(self.robot.frame)

    def point(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tool point ``p_base_ee`` [m] and ``dp/dq``, shape ``(3, nq)``."""
        x = self.robot.expand(q)
        pin.computeJointJacobians(self.twin, self.data, x)
        pin.updateFramePlacements(self.twin, self.data)
        J = pin.getFrameJacobian(self.twin, self.data, self.fid, pin.LOCAL_WORLD_ALIGNED)[:3]
        return np.array(self.data.oMf[self.fid].translation), J @ self.robot.expansion_matrix

    def project(self, q0: np.ndarray, constraint: Callable, iterations: int = 30) -> np.ndarray | None:
        """``q`` near ``q0`` with ``constraint(p) = (e, de/dp) = 0``: minimum-norm Newton steps (None if it fails)."""
        q = np.array(q0, dtype=float)
        for _ in range(iterations):
            p, J = self.point(q)
            e, g = constraint(p)
            if abs(e) < 1e-13:
                return q
            grad = g @ J
            q = q - grad * (e / max(float(grad @ grad), 1e-300))
        return None


def contacts(sim: Simulation, objects: dict[str, Callable], n: int) -> tuple[list[np.ndarray], list[str]]:
    """``n`` valid configurations on the objects' constraints (in turn), with the noise along them."""
    truth = sim.true_kinematics()
    qs: list[np.ndarray] = []
    ids: list[str] = []
    names = list(objects)
    tries = 0
    while len(qs) < n:
        tries += 1
        if tries > 200 * n + 1000:
            raise UsageError(f"only {len(qs)} of {n} contacts found inside the joint limits without collisions")
        name = names[len(qs) % len(names)]
        eps = sim.rng.normal(scale=sim.sigma)
        q = truth.project(sim.draw(1)[0], lambda p, f=objects[name], e=eps: f(p, e))
        if q is not None and sim.valid(q):
            qs.append(q)
            ids.append(name)
    return qs, ids


def reach(sim: Simulation) -> np.ndarray:
    """Tool points of valid configurations: where the robot reaches (to place planes and pivots)."""
    truth = sim.true_kinematics()
    return np.array([truth.point(q)[0] for q in sim.draw(60)])


class MeasurementKind(ABC):
    """One measurement kind (module docstring). Subclasses set the class attributes and the methods.

    Attributes:
        name: The kind's name in files and on the command line (``pose``, ``plane``, ...).
        title: What it measures, for people (``probe contacts on planes``).
        unit: Unit of its residual (``m`` or ``px``).
        base_frame: Whether it measures in a tracker's frame (the base frame is a parameter).
        tool: Tool parameters it sees: 6 (a frame), 3 (a point), 0 (none: markers, cameras).
        sigma: Its default noise [unit].
        blind_spots: What its data cannot determine, one sentence each (reported with the
            identifiability analysis).
    """

    name: ClassVar[str]
    title: ClassVar[str]
    unit: ClassVar[str] = "m"
    base_frame: ClassVar[bool]
    tool: ClassVar[int]
    sigma: ClassVar[float]
    blind_spots: ClassVar[tuple[str, ...]] = ()

    def __repr__(self) -> str:
        return f"<measurement kind {self.name}: {self.title}>"

    @abstractmethod
    def detect(self, header: Sequence[str]) -> bool:
        """Whether a CSV header (its cells, stripped) is this kind's."""

    @abstractmethod
    def read(self, path: str | Path, joint_names: Sequence[str] | None = None, minimum: bool = True) -> Any:
        """Read and check a file of this kind (``minimum``: require enough observations per object)."""

    @abstractmethod
    def files(self, data: Any) -> dict[str, str]:
        """The files of ``data`` by suffix (``.csv``, ``.toml``): what :meth:`read` reads back."""

    @abstractmethod
    def block(self, model: CalibrationModel, data: Any, name: str, sigma: float | None = None) -> MeasurementBlock:
        """The residual block of ``data`` under ``model`` (``sigma``: override the data's noise)."""

    def start(
        self, model: CalibrationModel, data: Any, theta: np.ndarray, register: bool = True
    ) -> tuple[list[Parameter], dict[str, float]]:
        """The kind's nuisance parameters with their closed-form start, and robot values it fixes.

        Args:
            model: The calibration model (robot and preset, without this kind's nuisance).
            data: The measurement.
            theta: The values to start from.
            register: Whether the base and tool are registered from the data (a pose set's;
                off when they are given).

        Returns:
            New parameters, and nominal values of existing ones (base and tool registered).
        """
        return [], {}

    @abstractmethod
    def simulate(self, sim: Simulation, n: int, prefix: str) -> Any:
        """``n`` measurements of this kind by the true robot of ``sim`` (labels ``<prefix>001`` ...)."""

    def design_block(self, model: CalibrationModel, q: np.ndarray) -> MeasurementBlock:
        """The kind's rows at configurations ``q`` without measurements (experiment design).

        Raises:
            UsageError: The kind's rows need its objects, unknown before they are measured.
        """
        raise UsageError(
            f"kind {self.name} cannot be designed for: its rows depend on its objects (not known before "
            "measuring); design for pose or point instead"
        )


class TableKind(MeasurementKind):
    """A kind whose file is a long table ``config,<joints>,<ids>,<values>`` with a TOML beside it.

    Attributes:
        id_columns: Its id columns (``marker``; ``camera, target``; ...).
        value_columns: Its value columns (``x, y, z``; ``u, v``; none).
        value_units: The unit of each value column (``m`` columns are checked for millimetres).
        settings_keys: TOML keys besides ``kind`` and ``sigma``.
        needs_settings: What the TOML must give when the kind cannot do without it ('' if nothing).
    """

    id_columns: ClassVar[tuple[str, ...]]
    value_columns: ClassVar[tuple[str, ...]] = ()
    value_units: ClassVar[Mapping[str, str]] = {}
    settings_keys: ClassVar[frozenset[str]] = frozenset()
    needs_settings: ClassVar[str] = ""

    def detect(self, header: Sequence[str]) -> bool:
        """``config`` first, then this kind's id and value columns somewhere."""
        cols = [c.strip() for c in header]
        return bool(cols) and cols[0] == "config" and all(c in cols for c in (*self.id_columns, *self.value_columns))

    def read(self, path: str | Path, joint_names: Sequence[str] | None = None, minimum: bool = True) -> Observations:
        """Read the CSV and the TOML beside it (:func:`pincal.kinds.observations.read_table`)."""
        return read_table(path, self, None, joint_names, minimum)

    def files(self, data: Observations) -> dict[str, str]:
        """``.csv`` and ``.toml``."""
        return {".csv": observations_csv(data), ".toml": settings_toml(data.settings, self)}

    def settings(self, doc: Mapping[str, Any], base: KindSettings, where: str) -> KindSettings:
        """The kind's settings from a TOML document (``base``: kind, sigma, source read already)."""
        return base

    def settings_lines(self, settings: KindSettings) -> list[str]:
        """TOML lines of the kind's own settings (after ``kind`` and ``sigma``)."""
        return []

    def check(self, obs: Observations, minimum: bool) -> None:
        """The kind's own checks of a table read (ids, ranges); raise DataError naming row and column."""

    def settings_path(self, csv_path: str | Path) -> Path:
        """The TOML beside a CSV."""
        return settings_path(csv_path)


class KindBlock:
    """What the table kinds' blocks share: the predicted frames and whitened rows.

    A subclass implements :meth:`residuals`: the unweighted residual of each observation,
    shape ``(n, k)`` [m or px], and (with ``jacobian``) its Jacobian over the asked columns,
    shape ``(n, k, n_columns)``. Rows are ``residual / sigma``.

    Args:
        model: The calibration model; its parameter set holds the block's nuisance parameters.
        observations: The observations.
        name: What the rows are, for people.
        sigma: The noise [unit] (default: the observations' settings).
    """

    measurement = True
    kind = ""
    unit = "m"
    width = 1  # rows per observation

    def __init__(
        self, model: CalibrationModel, observations: Observations, name: str | None = None, sigma: float | None = None
    ):
        self.model = model
        self.data = observations.reordered(model.robot.joint_names)
        self.sigma: float = float(observations.settings.sigma if sigma is None else sigma)
        self.name = name or self.kind

    @property
    def observations(self) -> Observations:
        """The observations (joint columns in the robot's order)."""
        return self.data

    def __repr__(self) -> str:
        obs = self.data
        return f"{type(self).__name__}({len(obs)} observations, {len(obs.labels)} configurations, sigma={self.sigma})"

    def __len__(self) -> int:
        return len(self.data)

    def check(self) -> None:
        """Nothing beyond the reader's checks."""

    def objects(self, column: str, prefix: str) -> tuple[dict[str, NuisanceChain], list[np.ndarray]]:
        """The chain ``<prefix>.<id>`` of each object of id column ``column``, and each one's rows."""
        ids = np.array(self.data.column(column))
        chains = {k: NuisanceChain.of(self.model.parameters, f"{prefix}.{k}") for k in dict.fromkeys(ids.tolist())}
        return chains, [np.flatnonzero(ids == k) for k in chains]

    @property
    def rows(self) -> int:
        """Number of residual rows."""
        return len(self) * self.width

    def frames(
        self, theta: np.ndarray, columns: np.ndarray, jacobian: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Predicted ``T_ref_ee`` ``(R, p)`` at each observation's configuration and its twists over ``columns``."""
        obs = self.data
        cols = np.asarray(columns, dtype=int)
        key = (cols.tobytes(), bool(jacobian))
        workspaces = self.__dict__.setdefault("_workspaces", {})
        workspace = workspaces.get(key)
        if workspace is None or workspace.model is not self.model:  # one per columns and flag: made once
            kinematics = self.__dict__.get("_kinematics")
            if kinematics is None or kinematics.robot is not self.model.robot:
                kinematics = self.__dict__["_kinematics"] = self.model.kinematics(obs.q)
            if len(workspaces) >= 8:
                workspaces.pop(next(iter(workspaces)))
            workspace = workspaces[key] = self.model.workspace(obs.q, cols, jacobian, kinematics)
        pred = workspace(theta)
        c = obs.config
        G = None if pred.twists is None else pred.twists[c]
        return pred.rotation[c], pred.position[c], G

    def residuals(self, theta: np.ndarray, columns: np.ndarray, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """Unweighted residuals ``(n, k)`` and their Jacobian ``(n, k, n_columns)`` (or None)."""
        raise NotImplementedError

    def errors(self, theta: np.ndarray) -> np.ndarray:
        """Unweighted residual of each observation, shape ``(n, k)`` [m or px]."""
        return self.residuals(theta, np.zeros(0, dtype=int), False)[0]

    def metric_errors(self, theta: np.ndarray) -> np.ndarray:
        """Each observation's error in metres, shape ``(n,)`` [m] (the residual's norm; pixels override)."""
        return np.linalg.norm(self.errors(theta), axis=1)

    def error_stats(self, theta: np.ndarray) -> ErrorStats:
        """The observations' errors in metres (:meth:`metric_errors`) and their RMS."""
        from pincal.kinds.errors import ErrorStats

        return ErrorStats(self.metric_errors(theta), None, what="observations")

    def evaluate(
        self,
        theta: np.ndarray,
        columns: np.ndarray,
        jacobian: bool = True,
        kinematic: bool = False,
    ) -> Rows:
        """Whitened rows ``residual / sigma`` and their Jacobian over ``columns``."""
        cols = np.asarray(columns, dtype=int)
        e, J = self.residuals(np.asarray(theta, dtype=float), cols, jacobian)
        rows = e.ravel() / self.sigma
        return Rows(rows, None if J is None else J.reshape(rows.size, cols.size) / self.sigma)

    def rows_function(
        self, columns: np.ndarray, jacobian: bool = True, kinematic: bool = False
    ) -> Callable[[np.ndarray], Rows]:
        """:meth:`evaluate` with the columns and flags fixed."""
        return lambda theta: self.evaluate(theta, columns, jacobian, kinematic)
