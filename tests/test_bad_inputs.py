"""Every command against bad inputs: the documented exit status, one line, no traceback, nothing lost.

Each case runs one command in a folder holding valid inputs (copied from the demo) and, when
the case needs it, one broken file; then checks the exit status (1: bad data, 2: usage), that
stderr is exactly one line without a traceback, that every file in the folder is byte-identical
afterwards and that no file was created.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

import pytest

from pincal.cli import main
from pincal.measurement.config import default_config_path

HEADER = "pose,j1,j2,j4,j5,x,y,z,qx,qy,qz,qw\n"


@pytest.fixture()
def folder(demo, tmp_path):
    """A folder with valid inputs: pose sets, raw logs, a result, a preset and a workspace file."""
    for name in ("poses/identification.csv", "poses/verification.csv", "poses/base.csv", "result.json"):
        target = tmp_path / Path(name).name
        shutil.copy(demo / name, target)
    for name in ("encoders.csv", "tracker.csv"):
        shutil.copy(demo / "raw" / "identification" / name, tmp_path / name)
    shutil.copy(demo / "raw" / "config.toml", tmp_path / "config.toml")
    shutil.copy(demo / "poses/identification.csv", tmp_path / "copy.csv")
    _frames(tmp_path / "tracker.csv", tmp_path / "frames_zero.csv", lambda k: 0)
    _frames(tmp_path / "tracker.csv", tmp_path / "frames_wrap.csv", lambda k: k % 1000)
    (tmp_path / "preset.toml").write_text('preset = "paper"\n')
    (tmp_path / "mocap.csv").write_text("x1,y1,z1,j1\n0.1,0.2,0.3,0.0\n0.2,0.2,0.3,0.1\n")
    (tmp_path / "report.md").write_text("my notes\n")
    (tmp_path / "plots").mkdir()
    (tmp_path / "dangling.json").symlink_to("nowhere/r.json")
    return tmp_path


def _frames(source: Path, target: Path, number) -> None:
    """A copy of a tracker file with the Frame# of row k set to ``number(k)``."""
    import csv

    rows = list(csv.reader(source.open()))
    cols = [i for i, c in enumerate(rows[0]) if c == "Frame#"]
    for k, row in enumerate(rows[1:]):
        for i in cols:
            if i < len(row):
                row[i] = str(number(k))
    with target.open("w", newline="") as fh:
        csv.writer(fh, lineterminator="\n").writerows(rows)


def _pose_row(label: str, q: str = "0,0,0,0", p: str = "1.1,0.1,0.2") -> str:
    return f"{label},{q},{p},0,0,0,1\n"


