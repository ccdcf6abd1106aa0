"""Every script in scripts/ runs on a small input."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "tiago"


@pytest.mark.slow
@pytest.mark.skipif(not DATA.is_dir(), reason=f"TIAGo data not found in {DATA} (shared/ absent)")
@pytest.mark.parametrize(
    "script,args,expect",
    [
        ("tiago_study.py", ["--quick", "--folds", "3"], "| point 1 | offsets | - | 17/14 | 2.876 |"),
        ("compare_figaroh.py", ["--no-figaroh", "--repeats", "1"], "| TIAGo mocap | offsets | 2.876 | 4.229 |"),
        (
            "design_study.py",
            ["--tiago", str(DATA), "--ks", "5", "--criteria", "I", "--splits", "1", "--candidates", "300"],
            "| 0 | training day only |",
        ),
    ],
)
def test_benchmark_scripts_run(script, args, expect):
    """The real-data scripts run and print the reproduced figures."""
    out = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / script), *args], capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr
    assert expect in out.stdout, out.stdout


@pytest.mark.slow
@pytest.mark.parametrize(
    "script,args,expect",
    [
        ("make_linkage.py", ["--check"], ""),  # its check: the committed URDF and meshes are what it generates
        ("bench_identify.py", ["--sizes", "60", "--repeats", "1", "--fd-max", "60"], "| 60 | "),
        ("bench_evaluation.py", ["--sizes", "60", "--repeats", "1"], "| 60 | "),
        ("bench_large.py", ["--sizes", "600"], "| 600 | "),
        ("bench_startup.py", ["--repeats", "1"], "| `pincal --help` |"),
        ("bench_stopping.py", ["--poses", "60", "--seeds", "0", "--threads", "1"], "| 0 | "),
        ("workspace_coverage.py", ["--seeds", "1"], "median ratio prior / plain"),
        ("noise_study.py", ["--truths", "2"], "gls better than uniform on 2 of 2 truths"),
        ("bench_threads.py", ["--sizes", "60", "--repeats", "1"], "| 60 | "),
        ("bench_bare_pass.py", ["--poses", "300", "--repeats", "1"], "| 300 | "),
        (
            "robustness_study.py",
            ["--cases", "outliers-ur5"],
            "| outliers-ur5 | after | 4.607 | 0.182 | 3 outliers named",
        ),
        # (a plain fit whose scale shrank to a point is scored on the poses' centroid, not a crash)
        ("robustness_study.py", ["--cases", "planes"], "| planes | after | 11.256 | 0.410 | UNDETERMINED"),
        (
            "bench_auto.py",
            ["--seeds", "1", "--robots", "ur5", "--kinds", "placements"],
            "| ur5, placements errors, seed 0 |",
        ),
        ("kinds_study.py", ["--quick", "--seeds", "1", "--robots", "ur5"], "| ur5 | pose (tracker) | 30/48 |"),
        (
            "compensation_study.py",
            ["--seeds", "1", "--targets", "3", "--poses", "14", "--verify", "8", "--robots", "linkage", "ur5"],
            "| linkage | joints | 3 |",
        ),
        (
            "design_study.py",
            ["--seeds", "1", "--ks", "10", "--problems", "linkage-pose", "--candidates", "100", "--heldout", "20"],
            "| linkage paper pose | 10 | designed D |",
        ),
    ],
)
def test_scripts_run(script, args, expect):
    """Every script runs with small arguments and prints its table (a row of it)."""
    out = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / script), *args],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "MPLBACKEND": "Agg"},
    )
    assert out.returncode == 0, out.stderr
    assert expect in out.stdout, out.stdout


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("pincal") is None, reason="no pincal executable on PATH")
def test_bench_commands_times_an_installation_against_itself():
    """scripts/bench_commands.py runs both sides and prints a row per command (A against itself: both exit 0)."""
    pincal = shutil.which("pincal")
    out = subprocess.run(
        [
            sys.executable,
            str(ROOT / "scripts" / "bench_commands.py"),
            pincal,
            pincal,
            "--quick",
            "--repeats",
            "1",
            "--only",
            "60 poses placements",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    rows = [line for line in out.stdout.splitlines() if line.startswith("| 60 poses placements --json |")]
    assert len(rows) == 1 and "exit" not in rows[0], out.stdout


def test_every_script_is_run_by_a_test():
    """Each script in scripts/ is run by a test (here or in its module's test file)."""
    text = "".join(f.read_text() for f in Path(__file__).parent.glob("test_*.py"))
    missing = [p.name for p in (ROOT / "scripts").glob("*.py") if p.name not in text]
    assert not missing, f"scripts without a test: {missing}"


def test_paper_bench_problem_has_the_documented_noise(monkeypatch):
    """scripts/_paper_bench.py: the benchmarks' problem is the paper preset with 0.35 mm / 3.5 mrad noise."""
    import numpy as np

    monkeypatch.syspath_prepend(str(ROOT / "scripts"))
    from _paper_bench import PaperProblem, machine

    from pincal.kinds.pose_block import PoseBlock

    problem = PaperProblem(0)
    poses = problem.poses(2000)
    ev = PoseBlock(problem.model, poses).evaluation(problem.truth, jacobian=False)
    per_axis = np.sqrt(np.mean(ev.position_error**2, axis=0))  # at the truth: the noise alone
    assert np.allclose(per_axis, 0.35e-3, rtol=0.1), per_axis
    assert np.allclose(np.sqrt(np.mean(ev.rotation_error**2, axis=0)), 3.5e-3, rtol=0.1)
    assert len(problem.model.parameters.free_names) == 20
    assert " cores, Python " in machine()


@pytest.mark.slow
def test_make_large_set_simulates_above_the_commands_cap(tmp_path):
    """scripts/make_large_set.py writes a pose set as ``pincal simulate --robot ur5 --kind pose`` would."""
    out = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "make_large_set.py"), str(tmp_path / "set"), "--poses", "40"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    lines = (tmp_path / "set" / "identification.csv").read_text().splitlines()
    assert lines[0].startswith("pose,shoulder_pan_joint") and len(lines) == 41
