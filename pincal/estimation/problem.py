"""The residual-block protocol and the stacked least-squares problem."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from pincal.geometry.linalg import Normal
from pincal.model.parameters import ParameterSet

#: Measurement rows above which a problem is streamed (:meth:`Problem.normal`): 20,000 full poses.
#: Below, the Jacobian is held whole (the paths of every small calibration, to the bit).
STREAM_ROWS = 120_000


@dataclass(frozen=True)
class BlockStats:
    """RMS of one measurement block's own residual before and after a calibration.

    Attributes:
        name: The block's name (``poses``, ``plane``, ...).
        kind: Its measurement kind (``pose``, ``point``, ``points``, ``plane``, ``sphere``, ``pixels``).
        unit: Unit of its residual (``m`` or ``px``).
        observations: Observations (poses, sightings, contacts).
        sigma: Its noise scale [unit] (None: rows not weighted, a pose set alone).
        before: RMS over observations of the residual's norm at the nominal values [unit].
        after: The same at the identified values [unit].
        configurations: Configurations the observations were made at.
    """

    name: str
    kind: str
    unit: str
    observations: int
    sigma: float | None
    before: float
    after: float
    configurations: int = 0


@dataclass(frozen=True)
class Rows:
    """Residual rows of a block and their Jacobian.

    Attributes:
        residual: Rows, shape ``(k,)`` [m, or noise-weighted units].
        jacobian: ``d residual / d theta[columns]``, shape ``(k, n_columns)``, or None; for a
            streamed problem its reductions (:class:`pincal.geometry.linalg.Normal`).
    """

    residual: np.ndarray
    jacobian: np.ndarray | Normal | None


class ResidualBlock(Protocol):
    """A group of residual rows with their exact Jacobian.

    Attributes:
        name: What the rows are, for people (``poses``, ``priors``, ...).
        measurement: True for rows of measured data (scored and used for the residual variance),
            False for priors.
    """

    @property
    def name(self) -> str:
        """What the rows are."""
        ...

    @property
    def measurement(self) -> bool:
        """Rows of measured data (True) or of a prior (False)."""
        ...

    def evaluate(self, theta: np.ndarray, columns: np.ndarray, jacobian: bool = True, kinematic: bool = False) -> Rows:
        """Rows at ``theta`` and (with ``jacobian``) their Jacobian over ``columns``.

        ``kinematic=True`` asks for the Jacobian of the prediction alone, independent of the
        measured values (what the identifiability analysis should see); blocks for which the
        distinction does not exist ignore it.
        """
        ...


Fun = Callable[[np.ndarray, bool], tuple[np.ndarray, np.ndarray | Normal | None]]


class Problem:
    """The least-squares problem: residual blocks stacked over one parameter vector.

    Args:
        parameters: The parameter set (the vector's layout).
        blocks: Residual blocks, stacked in this order.
        length: Characteristic length ``L`` [m/rad]: radian parameters are scaled by it so
            that metres and radians compare (solver scaling, identifiability).
    """

    def __init__(self, parameters: ParameterSet, blocks: Sequence[ResidualBlock], length: float):
        self.parameters = parameters
        self.blocks = tuple(blocks)
        self.length = float(length)

    def __repr__(self) -> str:
        return f"Problem({', '.join(b.name for b in self.blocks)}; {len(self.parameters)} parameters)"

    def with_block(self, block: ResidualBlock) -> Problem:
        """The same problem with one more block."""
        return Problem(self.parameters, (*self.blocks, block), self.length)

    def evaluate(
        self,
        theta: np.ndarray,
        columns: np.ndarray,
        jacobian: bool = True,
        kinematic: bool = False,
        known: tuple[ResidualBlock, Rows] | None = None,
    ) -> Rows:
        """Stacked rows of every block (and their Jacobian over ``columns``).

        ``known``: one block and its rows at these very arguments, which the caller has
        already evaluated (they are used, not recomputed).
        """
        parts = [
            known[1] if known is not None and b is known[0] else b.evaluate(theta, columns, jacobian, kinematic)
            for b in self.blocks
        ]
        return _stacked(parts, jacobian)

    @property
    def streamed(self) -> bool:
        """Whether the measurement rows exceed :data:`STREAM_ROWS` (their Jacobian is then reduced part by part)."""
        return sum(int(getattr(b, "rows", 0)) for b in self.blocks if b.measurement) > STREAM_ROWS

    def normal(
        self,
        theta: np.ndarray,
        columns: np.ndarray,
        kinematic: bool = False,
        factor_scale: np.ndarray | None = None,
        both: bool = False,
    ) -> Rows:
        """Stacked rows of every block with their Jacobian over ``columns`` reduced (a :class:`Normal`).

        A streamed block (a large pose block's :meth:`~pincal.kinds.pose_block.PoseBlock.normal`)
        reduces its rows part by part; the others' rows are evaluated and added. ``factor_scale``:
        the triangular factor of the Jacobian with that column scale is built as well; ``both``:
        see the pose block's.
        """
        total = Normal(len(columns), factor_scale)
        residuals = []
        for b in self.blocks:
            streamed = getattr(b, "normal", None)
            if streamed is not None and getattr(b, "streamed", False):
                rows = streamed(theta, columns, kinematic, factor_scale, both)[1]
                assert isinstance(rows.jacobian, Normal)
                total.merge(rows.jacobian)
            else:
                rows = b.evaluate(theta, columns, True, kinematic)
                assert isinstance(rows.jacobian, np.ndarray)
                total.add(rows.jacobian, rows.residual)
            residuals.append(rows.residual)
        return Rows(np.concatenate(residuals) if len(residuals) > 1 else residuals[0], total)

    def function(self, columns: np.ndarray, theta: np.ndarray, streamed: bool | None = None) -> Fun:
        """``x -> (r, J)`` for a solver: ``theta`` with ``theta[columns] = x``.

        A block with a ``rows_function(columns, jacobian)`` method (a pose block) is prepared
        once for the solve's evaluations; the others are asked through :meth:`ResidualBlock.evaluate`.
        ``streamed`` (default: :attr:`streamed`): ``J`` is the rows' :class:`Normal`
        (:meth:`normal`), for Levenberg-Marquardt, which needs only ``J^T J`` and ``J^T r``.
        """
        base = np.array(theta, dtype=float)
        if self.streamed if streamed is None else streamed:

            def reduced(x: np.ndarray, jac: bool) -> tuple[np.ndarray, np.ndarray | Normal | None]:
                th = base.copy()
                th[columns] = x
                rows = self.normal(th, columns) if jac else self.evaluate(th, columns, jacobian=False)
                return rows.residual, rows.jacobian

            return reduced
        prepared: dict[bool, list[Callable[[np.ndarray], Rows]]] = {}

        def rows_of(block: ResidualBlock, jac: bool) -> Callable[[np.ndarray], Rows]:
            rows_function = getattr(block, "rows_function", None)
            if rows_function is not None:
                return rows_function(columns, jac)
            return lambda th: block.evaluate(th, columns, jac)

        def fun(x: np.ndarray, jac: bool) -> tuple[np.ndarray, np.ndarray | Normal | None]:
            th = base.copy()
            th[columns] = x
            runs = prepared.get(jac)
            if runs is None:
                runs = prepared[jac] = [rows_of(b, jac) for b in self.blocks]
            rows = _stacked([run(th) for run in runs], jac)
            return rows.residual, rows.jacobian

        return fun


def _stacked(parts: list[Rows], jacobian: bool) -> Rows:
    """The rows of several blocks, one below the other."""
    r = np.concatenate([p.residual for p in parts]) if len(parts) > 1 else parts[0].residual
    if not jacobian:
        return Rows(r, None)
    Js = [p.jacobian for p in parts]
    assert all(J is not None for J in Js)
    J = np.vstack(Js) if len(Js) > 1 else Js[0]  # type: ignore[arg-type]
    return Rows(r, J)
