"""Large pose sets: reading and checking are linear, report progress, keep their messages."""

from __future__ import annotations

import logging
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pincal.exceptions import DataError
from pincal.kinds.pose_set import PROGRESS_POSES, PoseSet, find_duplicates, read_pose_set

ROOT = Path(__file__).resolve().parents[1]
HEADER = "pose,j1,j2,j4,j5,x,y,z,qx,qy,qz,qw"


def _write_random(path: Path, n: int, rng: np.random.Generator) -> None:
    """A pose-set CSV of ``n`` random (not kinematically consistent) poses, written fast."""
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1)[:, None]
    values = np.hstack([rng.uniform(-1, 1, size=(n, 7)), quat])
    body = "\n".join(f"p{i}," + ",".join(f"{v:.9g}" for v in row) for i, row in enumerate(values))
    path.write_text(HEADER + "\n" + body + "\n")


@pytest.mark.slow
def test_read_and_check_100k_poses_is_linear(tmp_path):
    """100,000 poses are read and checked for duplicates in seconds (the quadratic label check took minutes)."""
    path = tmp_path / "big.csv"
    _write_random(path, 100_000, np.random.default_rng(0))
    t0 = time.perf_counter()
    poses = read_pose_set(path, ("j1", "j2", "j4", "j5"))
    dups = find_duplicates(poses)
    elapsed = time.perf_counter() - t0
    assert len(poses) == 100_000 and dups == []
    assert elapsed < 20.0, elapsed  # ~1 s here; labels.count alone needed ~150 s


def test_progress_logged_for_large_sets_only(tmp_path, caplog):
    """Reading a set of at least PROGRESS_POSES poses logs its size and time at INFO; small sets stay quiet."""
    rng = np.random.default_rng(1)
    big, small = tmp_path / "big.csv", tmp_path / "small.csv"
    _write_random(big, PROGRESS_POSES, rng)
    _write_random(small, 60, rng)
    with caplog.at_level(logging.INFO, logger="pincal"):
        read_pose_set(small)
        assert caplog.messages == []
        read_pose_set(big)
    assert caplog.messages[0] == f"reading {PROGRESS_POSES} poses from {big} ..."
    assert caplog.messages[1].strip().startswith(f"read {PROGRESS_POSES} poses in ")


def test_fast_path_keeps_the_cell_by_cell_messages(tmp_path):
    """A bad cell or a short row among many good ones is still named by row and column, first one first."""
    path = tmp_path / "p.csv"
    _write_random(path, 500, np.random.default_rng(2))
    lines = path.read_text().splitlines()
    good = list(lines)
    row = lines[300].split(",")
    row[6] = "nan"  # column y of file row 301
    lines[300] = ",".join(row)
    lines[400] = ",".join(lines[400].split(",")[:-1])  # a field short, after the NaN
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"row 301, column y: value nan is not finite"):
        read_pose_set(path)
    lines[300] = good[300]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"row 401 has 11 fields, the header has 12"):
        read_pose_set(path)
    lines[400] = good[400]
    row = lines[200].split(",")
    row[2] = "1,5"
    lines[200] = ",".join(row)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"row 201 has 13 fields"):
        read_pose_set(path)
    row[2] = "x1.5"
    lines[200] = ",".join(row)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"row 201, column j2: 'x1.5' is not a number"):
        read_pose_set(path)


def test_duplicate_messages_unchanged(tmp_path):
    """Duplicated labels and columns are listed sorted, as before the linear rewrite."""
    path = tmp_path / "p.csv"
    _write_random(path, 50, np.random.default_rng(3))
    lines = path.read_text().splitlines()
    for k, label in ((5, "p9"), (7, "p3"), (8, "p9")):
        lines[k] = label + lines[k][lines[k].index(",") :]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"duplicated pose labels p3, p9$"):
        read_pose_set(path)
    lines[0] = HEADER + ",x,j1"
    lines[1:] = [ln + ",0,0" for ln in lines[1:]]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"duplicated columns j1, x$"):
        read_pose_set(path)


def test_find_duplicates_pairs_first_occurrence():
    """find_duplicates pairs every repeat with the first pose it repeats, in file order."""
    rng = np.random.default_rng(4)
    q, p = rng.normal(size=(6, 4)), rng.normal(size=(6, 3))
    q[4], p[4] = q[1], p[1]
    q[5], p[5] = q[1], p[1]
    poses = PoseSet(("j1", "j2", "j4", "j5"), tuple("abcdef"), q, p)
    assert find_duplicates(poses) == [("b", "e"), ("b", "f")]


@pytest.mark.slow
def test_bench_scale_script_runs():
    """scripts/bench_scale.py runs on a small size and prints its table row."""
    out = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "bench_scale.py"), "--sizes", "60", "--repeats", "1"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    rows = [ln for ln in out.stdout.splitlines() if ln.startswith("| 60 |")]
    assert len(rows) == 1, out.stdout
    cells = [c.strip() for c in rows[0].strip("|").split("|")]
    assert len(cells) == 9 and float(cells[2]) > 0 and float(cells[3]) > 0
