"""Levenberg-Marquardt's stopping: iterations, evaluations and time per seed and BLAS thread setting.

The paper problem (20 free parameters, Table 4 "Updated" truth, 0.35 mm / 3.5 mrad noise) at
``--poses`` poses uniform in the joint limits, one problem per seed, solved by
``pincal.calibrate`` (method ``lm``) in a fresh process per run so that the BLAS thread count
(``OPENBLAS_NUM_THREADS``, ``OMP_NUM_THREADS``, ``MKL_NUM_THREADS``) takes effect. A stopping
rule that does not spend evaluations in rounding noise gives the same iteration count, status
and cost (to rounding) whatever the thread setting.

Usage::

    python scripts/bench_stopping.py [--poses 60000] [--seeds 0 1 2 3 4] [--threads 1 2]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

from _paper_bench import machine

_RUN = """
import json, logging, sys, time
sys.path.insert(0, sys.argv[3])  # this script's folder: _paper_bench
import pincal
from _paper_bench import PaperProblem
from pincal.kinds.pose_block import PoseBlock

logging.getLogger("pincal").setLevel(logging.ERROR)
n, seed = int(sys.argv[1]), int(sys.argv[2])
problem = PaperProblem(seed)
model = problem.model
poses = problem.poses(n)
t0 = time.perf_counter()
res = pincal.calibrate(model, PoseBlock(model, poses))
wall = time.perf_counter() - t0
s = res.solver
print(json.dumps({"iterations": s.iterations, "evaluations": s.evaluations, "status": s.status,
                  "cost": s.cost, "seconds": s.seconds, "wall": wall}))
"""


def run(poses: int, seed: int, threads: int) -> dict:
    """One solve in a fresh process with ``threads`` BLAS threads."""
    env = dict(os.environ)
    for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env[name] = str(threads)
    out = subprocess.run(
        [sys.executable, "-c", _RUN, str(poses), str(seed), str(Path(__file__).resolve().parent)],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    """Print one Markdown row per seed."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--poses", type=int, default=60000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args()
    print(machine())
    print(f"paper problem, {args.poses} poses; per BLAS thread setting: iterations / evaluations / status\n")
    head = " | ".join(f"{t} thread{'s' if t > 1 else ''}" for t in args.threads)
    print(f"| seed | {head} | cost spread [relative] | solve [s] (first setting) |")
    print("|---:|" + "---|" * len(args.threads) + "---:|---:|")
    for seed in args.seeds:
        runs = [run(args.poses, seed, t) for t in args.threads]
        costs = [r["cost"] for r in runs]
        spread = (max(costs) - min(costs)) / max(costs)
        cells = " | ".join(f"{r['iterations']} / {r['evaluations']} / {r['status']}" for r in runs)
        print(f"| {seed} | {cells} | {spread:.1e} | {runs[0]['seconds']:.2f} |")
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
