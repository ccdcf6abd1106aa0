"""A whole ``pincal calibrate`` of a large pose set against one bare pass of Pinocchio, in one run.

The bare pass is what no calibration can avoid: for each configuration, a plain Python loop of
``pin.forwardKinematics`` and ``pin.computeFrameKinematicRegressor`` of the measured frame on
the robot's model (nothing stored). The command reads the CSV, checks it, calibrates
(``--preset placements``) and writes ``--json``. They alternate (command, pass, command, ...)
after one warm-up each; the table gives the medians and the median of the per-pair ratios.
``--baseline PATH`` times a second installation's ``pincal`` in the same rotation (command,
pass, baseline command, ...), on the same file: its row is measured in the same conditions.

    python scripts/bench_bare_pass.py [--poses 60000] [--repeats 3] [--pincal PATH] [--baseline PATH]
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

from pincal.model.robot import load_robot


def bare_pass(q: np.ndarray) -> float:
    """Seconds of one loop of forward kinematics and the frame's kinematic regressor over ``q``."""
    robot = load_robot("ur5")
    model, data = robot.twin, robot.twin.createData()
    fid = robot.frame_id(robot.frame)
    Q = robot.expand_many(q)
    t0 = time.perf_counter()
    for qi in Q:
        pin.forwardKinematics(model, data, qi)
        pin.computeFrameKinematicRegressor(model, data, fid, pin.LOCAL)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--poses", type=int, default=60_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--pincal", default=shutil.which("pincal") or "pincal")
    ap.add_argument("--baseline", default=None, help="another installation's pincal, timed in the same rotation")
    args = ap.parse_args()
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"Pinocchio {pin.__version__}; {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "sim"
        subprocess.run(
            [args.pincal, "-q", "simulate", "--robot", "ur5", "--kind", "pose", "--poses", str(args.poses), "--seed",
             "1", "--out", str(out)],
            check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        csv = out / "identification.csv"
        q = np.loadtxt(csv, delimiter=",", skiprows=1, usecols=range(1, 7))
        tail = ["-q", "calibrate", str(csv), "--robot", "ur5", "--preset", "placements", "--json",
                str(Path(tmp) / "r.json")]  # fmt: skip

        def command(pincal: str) -> float:
            t0 = time.perf_counter()
            subprocess.run([pincal, *tail], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            return time.perf_counter() - t0

        sides = [args.pincal] + ([args.baseline] if args.baseline else [])
        for pincal in sides:
            command(pincal)
        bare_pass(q)
        times: dict[str, list[float]] = {p: [] for p in sides}
        b = []
        for _ in range(args.repeats):
            times[args.pincal].append(command(args.pincal))
            b.append(bare_pass(q))
            if args.baseline:
                times[args.baseline].append(command(args.baseline))
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    print("| command | poses | command [s] | bare pass [s] | command / pass |")
    print("|---|---:|---:|---:|---:|")
    for pincal in sides:
        c = times[pincal]
        ratio = statistics.median(x / y for x, y in zip(c, b, strict=True))
        print(f"| {pincal} | {args.poses} | {statistics.median(c):.2f} | {statistics.median(b):.3f} | {ratio:.1f} |")


if __name__ == "__main__":
    main()
