"""Start-up benchmark: whole processes of short pincal commands against ``import numpy, pinocchio``.

Each command runs as a fresh process, alternated with the yardstick ``python -c "import numpy,
pinocchio"`` (A B A B ...), after one warm-up pair; wall time (a monotonic clock around the
child) and peak RSS (``os.wait4``) per run; medians, and the median of the per-pair ratios
command / yardstick (pairing keeps the ratio meaningful when the machine's speed drifts).

Commands: ``python -c "import pincal"``, ``pincal --help`` and ``pincal calibrate FILE -q`` on 60
simulated linkage poses (paper preset, tables on stdout).

Run it on an installed package (``pip install .``: the modules are byte-compiled at install).
With an editable install and ``PYTHONDONTWRITEBYTECODE=1`` every run compiles pincal's sources
first (~80 ms here); the script says when pincal has no byte-compiled modules.

Usage::

    python scripts/bench_startup.py [--repeats 11]
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# this process stays light (no numpy, no Pinocchio): a child's peak RSS counts what it
# inherited from its parent before it started its program

_SETUP = """
import sys
from _paper_bench import PaperProblem, machine
from pincal.kinds.pose_set import write_pose_set
write_pose_set(sys.argv[1], PaperProblem(0).poses(60))
print(machine())
"""


def _timed(cmd: list[str]) -> tuple[float, float]:
    """Wall time [s] and peak RSS [MiB] of one run of ``cmd`` (output discarded)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {os.waitstatus_to_exitcode(status)}")
    return wall, usage.ru_maxrss / (2**20 if sys.platform == "darwin" else 2**10)


def _pincal() -> list[str]:
    exe = shutil.which("pincal", path=str(Path(sys.executable).parent)) or shutil.which("pincal")
    return [exe] if exe else [sys.executable, "-m", "pincal"]


def _compiled() -> bool:
    """True when pincal's modules have byte-compiled files (an installed package)."""
    spec = importlib.util.find_spec("pincal.calibration.identify")
    return spec is not None and spec.cached is not None and Path(spec.cached).is_file()


def main() -> int:
    """Print a Markdown table of the start-up figures."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=11)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "poses.csv"
        here = str(Path(__file__).resolve().parent)
        setup = subprocess.run([sys.executable, "-c", _SETUP, str(path)], capture_output=True, text=True, cwd=here)
        if setup.returncode != 0:
            raise RuntimeError(setup.stderr)
        yardstick = [sys.executable, "-c", "import numpy, pinocchio"]
        commands = {
            '`python -c "import pincal"`': [sys.executable, "-c", "import pincal"],
            "`pincal --help`": [*_pincal(), "--help"],
            "`pincal calibrate poses.csv -q` (60 linkage poses, paper preset)": [
                *_pincal(),
                "calibrate",
                str(path),
                "-q",
            ],
        }
        print(setup.stdout.strip())
        if not _compiled():
            print("note: pincal has no byte-compiled modules here: every run compiles its sources first")
        rows = []
        base_walls = []
        for name, cmd in commands.items():
            _timed(cmd), _timed(yardstick)  # warm-up
            pairs = [(_timed(cmd), _timed(yardstick)) for _ in range(args.repeats)]
            walls = [a[0] for a, _ in pairs]
            base_walls += [b[0] for _, b in pairs]
            ratio = statistics.median(a[0] / b[0] for a, b in pairs)
            rss = statistics.median(a[1] for a, _ in pairs)
            rows.append(f"| {name} | {statistics.median(walls):.3f} | {rss:.0f} | {ratio:.2f}x |")
        print(f'yardstick `python -c "import numpy, pinocchio"`: {statistics.median(base_walls):.3f} s median')
        print("| command | wall [s] | peak RSS [MiB] | against `import numpy, pinocchio` |")
        print("|---|---:|---:|---:|")
        print("\n".join(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
