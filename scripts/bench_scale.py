"""Benchmark reading, checking and calibrating large pose sets through the command line.

For each size N, writes a pose set of N simulated linkage poses (paper preset, truth = Table 4
"Updated", 0.35 mm / 3.5 mrad noise, configurations uniform in the joint limits) to a temporary
folder and times ``pincal calibrate FILE -q`` as a subprocess: wall time and peak resident set
size of that process (``os.wait4``), medians over repeats. One more run without ``-q`` records
the longest silence on stderr (the longest stretch without a progress line, from the start to
the exit). In-process timings of the three steps (``read_pose_set``, ``find_duplicates``,
``calibrate``) show where the time goes.

Usage::

    python scripts/bench_scale.py [--sizes 60 6000 60000 200000] [--repeats 3] [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from _paper_bench import PaperProblem, machine

from pincal.calibration.identify import calibrate
from pincal.kinds.pose_set import find_duplicates, read_pose_set, write_pose_set
from pincal.model.calibration_model import CalibrationModel


def _pincal() -> list[str]:
    """The command that runs pincal with this interpreter."""
    return [sys.executable, "-m", "pincal.cli"]


def _run_quiet(path: Path) -> tuple[float, float]:
    """Wall time [s] and peak RSS [MiB] of ``pincal calibrate PATH -q``."""
    with tempfile.TemporaryFile() as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen([*_pincal(), "calibrate", str(path), "-q"], stdout=subprocess.DEVNULL, stderr=err)
        # wait4 gives the rusage of this child alone (RUSAGE_CHILDREN is a maximum over all of them)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        if proc.returncode != 0:
            err.seek(0)
            raise RuntimeError(f"pincal calibrate {path} exited {proc.returncode}: {err.read().decode()[-2000:]}")
    # ru_maxrss is in KiB on Linux, bytes on macOS
    rss = usage.ru_maxrss / (2**20 if sys.platform == "darwin" else 2**10)
    return wall, rss


def _longest_silence(path: Path) -> tuple[float, int]:
    """Longest gap [s] between stderr lines of ``pincal calibrate PATH`` (start and exit count), and the lines."""
    t0 = time.perf_counter()
    stamps = [t0]
    proc = subprocess.Popen(
        [*_pincal(), "calibrate", str(path)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    assert proc.stderr is not None
    lines = 0
    for _ in proc.stderr:
        stamps.append(time.perf_counter())
        lines += 1
    proc.wait()
    stamps.append(time.perf_counter())
    if proc.returncode != 0:
        raise RuntimeError(f"pincal calibrate {path} exited {proc.returncode}")
    return float(np.max(np.diff(stamps))), lines


def _in_process(path: Path, model: CalibrationModel) -> tuple[float, float, float]:
    """Seconds of read_pose_set, find_duplicates and calibrate, in this process."""
    t0 = time.perf_counter()
    poses = read_pose_set(path, model.robot.joint_names)
    t1 = time.perf_counter()
    find_duplicates(poses)
    t2 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        calibrate(model, poses)
    return t1 - t0, t2 - t1, time.perf_counter() - t2


def main() -> int:
    """Run the benchmark and print a Markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[60, 6000, 60000, 200000], help="pose counts")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs of pincal calibrate per size")
    parser.add_argument("--seed", type=int, default=0, help="random seed of the configurations and noise")
    args = parser.parse_args()
    if args.repeats < 1 or min(args.sizes) < 20:
        parser.error("--repeats must be >= 1 and every size >= 20 (the paper preset has 20 free parameters)")

    problem = PaperProblem(args.seed)
    model = problem.model
    print(machine())
    print(f"pincal calibrate FILE -q (paper preset), median of {args.repeats} runs; seed {args.seed}\n")
    print(
        "| poses | file [MB] | wall [s] | peak RSS [MiB] | longest silence [s] | stderr lines "
        "| read [s] | duplicates [s] | calibrate() [s] |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    folder = Path(tempfile.mkdtemp(prefix="pincal-bench-scale-"))
    try:
        for n in args.sizes:
            path = folder / f"poses_{n}.csv"
            write_pose_set(path, problem.poses(n))
            runs = [_run_quiet(path) for _ in range(args.repeats)]
            wall = statistics.median(r[0] for r in runs)
            rss = statistics.median(r[1] for r in runs)
            silence, lines = _longest_silence(path)
            t_read, t_dup, t_cal = _in_process(path, model)
            size = path.stat().st_size / 1e6
            print(
                f"| {n} | {size:.1f} | {wall:.2f} | {rss:.0f} | {silence:.1f} | {lines} "
                f"| {t_read:.3f} | {t_dup:.3f} | {t_cal:.2f} |"
            )
            sys.stdout.flush()
            path.unlink()
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
