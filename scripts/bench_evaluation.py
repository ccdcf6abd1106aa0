"""One residual + Jacobian evaluation against its floors: the loops over Pinocchio's kinematics.

The paper preset (20 free columns) on the linkage, poses uniform in the joint limits. Timings
interleaved pair by pair (the machine's speed drifts; a ratio within a pair does not):

* ``pincal``: :meth:`pincal.residuals.PoseBlock.evaluation` with the Jacobian (residuals, the
  exact identification Jacobian of the free columns), as pincal runs it: the compiled kernel
  (``pincal/_kernel.cpp``) when it was built, with ``PINCAL_THREADS`` threads (default: all);
* ``1 thread``: the same with the kernel on one thread;
* ``Python path``: the same evaluation on the pure-Python path (``PINCAL_KERNEL=python``);
* ``C++ pass``: the kernel's own pass alone (one thread, inputs prepared beforehand): the
  batched C++ loop over Pinocchio that computes the same residual and Jacobian;
* ``floor``: the bare Python loop over Pinocchio's ``forwardKinematics`` +
  ``updateFramePlacement`` + ``computeFrameKinematicRegressor`` on the same twin and
  configurations (what any Python evaluation needs at least).

The ratio is pincal's time over the lower of the two floors (C++ pass, Python loop).

Usage::

    python scripts/bench_evaluation.py [--sizes 60 6000 60000] [--repeats 7] [--seed 0]
"""

from __future__ import annotations

import argparse
import functools
import os
import statistics
import time

import numpy as np
import pinocchio as pin
from _paper_bench import PaperProblem, machine

from pincal import kernel
from pincal.calibration_model import CalibrationModel
from pincal.residuals import PoseBlock


def floor_loop(model: pin.Model, q_twin: np.ndarray, frame: int, regressor: bool) -> float:
    """Seconds of the bare loop over the configurations."""
    data = model.createData()
    fk, place, reg, local = (
        pin.forwardKinematics,
        pin.updateFramePlacement,
        pin.computeFrameKinematicRegressor,
        pin.LOCAL,
    )
    t0 = time.perf_counter()
    for q in q_twin:
        fk(model, data, q)
        place(model, data, frame)
        if regressor:
            reg(model, data, frame, local)
    return time.perf_counter() - t0


def _timed(f) -> float:  # type: ignore[no-untyped-def]
    t0 = time.perf_counter()
    f()
    return time.perf_counter() - t0


def _one_thread(f) -> float:  # type: ignore[no-untyped-def]
    before = os.environ.get("PINCAL_THREADS")
    os.environ["PINCAL_THREADS"] = "1"
    try:
        return _timed(f)
    finally:
        if before is None:
            del os.environ["PINCAL_THREADS"]
        else:
            os.environ["PINCAL_THREADS"] = before


def _cxx_pass(model: CalibrationModel, block: PoseBlock, cols: np.ndarray) -> float:
    """Seconds of the kernel's own pass (one thread) in one evaluation; NaN without the kernel."""
    if model.kernel is None:
        return float("nan")
    _one_thread(functools.partial(block.evaluation, model.parameters.nominal, cols))
    return model.kernel.last_seconds


def main() -> int:
    """Print one Markdown row per size."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[60, 6000, 60000])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    problem = PaperProblem(args.seed)
    robot, model = problem.robot, problem.model
    ps = model.parameters
    with kernel.use(False):
        python_model = CalibrationModel(robot, ps)
    cols = np.flatnonzero(ps.free_mask)
    print(machine())
    print(f"compiled kernel: {'yes' if model.compiled else 'no (not built)'}; threads: {kernel.threads()}")
    print(
        "\n| poses | pincal [ms] | 1 thread [ms] | Python path [ms] | C++ pass [ms] | floor: Python loop [ms] "
        "| pincal / lower floor | FK only [ms] |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    for n in args.sizes:
        poses = problem.poses(n)
        block, slow = PoseBlock(model, poses), PoseBlock(python_model, poses)
        twin = model.apply(ps.nominal)
        frame = twin.getFrameId(robot.frame)
        q_twin = robot.expand_many(poses.q)
        block.evaluation(ps.nominal, cols)  # warm the buffers
        slow.evaluation(ps.nominal, cols)
        reps = args.repeats if n <= 6000 else max(3, args.repeats // 2)
        rows: dict[str, list[float]] = {k: [] for k in ("ours", "one", "python", "cxx", "floor", "fk")}
        for _ in range(reps):
            fast_eval = functools.partial(block.evaluation, ps.nominal, cols)
            rows["ours"].append(_timed(fast_eval))
            rows["one"].append(_one_thread(fast_eval))
            rows["python"].append(_timed(functools.partial(slow.evaluation, ps.nominal, cols)))
            rows["cxx"].append(_cxx_pass(model, block, cols))
            rows["floor"].append(floor_loop(twin, q_twin, frame, True))
            rows["fk"].append(floor_loop(twin, q_twin, frame, False))
        ratio = statistics.median(
            a / min(b, c) if c == c else a / b for a, b, c in zip(rows["ours"], rows["floor"], rows["cxx"], strict=True)
        )
        med = {k: statistics.median(v) * 1e3 for k, v in rows.items()}
        print(
            f"| {n} | {med['ours']:.3f} | {med['one']:.3f} | {med['python']:.3f} | {med['cxx']:.3f} "
            f"| {med['floor']:.3f} | {ratio:.2f}x | {med['fk']:.3f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
