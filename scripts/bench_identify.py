"""Benchmark the identification of the paper preset: solve time vs. number of poses.

Solves the paper problem (20 free parameters, Table 4 "Updated" truth, Polaris-like noise) at
60, 600, 6,000 and 60,000 poses with the analytic Jacobian, and with a central
finite-difference Jacobian for comparison; prints medians over repeats and the ratio.

Usage::

    python scripts/bench_identify.py [--sizes 60 600 6000 60000] [--repeats 5] [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time

import numpy as np

from pincal.calibrate import calibrate
from pincal.calibration_model import CalibrationModel
from pincal.paper_data import PAPER_UPDATED
from pincal.presets import paper_preset
from pincal.residuals import Evaluation, PoseBlock
from pincal.robot import load_linkage
from pincal.synthetic import sample_configurations, simulate_pose_set


class FiniteDifferenceBlock(PoseBlock):
    """The same pose rows with a central-difference Jacobian (2 n residual evaluations)."""

    def evaluation(self, theta, columns=None, jacobian=True, kinematic=False):  # type: ignore[no-untyped-def]  # noqa: ARG002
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


def _time_solve(model: CalibrationModel, block: PoseBlock, repeats: int) -> tuple[float, float, int]:
    times, rms, iters = [], 0.0, 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = calibrate(model, block)
        times.append(time.perf_counter() - t0)
        rms, iters = res.identification[1].rms_translation, res.solver.iterations
    return statistics.median(times), rms, iters


def _time_jacobian(block: PoseBlock, cols: np.ndarray, repeats: int) -> float:
    theta = block.model.parameters.nominal
    times = []
    for _ in range(max(3, repeats)):
        t0 = time.perf_counter()
        block.evaluation(theta, cols, jacobian=True)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> int:
    """Run the benchmark and print a Markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[60, 600, 6000, 60000])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--fd-max", type=int, default=6000, help="largest size also run with FD")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    robot = load_linkage()
    model = CalibrationModel(robot, paper_preset(robot))
    truth = model.parameters.values(PAPER_UPDATED)
    rng = np.random.default_rng(args.seed)
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"{platform.platform()}"
    )
    print("calibrate() wall time (identifiability + solve + uncertainty), median of repeats\n")
    print(
        "| poses | solve, analytic [s] | iterations | RMS after [mm] | solve, finite differences [s] | ratio "
        "| one Jacobian, analytic [ms] | one Jacobian, FD [ms] | ratio |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for n in args.sizes:
        q = sample_configurations(model, n, rng)
        poses = simulate_pose_set(model, truth, q, rng, 0.35e-3, 3.5e-3)
        reps = args.repeats if n <= 6000 else max(1, args.repeats // 2)
        exact, fd_block = PoseBlock(model, poses), FiniteDifferenceBlock(model, poses)
        t_a, rms, it = _time_solve(model, exact, reps)
        cols = np.flatnonzero(model.parameters.free_mask)
        j_a = _time_jacobian(exact, cols, reps)
        if n <= args.fd_max:
            t_f, _, _ = _time_solve(model, fd_block, max(1, reps // 2))
            j_f = _time_jacobian(fd_block, cols, max(1, reps // 2))
            fd = f"{t_f:.4f} | {t_f / t_a:.1f}x | {j_a * 1e3:.2f} | {j_f * 1e3:.2f} | {j_f / j_a:.1f}x"
        else:
            fd = f"- | - | {j_a * 1e3:.2f} | - | -"
        print(f"| {n} | {t_a:.4f} | {it} | {rms * 1e3:.3f} | {fd} |")
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
