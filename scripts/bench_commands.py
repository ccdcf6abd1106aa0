"""Whole commands of two pincal installations side by side: interleaved processes, medians and ratios.

Each command line runs as a fresh process with installation A's ``pincal`` and with B's, in
turn (A B A B ..., after one warm-up pair); wall time (a monotonic clock around the child), CPU
time and peak RSS (``os.wait4``) per run; the medians, and the median of the per-pair ratios
A / B (pairing keeps a ratio meaningful when the shared machine's speed drifts). The commands
read the data files this script writes first (pose sets of 60, 6,000 and 60,000 UR5 poses, a
plane-contact set, TIAGo's motion-capture days when ``../shared/data/tiago`` is there) and write
their outputs into a scratch folder, one per installation.

With ``--large`` the large commands are added (a 600-pose set, 100,000 configurations to
compensate with a 60-pose UR5 result, as drawn and inside each joint's limits, ``simulate --poses
20000`` and ``design --candidates 20000``; ``--preset auto`` beside the explicit ``placements
--regularize workspace`` it chooses, at 600, 6,000 and 60,000 poses); ``--simulate-with a`` makes
the inputs with installation A instead of B (when B's ``simulate`` is the slow one and both write
the same files).

Usage::

    python scripts/bench_commands.py A/bin/pincal B/bin/pincal [--repeats 5] [--only 60k] [--large]

Installations are compared as installed (``pip install .``: byte-compiled modules); an
editable install compiles changed sources on its first run (the warm-up pair absorbs it).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TIAGO = Path(__file__).resolve().parents[2] / "shared" / "data" / "tiago"


def _large_data(folder: Path, pincal: str, files: dict[str, Path]) -> None:
    """Issue 28's inputs: a 60-pose result and 100,000 configurations to compensate with it."""
    result = folder / "ur5_60_result.json"
    if not result.exists():
        cmd = [pincal, "-q", "calibrate", files["ur5_60"], "--robot", "ur5", "--preset", "placements"]
        subprocess.run([*cmd, "--json", result], check=True, stdout=subprocess.DEVNULL)
    files["result"] = result
    joints = folder / "q100k.csv"
    if not joints.exists():
        # the UR5's joint limits, 10 % in from each end, uniform (seeded)
        import random

        rng = random.Random(5)
        names = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint")
        lines = ["config," + ",".join((*names, "wrist_3_joint"))]
        lim = 2 * 3.141592653589793 * 0.8
        lines += [f"c{i + 1:06d}," + ",".join(repr(rng.uniform(-lim, lim)) for _ in range(6)) for i in range(100_000)]
        joints.write_text("\n".join(lines) + "\n")
    files["q100k"] = joints
    inside = folder / "q100k_in_limits.csv"
    if not inside.exists():
        # the same, 10 % in from each end of each joint's own limits (the elbow's are +-pi: 38 % of
        # the configurations above have it outside them, and those targets take most of the steps)
        import random

        rng = random.Random(5)
        names = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint")
        limits = (6.28318530718, 6.28318530718, 3.14159265359, 6.28318530718, 6.28318530718, 6.28318530718)
        lines = ["config," + ",".join((*names, "wrist_3_joint"))]
        lines += [
            f"c{i + 1:06d}," + ",".join(repr(rng.uniform(-0.8 * lim, 0.8 * lim)) for lim in limits)
            for i in range(100_000)
        ]
        inside.write_text("\n".join(lines) + "\n")
    files["q100k_in"] = inside


def _data(folder: Path, pincal: str, sizes: tuple[int, ...]) -> dict[str, Path]:
    """The inputs, simulated with installation ``pincal`` (seeded: the same files for A and B)."""
    files: dict[str, Path] = {}
    folder.mkdir(parents=True, exist_ok=True)
    for n in sizes:
        out = folder / f"ur5_{n}"
        if not out.exists():
            subprocess.run(
                [
                    pincal,
                    "-q",
                    "simulate",
                    "--robot",
                    "ur5",
                    "--kind",
                    "pose",
                    "--poses",
                    str(n),
                    "--seed",
                    "1",
                    "--out",
                    out,
                ],
                check=True,
            )
        files[f"ur5_{n}"] = out / "identification.csv"
        files[f"ur5_{n}_verify"] = out / "verification.csv"
    plane = folder / "ur5_plane"
    if not plane.exists():
        subprocess.run(
            [
                pincal,
                "-q",
                "simulate",
                "--robot",
                "ur5",
                "--kind",
                "plane",
                "--poses",
                "60",
                "--seed",
                "1",
                "--out",
                plane,
            ],
            check=True,
        )
    files["plane"] = plane / "identification.csv"
    files["plane_verify"] = plane / "verification_poses.csv"
    day = TIAGO / "qualisys_2021-11-26_static_postures.csv"
    if day.exists():
        files["tiago"] = folder / "tiago_train.csv"
        if not files["tiago"].exists():
            subprocess.run([pincal, "-q", "import-mocap", day, "-o", files["tiago"], "--points", "1,2,3,4"], check=True)
    return files


def _large_commands(files: dict[str, Path], out: str) -> dict[str, list]:
    ur5 = ["--robot", "ur5"]
    prior = ["--preset", "placements", "--regularize", "workspace"]
    cmds: dict[str, list] = {
        "compensate 100k": ["compensate", files.get("result"), "--joints", files.get("q100k"), "-o", f"{out}/c.csv"],
        "compensate 100k in limits": [
            "compensate",
            files.get("result"),
            "--joints",
            files.get("q100k_in"),
            "-o",
            f"{out}/c_in.csv",
        ],
        "simulate 20000": ["simulate", *ur5, "--poses", "20000", "--seed", "2", "--out", f"{out}/sim20k"],
        "design 20000": ["design", *ur5, "--candidates", "20000", "--select", "30", "-o", f"{out}/design20k.csv"],
    }
    for n, key in (("600", "ur5_600"), ("6k", "ur5_6000"), ("60k", "ur5_60000")):
        cmds[f"{n} poses auto"] = ["calibrate", files.get(key), *ur5]
        cmds[f"{n} poses placements + prior"] = ["calibrate", files.get(key), *ur5, *prior]
    return cmds


