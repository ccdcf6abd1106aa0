"""One residual + Jacobian evaluation against its floor: the bare loop over Pinocchio's kinematics.

The paper preset (20 free columns) on the linkage, poses uniform in the joint limits. Timings
interleaved pair by pair (the machine's speed drifts; a ratio within a pair does not):

* ``pincal``: :meth:`pincal.kinds.PoseBlock.evaluation` with the Jacobian (residuals, the
  exact identification Jacobian of the free columns), in one workspace made beforehand (as a
  solve runs it);
* ``floor``: the bare Python loop over Pinocchio's ``forwardKinematics`` +
  ``computeFrameKinematicRegressor`` on the same twin and configurations (what any evaluation
  through Pinocchio's Python bindings needs at least);
* ``FK only``: the loop over ``forwardKinematics`` + ``updateFramePlacement`` (a residual-only
  evaluation's floor).

Usage::

    python scripts/bench_evaluation.py [--sizes 60 6000 60000] [--repeats 7] [--seed 0]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import pinocchio as pin
from _paper_bench import PaperProblem, machine

from pincal.kinds.pose_block import PoseBlock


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
        if regressor:
            reg(model, data, frame, local)
        else:
            place(model, data, frame)
    return time.perf_counter() - t0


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
    cols = np.flatnonzero(ps.free_mask)
    print(machine())
    print("\n| poses | pincal [ms] | floor: FK + regressor loop [ms] | pincal / floor | FK only [ms] |")
    print("|---:|---:|---:|---:|---:|")
    for n in args.sizes:
        poses = problem.poses(n)
        run = PoseBlock(model, poses).rows_function(cols)
        twin = model.apply(ps.nominal)
        frame = twin.getFrameId(robot.frame)
        q_twin = robot.expand_many(poses.q)
        run(ps.nominal)  # (the workspace's buffers touched once)
        reps = args.repeats if n <= 6000 else max(3, args.repeats // 2)
        rows: dict[str, list[float]] = {k: [] for k in ("ours", "floor", "fk")}
        for _ in range(reps):
            t0 = time.perf_counter()
            run(ps.nominal)
            rows["ours"].append(time.perf_counter() - t0)
            rows["floor"].append(floor_loop(twin, q_twin, frame, True))
            rows["fk"].append(floor_loop(twin, q_twin, frame, False))
        ratio = statistics.median(a / b for a, b in zip(rows["ours"], rows["floor"], strict=True))
        med = {k: statistics.median(v) * 1e3 for k, v in rows.items()}
        print(f"| {n} | {med['ours']:.3f} | {med['floor']:.3f} | {ratio:.2f}x | {med['fk']:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
