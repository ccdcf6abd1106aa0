"""numpy's default BLAS threads against one thread: whole ``pincal calibrate`` processes, interleaved.

A user runs pincal with numpy's default threading (OpenBLAS: one thread per core); pincal's
own figures should hold there. For each size (UR5 pose sets simulated by ``pincal simulate``,
seed 1), ``pincal calibrate --robot ur5 --preset placements`` runs as a fresh process with the
environment as it is and with ``OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1``, in turn (after one
warm-up pair); the table gives the medians and the median of the per-pair ratios default / one.

    python scripts/bench_threads.py [--sizes 60 600 6000 60000] [--repeats 5] [--pincal PATH]
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ONE = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _run(cmd: list[str], env: dict[str, str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[60, 600, 6000, 60000])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument(
        "--pincal", default=shutil.which("pincal") or "pincal", help="the pincal to time (default: on PATH)"
    )
    args = ap.parse_args()
    default_env = {k: v for k, v in os.environ.items() if k not in ONE}
    one_env = {**default_env, **ONE}
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}; "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; {args.repeats} pairs after one warm-up pair"
    )
    print("| poses | default threads [s] | one thread [s] | default / one |")
    print("|---:|---:|---:|---:|")
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.sizes:
            out = Path(tmp) / f"ur5_{n}"
            subprocess.run(
                [args.pincal, "-q", "simulate", "--robot", "ur5", "--kind", "pose", "--poses", str(n), "--seed", "1",
                 "--out", str(out)],
                check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            )  # fmt: skip
            cmd = [args.pincal, "-q", "calibrate", str(out / "identification.csv"), "--robot", "ur5",
                   "--preset", "placements"]  # fmt: skip
            _run(cmd, default_env), _run(cmd, one_env)
            times: dict[str, list[float]] = {"default": [], "one": []}
            ratios = []
            for _ in range(args.repeats):
                a, b = _run(cmd, default_env), _run(cmd, one_env)
                times["default"].append(a)
                times["one"].append(b)
                ratios.append(a / b)
            print(
                f"| {n} | {statistics.median(times['default']):.3f} | {statistics.median(times['one']):.3f} | "
                f"{statistics.median(ratios):.2f} |",
                flush=True,
            )
    sys.stdout.flush()


if __name__ == "__main__":
    main()