def _commands(files: dict[str, Path], out: str, large: bool = False) -> dict[str, list[str]]:
    ur5 = ["--robot", "ur5"]
    cmds: dict[str, list] = {
        "demo": ["demo", "--out", f"{out}/demo"],
        "60 poses placements --json": [
            "calibrate",
            files.get("ur5_60"),
            "--verify",
            files.get("ur5_60_verify"),
            *ur5,
            "--preset",
            "placements",
            "--json",
            f"{out}/r60.json",
        ],
        "60 poses auto": ["calibrate", files.get("ur5_60"), *ur5],
        "6k poses placements --json": [
            "calibrate",
            files.get("ur5_6000"),
            *ur5,
            "--preset",
            "placements",
            "--json",
            f"{out}/r6k.json",
        ],
        "60k poses placements": ["calibrate", files.get("ur5_60000"), *ur5, "--preset", "placements"],
        "60k poses placements --json": [
            "calibrate",
            files.get("ur5_60000"),
            *ur5,
            "--preset",
            "placements",
            "--json",
            f"{out}/r60k.json",
        ],
        "60k poses offsets": ["calibrate", files.get("ur5_60000"), *ur5, "--preset", "offsets"],
        "plane contacts": [
            "calibrate",
            files.get("plane"),
            "--verify",
            files.get("plane_verify"),
            *ur5,
            "--preset",
            "offsets",
        ],
        "simulate 6000": ["simulate", *ur5, "--poses", "6000", "--seed", "2", "--out", f"{out}/sim"],
        "design 2000": ["design", *ur5, "--candidates", "2000", "--select", "30", "-o", f"{out}/design.csv"],
    }
    if "tiago" in files:
        urdf = TIAGO / "tiago_48_schunk.urdf"
        cmds["tiago auto"] = ["calibrate", files["tiago"], "--robot", urdf, "--frame", "arm_7_link"]
    if large:
        cmds.update(_large_commands(files, out))
    cmds = {k: v for k, v in cmds.items() if None not in v}  # inputs of sizes not made (--quick)
    return {k: [str(x) for x in v] for k, v in cmds.items()}


def _run(argv: list[str]) -> tuple[float, float, float, int]:
    """(wall s, cpu s, peak MiB, exit status) of one process."""
    t0 = time.monotonic()
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.monotonic() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    return wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024, proc.returncode


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", help="installation A's pincal executable")
    parser.add_argument("b", help="installation B's pincal executable (the baseline)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--only", nargs="*", help="run only the commands whose name contains one of these")
    parser.add_argument("--quick", action="store_true", help="60-pose inputs only (a smoke run)")
    parser.add_argument("--large", action="store_true", help="add issue 28's commands (module docstring)")
    parser.add_argument("--simulate-with", choices=("a", "b"), default="b", help="installation making the inputs")
    parser.add_argument(
        "--seed", type=int, default=1, help="(the inputs' seeds are fixed; kept for the script contract)"
    )
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="pincal-bench-") as tmp:
        root = Path(tmp)
        maker = getattr(args, args.simulate_with)
        sizes = (60,) if args.quick else (60, 600, 6000, 60000) if args.large else (60, 6000, 60000)
        files = _data(root / "data", maker, sizes)
        if args.large:
            _large_data(root / "data", maker, files)
        print(
            f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
            f"{platform.platform()}; {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}"
        )
        for name in ("a", "b"):
            version = subprocess.run([getattr(args, name), "--version"], capture_output=True, text=True).stdout.strip()
            print(f"{name.upper()}: {getattr(args, name)} ({version})")
        print(
            f"interleaved A B pairs: {args.repeats} after one warm-up pair; medians; ratio = median of A/B per pair\n"
        )
        print("| command | A wall [s] | B wall [s] | A/B wall | A/B cpu | A peak [MiB] | B peak [MiB] |")
        print("|---|---:|---:|---:|---:|---:|---:|")
        cmds_a = _commands(files, str(root / "out_a"), args.large)
        cmds_b = _commands(files, str(root / "out_b"), args.large)
        for name in cmds_a:
            if args.only and not any(o in name for o in args.only):
                continue
            for sub in ("out_a", "out_b"):
                (root / sub).mkdir(exist_ok=True)
            a_cmd, b_cmd = [args.a, "-q", *cmds_a[name]], [args.b, "-q", *cmds_b[name]]
            runs: list[tuple[tuple[float, float, float, int], tuple[float, float, float, int]]] = []
            for k in range(args.repeats + 1):
                pair = (_run(a_cmd), _run(b_cmd))
                if k:
                    runs.append(pair)
            bad = {r[3] for pair in runs for r in pair} - {0}
            med = statistics.median
            row = [
                name,
                f"{med(a[0] for a, _ in runs):.3f}",
                f"{med(b[0] for _, b in runs):.3f}",
                f"{med(a[0] / b[0] for a, b in runs):.2f}",
                f"{med(a[1] / b[1] for a, b in runs):.2f}",
                f"{med(a[2] for a, _ in runs):.0f}",
                f"{med(b[2] for _, b in runs):.0f}",
            ]
            print("| " + " | ".join(row) + " |" + (f"  exit {sorted(bad)}" if bad else ""), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
