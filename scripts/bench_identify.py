"""Benchmark the identification of the paper preset: solve time vs. number of poses.

Solves the paper problem (20 free parameters, Table 4 "Updated" truth, Polaris-like noise) at
60, 600, 6,000 and 60,000 poses with the analytic Jacobian, and with a central
finite-difference Jacobian for comparison; prints medians over repeats and the ratio. The
analytic and FD solves alternate (each analytic solve follows an FD one); "solve alone" repeats
the analytic solve back to back for about ``--alone-seconds`` (warm caches).

Usage::

    python scripts/bench_identify.py [--sizes 60 600 6000 60000] [--repeats 5] [--seed 0]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from functools import partial

import numpy as np
from _paper_bench import PaperProblem, machine

from pincal.calibration.identify import calibrate
from pincal.kinds.pose_block import Evaluation, PoseBlock
from pincal.model.calibration_model import CalibrationModel


class FiniteDifferenceBlock(PoseBlock):
    """The same pose rows with a central-difference Jacobian (2 n residual evaluations)."""

    def evaluation(
        self,
        theta: np.ndarray,
        columns: np.ndarray | None = None,
        jacobian: bool = True,
        kinematic: bool = False,  # noqa: ARG002 -- central differences of the data, whatever is asked
    ) -> Evaluation:
        """Residuals, with the Jacobian by central differences (of the data: ``kinematic`` is ignored)."""
        base = super().evaluation(theta, jacobian=False)
        if not jacobian:
            return base
        h = 1e-7
        cols = np.arange(len(theta)) if columns is None else np.asarray(columns)
        J = np.empty((base.residual.size, cols.size))
        for j, k in enumerate(cols):
            tp, tm = np.array(theta, dtype=float), np.array(theta, dtype=float)
            tp[k] += h
            tm[k] -= h
            rp = super().evaluation(tp, jacobian=False).residual
            J[:, j] = (rp - super().evaluation(tm, jacobian=False).residual) / (2 * h)
        return Evaluation(base.residual, J, base.position_error, base.rotation_error)


def _solve_time(model: CalibrationModel, block: PoseBlock) -> tuple[float, float, int]:
    t0 = time.perf_counter()
    res = calibrate(model, block)
    return time.perf_counter() - t0, res.identification[1].rms_translation, res.solver.iterations


def _solve(model: CalibrationModel, block: PoseBlock) -> float:
    return _solve_time(model, block)[0]


def _jacobian_time(block: PoseBlock, cols: np.ndarray) -> float:
    t0 = time.perf_counter()
    block.evaluation(block.model.parameters.nominal, cols, jacobian=True)
    return time.perf_counter() - t0


def _paired(a: Callable[[], float], b: Callable[[], float], repeats: int) -> tuple[float, float, float]:
    """Medians of ``a()`` and ``b()`` run interleaved, and the median of the per-pair ratios b/a."""
    pairs = [(a(), b()) for _ in range(repeats)]
    ta, tb = [x for x, _ in pairs], [y for _, y in pairs]
    return statistics.median(ta), statistics.median(tb), statistics.median(y / x for x, y in pairs)


def main() -> int:
    """Run the benchmark and print a Markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[60, 600, 6000, 60000])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--fd-max", type=int, default=6000, help="largest size also run with FD")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--alone-seconds", type=float, default=0.5, help="time spent on the back-to-back solves of each size"
    )
    args = parser.parse_args()

    problem = PaperProblem(args.seed)
    model = problem.model
    print(machine())
    print(
        "calibrate() wall time (identifiability + solve + uncertainty), median of repeats;\n"
        "analytic and FD run interleaved, ratios are medians of per-pair ratios\n"
    )
    print(
        "| poses | solve, analytic [s] | iterations | RMS after [mm] | solve, finite differences [s] | ratio "
        "| one Jacobian, analytic [ms] | one Jacobian, FD [ms] | ratio | solve alone [s] |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for n in args.sizes:
        poses = problem.poses(n)
        reps = args.repeats if n <= 6000 else max(1, args.repeats // 2)
        exact, fd_block = PoseBlock(model, poses), FiniteDifferenceBlock(model, poses)
        cols = np.flatnonzero(model.parameters.free_mask)
        _, rms, it = _solve_time(model, exact)
        if n <= args.fd_max:
            t_a, t_f, ratio = _paired(partial(_solve, model, exact), partial(_solve, model, fd_block), reps)
            j_a, j_f, j_ratio = _paired(
                partial(_jacobian_time, exact, cols), partial(_jacobian_time, fd_block, cols), reps
            )
            fd = f"{t_f:.4f} | {ratio:.1f}x | {j_a * 1e3:.2f} | {j_f * 1e3:.2f} | {j_ratio:.1f}x"
        else:
            t_a = statistics.median(_solve_time(model, exact)[0] for _ in range(reps))
            j_a = statistics.median(_jacobian_time(exact, cols) for _ in range(max(3, reps)))
            fd = f"- | - | {j_a * 1e3:.2f} | - | -"
        # the same solve repeated back to back (warm caches), for about --alone-seconds
        count = max(reps, min(1000, int(args.alone_seconds / max(t_a, 1e-6))))
        alone = statistics.median(_solve(model, exact) for _ in range(count))
        print(f"| {n} | {t_a:.4f} | {it} | {rms * 1e3:.3f} | {fd} | {alone:.4f} |")
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