BROKEN = {
    "latin1.csv": (HEADER + _pose_row("pé")).encode("latin-1"),
    "binary.csv": b"\x00\x01\x02pose,j1\n",
    "huge.csv": (HEADER + _pose_row("a", p="1e300,0,0")).encode(),
    "mm.csv": "".join([HEADER] + [_pose_row(f"p{i}", p=f"{1100 + i},100,200") for i in range(8)]).encode(),
    "degrees.csv": (HEADER + _pose_row("a", q="0,90,0,0") + _pose_row("b")).encode(),
    "inverted.toml": b'preset = "paper"\n[bounds]\na2 = [0.62, 0.59]\n',
    "free_string.toml": b'preset = "paper"\nfree = "a2"\n',
    "number.json": b"3\n",
    "nan.json": b'{"robot": "linkage", "preset": "paper", "parameters": {"a2": {"nominal": NaN, "value": 1}}}',
    "strings.json": b'{"robot": "linkage", "preset": "paper", "parameters": {"a2": {"nominal": "0.6", "value": "1"}}}',
    "bad_config.toml": b"[encoders.j1]\nlines = 500\nsign = 2\n[tools.t]\nmarkers = { A = [0, 0, 0] }\n",
    "nan_mocap.csv": b"x1,y1,z1,j1\n0.1,nan,0.3,0.0\n",
    "file": b"a file where a folder is expected\n",
    # every measurement kind is checked as pose sets are (issue 25, item 4)
    "sphere_deg.csv": b"config,j1,j2,j4,j5,sphere\nc1,0,90,0,0,s1\nc2,10,80,0,0,s1\nc3,20,70,5,0,s1\nc4,30,60,0,9,s1\n",
    "points_twice.csv": b"config,j1,j2,j4,j5,marker,x,y,z\nc1,0,0,0,0,m1,1,0,0\nc1,0,0,0,0,m1,1.1,0,0\n",
    "points_copied.csv": b"config,j1,j2,j4,j5,marker,x,y,z\nc1,0,0,0,0,m1,1,0,0\nc2,0,0,0,0,m1,1,0,0\n",
    "points_mm.csv": b"config,j1,j2,j4,j5,marker,x,y,z\nc1,0,0,0,0,m1,1000,0,0\nc2,0,0.1,0,0,m1,1100,0,0\n",
    "sphere_neg.csv": b"config,j1,j2,j4,j5,sphere\nc1,0,0.1,0,0,s1\n",
    "sphere_neg.toml": b"[radius]\ns1 = -0.2\n",
    # the remaining old cases (issue 25, item 7)
    "line.csv": "".join(
        [HEADER] + [_pose_row(f"p{i}", q=f"0,0.0{i},0,0", p=f"0.{i},0.2,0.3") for i in range(8)]
    ).encode(),
    "dup_mocap.csv": b"x1,y1,z1,x1,j1\n0.1,0.2,0.3,0.4,0.0\n0.2,0.2,0.3,0.5,0.1\n",
    "targets_mm.csv": b"config,x,y,z\nt1,1100,100,200\nt2,1000,120,210\nt3,900,110,205\n",
}

PREPARE = ["prepare", "--encoders", "encoders.csv", "--tracker", "tracker.csv", "--config", "config.toml"]

