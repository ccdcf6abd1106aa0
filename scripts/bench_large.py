"""Time and peak memory of one ``calibrate()`` on very large pose sets, each in a fresh process.

The paper problem of ``_paper_bench.py`` (20 free parameters, truth = Table 4 "Updated", the
benchmark noise). This process simulates the poses and saves them (``.npz``); a child process
loads them and runs ``pincal.calibrate`` once, so its peak resident set size (``ru_maxrss``) is
that of the poses plus the calibration, not of the simulation. Reported: load and calibrate wall
times, LM iterations and evaluations, the RMS position error after, the child's peak RSS.

Usage::

    python scripts/bench_large.py [--sizes 60000 1000000] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from _paper_bench import PaperProblem, machine

CHILD = """
import json, logging, resource, sys, time
import numpy as np
logging.getLogger("pincal").setLevel(logging.ERROR)
sys.path.insert(0, {scripts!r})
from _paper_bench import PaperProblem
from pincal.calibration.identify import calibrate
from pincal.kinds.pose_set import PoseSet
from pincal.kinds.pose_block import PoseBlock
t0 = time.perf_counter()
d = np.load({path!r})
problem = PaperProblem(0)
poses = PoseSet(problem.robot.joint_names, tuple(str(i) for i in range(len(d["q"]))), d["q"], d["p"], d["quat"])
t1 = time.perf_counter()
res = calibrate(problem.model, PoseBlock(problem.model, poses))
t2 = time.perf_counter()
print(json.dumps({{
    "load": t1 - t0, "calibrate": t2 - t1, "iterations": res.solver.iterations,
    "evaluations": res.solver.evaluations, "rms_mm": 1e3 * res.identification[1].rms_translation,
    "peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
}}))
"""


def main() -> int:
    """Print one Markdown row per size."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[60000, 1000000])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print(machine())
    print("\n| poses | load [s] | calibrate() [s] | iterations / evaluations | RMS after [mm] | peak RSS [MiB] |")
    print("|---:|---:|---:|---:|---:|---:|")
    scripts = str(Path(__file__).resolve().parent)
    with tempfile.TemporaryDirectory() as folder:
        for n in args.sizes:
            poses = PaperProblem(args.seed).poses(n)
            path = str(Path(folder) / f"poses_{n}.npz")
            np.savez(path, q=poses.q, p=poses.position, quat=poses.quaternion)
            del poses
            out = subprocess.run(
                [sys.executable, "-c", CHILD.format(scripts=scripts, path=path)],
                check=True,
                capture_output=True,
                text=True,
            ).stdout
            r = json.loads(out.strip().splitlines()[-1])
            print(
                f"| {n} | {r['load']:.2f} | {r['calibrate']:.2f} | {r['iterations']} / {r['evaluations']} "
                f"| {r['rms_mm']:.3f} | {r['peak_mib']:.0f} |"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
