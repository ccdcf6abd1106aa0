"""Benchmark Levenberg-Marquardt's loop in C++ against the Python loop, by pose-set size.

The paper problem (as ``bench_identify.py``) at each size: ``calibrate()`` with the compiled
loop (``pincal.residuals.pose.COMPILED_LOOP_ROWS`` raised above the size) and with the Python
loop (the threshold at 0: the same kernel evaluations, the loop's bookkeeping in Python and
``J^T J`` in numpy's BLAS), interleaved pair by pair; medians and the median of the per-pair
ratios. Where the ratio crosses 1 is where ``COMPILED_LOOP_ROWS`` belongs.

Usage::

    python scripts/bench_loop.py [--sizes 60 200 600 1000 2000 6000] [--pairs 15]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

from _paper_bench import PaperProblem, machine

import pincal.residuals.pose as pose_module
from pincal import kernel
from pincal.calibrate import calibrate
from pincal.residuals import PoseBlock


def _timed(model, block: PoseBlock, rows: int, repeats: int) -> tuple[float, int]:  # type: ignore[no-untyped-def]
    """Median wall time of ``repeats`` calibrations with ``COMPILED_LOOP_ROWS = rows``, and the iterations."""
    pose_module.COMPILED_LOOP_ROWS = rows
    calibrate(model, block)  # warm
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = calibrate(model, block)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), result.solver.iterations


def main() -> int:
    """Print a Markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[60, 200, 600, 1000, 2000, 6000])
    parser.add_argument("--pairs", type=int, default=15)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if not kernel.enabled():
        print("the compiled kernel is not built or is switched off: there is no compiled loop to time")
        return 0
    problem = PaperProblem(args.seed)
    model = problem.model
    print(machine())
    print("calibrate() with the compiled LM loop and with the Python loop, interleaved; median of pairs\n")
    print("| poses | rows | compiled loop [ms] | Python loop [ms] | compiled / Python | iterations |")
    print("|---:|---:|---:|---:|---:|---|")
    default = pose_module.COMPILED_LOOP_ROWS
    try:
        for n in args.sizes:
            block = PoseBlock(model, problem.poses(n))
            rows = n * block.rows_per_pose
            repeats = max(3, 600 // n)
            pairs = [(_timed(model, block, rows, repeats), _timed(model, block, 0, repeats)) for _ in range(args.pairs)]
            fast = statistics.median(a[0] for a, _ in pairs)
            slow = statistics.median(b[0] for _, b in pairs)
            ratio = statistics.median(a[0] / b[0] for a, b in pairs)
            its = sorted({a[1] for a, _ in pairs} | {b[1] for _, b in pairs})
            print(f"| {n} | {rows} | {fast * 1e3:.3f} | {slow * 1e3:.3f} | {ratio:.2f} | {', '.join(map(str, its))} |")
            sys.stdout.flush()
    finally:
        pose_module.COMPILED_LOOP_ROWS = default
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