CASES = [
    # calibrate: outputs over inputs, unwritable outputs, bad option values, bad data
    (2, ["calibrate", "identification.csv", "--json", "identification.csv"], "refusing to overwrite input"),
    (2, ["calibrate", "identification.csv", "--urdf", "identification.csv"], "refusing to overwrite input"),
    (2, ["calibrate", "identification.csv", "--preset", "preset.toml", "--json", "preset.toml"], "refusing"),
    (
        2,
        [
            "calibrate",
            "identification.csv",
            "--regularize",
            "workspace",
            "--workspace",
            "base.csv",
            "--json",
            "base.csv",
        ],
        "refusing to overwrite input",
    ),
    (2, ["calibrate", "identification.csv", "--csv", "verification.csv", "--verify", "verification.csv"], "refusing"),
    (2, ["calibrate", "report.md", "--report", "."], "refusing to overwrite input report.md"),
    (2, ["calibrate", "identification.csv", "--json", "nowhere/r.json"], "cannot write nowhere/r.json"),
    (2, ["calibrate", "identification.csv", "--json", "plots"], "cannot write plots: it is a folder"),
    (2, ["calibrate", "identification.csv", "--report", "file"], "cannot write file: it is a file"),
    # unwritable places and links are refused before the work (issue 25)
    (2, ["calibrate", "missing.csv", "--json", "/sys/out.json"], "cannot write /sys/out.json: the folder /sys"),
    (2, ["calibrate", "identification.csv", "--json", "dangling.json"], "link to .*nowhere/r.json, and the folder"),
    (2, ["calibrate", "identification.csv", "--f-scale", "0"], "must be > 0"),
    (2, ["calibrate", "identification.csv", "--length", "0"], "must be > 0"),
    (2, ["calibrate", "identification.csv", "--length", "nan"], "not a finite number"),
    (2, ["calibrate", "identification.csv", "--base", "1,2,3"], "expected paper, auto or six finite numbers"),
    (2, ["calibrate", "identification.csv", "--workspace", "base.csv"], "--workspace needs --regularize"),
    (1, ["calibrate", "missing.csv"], "measurement file not found"),
    (1, ["calibrate", "latin1.csv"], "latin1.csv: not UTF-8 text"),
    (1, ["calibrate", "binary.csv"], "binary.csv: binary data"),
    (1, ["calibrate", "huge.csv"], "row 2, column x: 1e\\+300 is beyond"),
    (1, ["calibrate", "mm.csv"], "the positions look like millimetres"),
    (1, ["calibrate", "degrees.csv"], "row 2\\), joint j2: 90 is outside the joint limits .* looks like degrees"),
    (1, ["calibrate", "identification.csv", "--preset", "inverted.toml"], "are inverted"),
    (1, ["calibrate", "identification.csv", "--preset", "free_string.toml"], "'free' must be a list"),
    (1, ["calibrate", "identification.csv", "--robot", "nope.urdf"], "nope.urdf: file not found"),
    # measurement kinds: the pose set's checks, and no file twice (issue 25, item 4)
    (
        1,
        ["calibrate", "sphere_deg.csv"],
        r"sphere_deg.csv: .*\(row 2\), joint j2: 90 .*looks like degrees",
    ),
    (1, ["calibrate", "points_twice.csv"], "row 3 repeats row 2 with other values \\(configuration c1, marker m1\\)"),
    (1, ["calibrate", "points_copied.csv"], "row 3 repeats row 2 under another configuration label"),
    (1, ["calibrate", "points_mm.csv"], "points_mm.csv: the positions look like millimetres"),
    (1, ["calibrate", "sphere_neg.csv"], r"sphere_neg.toml: radius of sphere s1 must be > 0 \[m\], got -0.2"),
    (2, ["calibrate", "identification.csv", "plots/../identification.csv"], "are one file, given twice"),
    (2, ["calibrate", "identification.csv", "--verify", "identification.csv"], "as the identification file and the"),
    (2, ["calibrate", "identification.csv", "--verify", "copy.csv"], "copy.csv \\(verification file\\) has the same"),
    # the remaining old cases (issue 25, item 7)
    (
        1,
        [
            "prepare",
            "--encoders",
            "encoders.csv",
            "--tracker",
            "frames_zero.csv",
            "--config",
            "config.toml",
            "-o",
            "p.csv",
        ],
        "frames_zero.csv: every frame number of tool platform is 0",
    ),
    (
        1,
        [
            "prepare",
            "--encoders",
            "encoders.csv",
            "--tracker",
            "frames_wrap.csv",
            "--config",
            "config.toml",
            "-o",
            "p.csv",
        ],
        "row 1002, column Frame#: .*frame number 0 follows 999 .* wrapped",
    ),
    (1, [*PREPARE, "-o", "p.csv", "--lag", "1000"], "--lag 1000 s puts the tracker log .* outside the encoder log"),
    (
        1,
        ["calibrate", "identification.csv", "--frame", "link1", "--preset", "offsets"],
        "identification.csv: measured frame 'link1' .* collinear; .* --frame",
    ),
    (1, ["calibrate", "line.csv", "--preset", "offsets"], "line.csv: .* measured positions of its 8 poses lie on one"),
    (1, ["import-mocap", "dup_mocap.csv", "-o", "p.csv"], "dup_mocap.csv: column x1 appears 2 times"),
    (1, ["compensate", "result.json", "--poses", "targets_mm.csv", "-o", "c.csv"], "positions look like millimetres"),
    # simulate and demo
    (2, ["simulate", "--out", "sim", "--seed", "-1"], "below the minimum 0"),
    (2, ["simulate", "--out", "sim", "--poses", "2"], "below the minimum 4"),
    (2, ["simulate", "--out", "sim", "--verify", "0"], "below the minimum 1"),
    (2, ["simulate", "--out", "sim", "--verify", "1"], "--verify 1: the raw-log testbed needs at least 4 poses"),
    (2, ["demo", "--out", "d", "--verify", "3"], "argument --verify: 3 is below the minimum 4"),
    (2, ["simulate", "--out", "file"], "cannot write file: it is a file"),
    (2, ["demo", "--out", "file"], "cannot write file: it is a file"),
    (2, ["demo", "--out", "a/b"], "does not exist"),
    # prepare
    (2, [*PREPARE, "-o", "config.toml"], "refusing to overwrite input config.toml"),
    (2, [*PREPARE, "-o", "encoders.csv"], "refusing to overwrite input encoders.csv"),
    (
        2,
        ["prepare", "--encoders", "encoders.csv", "--tracker", "tracker.csv", "-o", str(default_config_path())],
        "refusing",
    ),
    (2, [*PREPARE, "-o", "p.csv", "--lag", "inf"], "not a finite number"),
    (1, ["prepare", "--encoders", "missing.csv", "--tracker", "tracker.csv", "-o", "p.csv"], "encoder log not found"),
    (1, ["prepare", "--encoders", "encoders.csv", "--tracker", "binary.csv", "-o", "p.csv"], "binary data"),
    (1, [*PREPARE[:5], "--config", "bad_config.toml", "-o", "p.csv"], "bad_config.toml: encoder j1: sign"),
    # import-mocap
    (2, ["import-mocap", "mocap.csv", "-o", "mocap.csv"], "refusing to overwrite input mocap.csv"),
    (2, ["import-mocap", "mocap.csv", "-o", "p.csv", "--points", "one"], "expected point numbers"),
    (1, ["import-mocap", "nan_mocap.csv", "-o", "p.csv"], "row 2, column y1: value nan is not finite"),
    # base-frame
    (1, ["base-frame", "missing.csv"], "pose set not found"),
    (1, ["base-frame", "binary.csv"], "binary data"),
    # design
    (2, ["design", "--from", "base.csv", "--select", "5", "-o", "base.csv"], "refusing to overwrite input base.csv"),
    (2, ["design", "--select", "0", "-o", "plan.csv"], "below the minimum|must be"),
    (2, ["design", "--from", "base.csv", "--select", "50", "-o", "plan.csv"], "only 7 valid candidates"),
    (1, ["design", "--from", "missing.csv", "--select", "5", "-o", "plan.csv"], "not found"),
    (2, ["design", "--select", "5", "-o", "nowhere/plan.csv"], "cannot write nowhere/plan.csv"),
    # compensate
    (
        2,
        ["compensate", "result.json", "--joints", "base.csv", "-o", "base.csv"],
        "refusing to overwrite input base.csv",
    ),
    (2, ["compensate", "result.json", "--joints", "base.csv", "-o", "result.json"], "refusing to overwrite input"),
    (2, ["compensate", "result.json", "--joints", "base.csv", "--poses", "x.csv", "-o", "c.csv"], "not allowed with"),
    (1, ["compensate", "number.json", "--joints", "base.csv", "-o", "c.csv"], "not a pincal result"),
    (1, ["compensate", "result.json", "--joints", "binary.csv", "-o", "c.csv"], "binary data"),
    # view
    (2, ["view", "result.json", "--html", "result.json"], "refusing to overwrite input result.json"),
    (2, ["view", "result.json", "--poses", "verification.csv", "--html", "verification.csv"], "refusing"),
    (1, ["view", "number.json"], "number.json: not a pincal result: the JSON is not an object"),
    (1, ["view", "nan.json"], "nan.json: not valid JSON"),
    (1, ["view", "strings.json"], "strings.json: .*must be a finite number, got '0.6'"),
    (1, ["view", "missing.json"], "result file not found"),
]


def _state(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): (
            f"link to {os.readlink(p)}"
            if p.is_symlink()
            else hashlib.sha256(p.read_bytes()).hexdigest()
            if p.is_file()
            else "dir"
        )
        for p in sorted(folder.rglob("*"))
    }


@pytest.mark.parametrize("status,args,message", CASES, ids=[" ".join(c[1])[:60] for c in CASES])
def test_bad_input_is_one_line_and_loses_nothing(folder, monkeypatch, capsys, status, args, message):
    """The command exits with the documented status, one line on stderr, every file untouched."""
    import re

    for name, data in BROKEN.items():
        (folder / name).write_bytes(data)
    monkeypatch.chdir(folder)
    before = _state(folder)
    assert main(args) == status
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert re.search(message, lines[0]), lines[0]
    assert _state(folder) == before
