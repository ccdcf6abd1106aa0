"""The measurement block of a pose set: full poses or points of the measured frame.

Residual of pose ``i`` (eq. (3), ``e_j = r_j - r_c(q_j, a)``)::

    e_i = [ p_meas - p_pred                      ]   [m]
          [ L * log3(R_pred^T R_meas)            ]   [m]  (rotation weighted by L)

and ``e_i = p_meas - p_pred`` for position-only data. With the body twists ``xi = [v; w] = G
dtheta`` of the predicted frame (:meth:`pincal.calibration_model.CalibrationModel.predict_frames`)
and ``R_e = R_pred^T R_meas``::

    d(p_meas - p_pred) = -R_pred v
    d log3(R_e)        = -Jlog3(R_e) R_e^T w
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pincal.calibration_model import CalibrationModel
from pincal.kernel import Pass
from pincal.poses import PoseSet
from pincal.residuals.base import Box, Rows
from pincal.rigid import jlog3, log3

#: Largest residual (rows) a pose block remembers (:meth:`PoseBlock._remember`): 100,000 poses of 6 rows.
REMEMBER_ROWS = 600_000
#: Largest residual (rows) whose Levenberg-Marquardt loop runs in C++ (:meth:`PoseBlock.compiled_loop`):
#: 10,000 poses or 20,000 points. Measured (``scripts/bench_loop.py``, 1 and 2 threads): 0.78-1.01 of
#: the Python loop's time from 60 to 6,000 poses (no bookkeeping in Python, one Jacobian buffer
#: reused); at 60,000 poses on one thread 1.05 (its ``J^T J`` is Eigen's on one core, the Python
#: loop's numpy's BLAS). Up to this size the identifiability analysis's pass also makes the loop's
#: start rows (a second Jacobian beside its own, and their columns copied).
COMPILED_LOOP_ROWS = 60_000


@dataclass(frozen=True)
class Evaluation:
    """Residuals (and optionally the Jacobian) of a pose set at one parameter vector.

    Attributes:
        residual: Stacked residuals, shape ``(m * k,)`` with ``k`` = 6 (poses) or 3 (points) [m].
        jacobian: ``d residual / d theta[columns]``, shape ``(m * k, n_columns)``, or None.
        position_error: Per-pose ``p_meas - p_pred``, shape ``(m, 3)`` [m].
        rotation_error: Per-pose ``log3(R_pred^T R_meas)``, shape ``(m, 3)`` [rad], or None.
    """

    residual: np.ndarray
    jacobian: np.ndarray | None
    position_error: np.ndarray
    rotation_error: np.ndarray | None


class PoseBlock:
    """Rows of a pose set (poses or points of the measured frame) under a calibration model.

    Args:
        model: The calibration model.
        poses: The measured poses (of the model's robot).
        name: What the rows are (``poses``, ``verification``, ...).

    Raises:
        DataError: ``poses`` belongs to another robot.
    """

    measurement = True

    def __init__(self, model: CalibrationModel, poses: PoseSet, name: str = "poses"):
        model.check_poses(poses)
        self.model = model
        self.poses = poses
        self.name = name
        # residuals of the last parameter vectors, with the model and poses they were made with
        self._recent: dict[bytes, tuple[CalibrationModel, PoseSet, Evaluation]] = {}

    def __repr__(self) -> str:
        kind = "points" if self.poses.position_only else "poses"
        return f"PoseBlock({len(self.poses)} {kind}, source={self.poses.source!r})"

    @property
    def rows_per_pose(self) -> int:
        """3 for points, 6 for full poses."""
        return 3 if self.poses.position_only else 6

    def evaluate(self, theta: np.ndarray, columns: np.ndarray, jacobian: bool = True, kinematic: bool = False) -> Rows:
        """Rows (see the module docstring) and their Jacobian over ``columns``."""
        ev = self.evaluation(theta, columns, jacobian, kinematic)
        return Rows(ev.residual, ev.jacobian)

    def rows_function(
        self, columns: np.ndarray, jacobian: bool = True, kinematic: bool = False
    ) -> Callable[[np.ndarray], Rows]:
        """:meth:`evaluate` with the columns and flags fixed, prepared once: ``theta -> Rows``.

        What :meth:`pincal.residuals.Problem.function` calls again and again: the compiled
        kernel's pass (its checks, the output layout, the C call's arguments) is made here, once
        for a solve's evaluations. A subclass with its own rows (:meth:`evaluate` or
        :meth:`evaluation` overridden) has its own :meth:`evaluate` called.
        """
        if self._overridden():
            return lambda theta: self.evaluate(theta, columns, jacobian, kinematic)
        run = self._evaluator(columns, jacobian, kinematic)

        def rows(theta: np.ndarray) -> Rows:
            ev = run(theta)
            return Rows(ev.residual, ev.jacobian)

        return rows

    def compiled_loop(self, columns: np.ndarray, theta: np.ndarray) -> KernelLoop | None:
        """Levenberg-Marquardt's loop in C++ over these rows (``theta[columns]`` the variables), or None.

        None without the kernel, for a subclass with its own rows, and above
        ``COMPILED_LOOP_ROWS`` rows (see :func:`pincal.solvers.levenberg_marquardt`).
        """
        if not self.has_compiled_loop():
            return None
        cols = np.asarray(columns, dtype=int)
        run = self._pass(cols, True, False)
        return None if run is None else KernelLoop(self, run, theta, cols)

    def analysis_evaluation(
        self, theta: np.ndarray, columns: np.ndarray, both: bool = True
    ) -> tuple[Evaluation, np.ndarray | None]:
        """The identifiability analysis's evaluation (kinematic Jacobian) and the measured Jacobian.

        The measured one comes from the same compiled pass, with ``both`` and for a set the
        compiled loop solves (:meth:`compiled_loop`), whose start it is; else None (a large set
        keeps one Jacobian alive at a time; without the kernel, or for a subclass, it is not made).
        """
        cols = np.asarray(columns, dtype=int)
        if not (both and self.has_compiled_loop()):
            return self.evaluation(theta, cols, jacobian=True, kinematic=True), None
        theta = np.asarray(theta, dtype=float)
        run = self._pass(cols, True, True, both=True)
        assert run is not None
        out = run(theta)
        return self._remember(theta.tobytes(), _evaluation_of(out), self.model, self.poses), out["J_other"]

    def _overridden(self) -> bool:
        """Whether a subclass gives its own rows (:meth:`evaluate` or :meth:`evaluation`)."""
        return type(self).evaluate is not PoseBlock.evaluate or type(self).evaluation is not PoseBlock.evaluation

    def has_compiled_loop(self) -> bool:
        """Whether :meth:`compiled_loop` runs for this block (kernel, size, no rows of a subclass's own)."""
        small = len(self.poses) * self.rows_per_pose <= COMPILED_LOOP_ROWS
        return small and not self._overridden() and self.model.compiled

    def evaluation(
        self, theta: np.ndarray, columns: np.ndarray | None = None, jacobian: bool = True, kinematic: bool = False
    ) -> Evaluation:
        """Residuals, per-pose errors and (optionally) the exact Jacobian at ``theta``.

        With ``kinematic=True`` the rotation rows of the Jacobian are those of the prediction
        alone (``-L w``, as if ``R_e = I``): independent of the measurements, which is what the
        identifiability analysis should see. ``columns`` restricts the Jacobian to those
        parameter indices (default: all).
        """
        theta = np.asarray(theta, dtype=float)
        if not jacobian:
            known = self._known(theta.tobytes())
            if known is not None:
                return known
        return self._evaluator(columns, jacobian, kinematic)(theta)

    def _known(self, key: bytes) -> Evaluation | None:
        known = self._recent.get(key)
        return known[2] if known is not None and known[0] is self.model and known[1] is self.poses else None

    def _pass(self, cols: np.ndarray, jacobian: bool, kinematic: bool, both: bool = False) -> Pass | None:
        """The model's compiled pass over this pose set (None without the kernel)."""
        poses = self.poses
        rotation = None if poses.position_only else poses.rotation
        return self.model.measured_pass(poses.q, poses.position, rotation, cols, jacobian, kinematic, both=both)

    def _evaluator(
        self, columns: np.ndarray | None, jacobian: bool, kinematic: bool
    ) -> Callable[[np.ndarray], Evaluation]:
        model, poses = self.model, self.poses
        cols = np.arange(len(model.parameters)) if columns is None else np.asarray(columns, dtype=int)
        compiled = self._pass(cols, jacobian, kinematic)

        def run(theta: np.ndarray) -> Evaluation:
            theta = np.asarray(theta, dtype=float)
            key = theta.tobytes()
            if not jacobian:
                known = self._known(key)
                if known is not None:
                    return known
            if compiled is not None:  # the compiled kernel: the same rows in one pass
                ev = _evaluation_of(compiled(theta))
            else:
                ev = _python_evaluation(model, poses, theta, cols, jacobian, kinematic)
            return self._remember(key, ev, model, poses)

        return run

    def _remember(self, key: bytes, ev: Evaluation, model: CalibrationModel, poses: PoseSet) -> Evaluation:
        """Keep the residuals of the last two parameter vectors (not the Jacobian), and return ``ev``.

        The residuals and errors are made read-only (they may be handed out again). A pose set
        is immutable (its arrays are read-only): one changed in place after making them
        writable again is not seen by this memory (nor by the model's configuration cache).

        The statistics ask for the residuals at the start and at the solution, which the
        analysis and the solve have just evaluated; the residuals do not depend on whether the
        Jacobian was computed with them (the same arithmetic). Large sets are not remembered
        (above ``REMEMBER_ROWS`` rows two entries would hold ~200 MB at 1,000,000 poses; one
        more evaluation costs little beside their solve).
        """
        for a in (ev.residual, ev.position_error, ev.rotation_error):  # (read-only at every size)
            if a is not None:
                a.setflags(write=False)
        if ev.residual.size > REMEMBER_ROWS:
            return ev
        recent = dict(self._recent)  # (replaced whole: readers in other threads see one or the other)
        recent.pop(key, None)
        recent[key] = (model, poses, Evaluation(ev.residual, None, ev.position_error, ev.rotation_error))
        while len(recent) > 2:
            del recent[next(iter(recent))]
        self._recent = recent
        return ev


class KernelLoop:
    """Levenberg-Marquardt's loop in C++ over a pose block (:meth:`PoseBlock.compiled_loop`).

    A :class:`pincal.residuals.base.CompiledLoop`, made for one solve. After a call, ``rows`` holds the residual and
    Jacobian at the solution when the loop's last evaluation was there (else None), and the
    block remembers the residuals there (:meth:`PoseBlock._remember`).
    """

    def __init__(self, block: PoseBlock, run: Pass, theta: np.ndarray, columns: np.ndarray):
        self._block, self._model, self._poses = block, block.model, block.poses
        self._run = run
        self._theta = np.array(theta, dtype=float)
        self._columns = columns
        self.rows: Rows | None = None
        #: The residual and Jacobian at the start, when already evaluated (the identifiability
        #: analysis's pass): the loop does not evaluate them again.
        self.start: tuple[np.ndarray, np.ndarray] | None = None

    def __call__(
        self, box: Box, options: tuple[float, ...]
    ) -> tuple[np.ndarray, float, int, int, int, np.ndarray] | None:
        """The loop from ``box.z0`` (see :class:`pincal.residuals.base.CompiledLoop`)."""
        start, self.start = self.start, None  # (used once, and only where it was evaluated)
        if start is not None and not np.array_equal(box.x_start, self._theta[self._columns]):
            start = None
        theta, cols = self._theta, self._columns
        out = self._run.levenberg_marquardt(
            theta, cols, box.z0, box.scale, box.lo, box.hi, box.bounded, options, box.x_start, start
        )
        self.rows = None
        if out is None:
            return None
        x = out["x"]
        assert isinstance(x, np.ndarray)
        if out["final"]:
            theta = self._theta.copy()
            theta[self._columns] = x  # (the point the loop evaluated last)
            ev = _evaluation_of(out)  # type: ignore[arg-type]
            self._block._remember(theta.tobytes(), ev, self._model, self._poses)
            self.rows = Rows(ev.residual, ev.jacobian)
        return x, out["F"], out["iterations"], out["evaluations"], out["status"], out["trace"]  # type: ignore[return-value]


def _evaluation_of(out: dict[str, np.ndarray]) -> Evaluation:
    """The evaluation in a kernel pass's outputs."""
    return Evaluation(out["residual"], out.get("J"), out["e_p"], out.get("e_r"))


def _python_evaluation(
    model: CalibrationModel, poses: PoseSet, theta: np.ndarray, cols: np.ndarray, jacobian: bool, kinematic: bool
) -> Evaluation:
    """:meth:`PoseBlock.evaluation` on the pure-Python path (no kernel)."""
    pred = model.predict_frames(theta, poses.q, cols, twists=jacobian)
    e_p = poses.position - pred.position
    m = len(poses)
    e_r = None
    if not poses.position_only:
        R_e = np.transpose(pred.rotation, (0, 2, 1)) @ poses.rotation
        e_r = log3(R_e)
        residual = np.hstack([e_p, model.length * e_r]).ravel()
    else:
        residual = e_p.ravel()
    if not jacobian:
        return Evaluation(residual, None, e_p, e_r)
    G = pred.twists
    assert G is not None
    k = 3 if poses.position_only else 6
    J = np.empty((m, k, cols.size))
    np.matmul(-pred.rotation, G[:, :3, :], out=J[:, :3, :])
    if not poses.position_only:
        if kinematic:
            J[:, 3:, :] = -model.length * G[:, 3:, :]
        else:
            A = -model.length * (jlog3(R_e, e_r) @ np.transpose(R_e, (0, 2, 1)))
            np.matmul(A, G[:, 3:, :], out=J[:, 3:, :])
    return Evaluation(residual, J.reshape(k * m, cols.size), e_p, e_r)


def evaluate_poses(
    model: CalibrationModel,
    theta: np.ndarray,
    poses: PoseSet,
    jacobian: bool = True,
    kinematic: bool = False,
    columns: np.ndarray | None = None,
) -> Evaluation:
    """Residuals and (optionally) the exact Jacobian of ``poses`` at ``theta`` (see :class:`PoseBlock`)."""
    return PoseBlock(model, poses).evaluation(theta, columns, jacobian, kinematic)
