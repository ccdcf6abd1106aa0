"""The pincal command line: parsing, exit statuses, outputs."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from pincal.cli import build_parser, main
from pincal.kinds.pose_set import simulate_pose_set, write_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.paper_data import PAPER_UPDATED
from pincal.model.presets import paper_preset
from pincal.simulation.synthetic import sample_configurations

ROOT = Path(__file__).resolve().parents[1]


def test_every_command_has_help_with_example(capsys):
    """--help of every command shows an example."""
    parser = build_parser()
    commands = parser._subparsers._group_actions[0].choices
    assert {"demo", "calibrate", "simulate", "prepare", "view", "base-frame"} <= set(commands)
    for name in commands:
        with pytest.raises(SystemExit) as exc:
            main([name, "--help"])
        assert exc.value.code == 0
        assert "example" in capsys.readouterr().out, name


def test_cli_exit_codes_and_debug(capsys, tmp_path):
    """Usage errors exit 2, data errors 1, one line each; --debug adds the traceback."""
    assert main(["calibrate", "x.csv", "--method", "newton"]) == 2
    assert "invalid choice" in capsys.readouterr().err
    assert main(["view", str(tmp_path / "none.json")]) == 1
    err = capsys.readouterr().err
    assert err.strip().count("\n") == 0 and "result file not found" in err
    assert main(["view", str(tmp_path / "none.json"), "--debug"]) == 1
    assert "Traceback" in capsys.readouterr().err
    assert main(["nope"]) == 2


def test_calibrate_report_and_urdf_flags(demo, tmp_path):
    """Pincal calibrate --report --urdf --csv writes the same kinds of outputs for any calibration."""
    code = main(
        [
            "calibrate",
            str(demo / "poses" / "identification.csv"),
            "--verify",
            str(demo / "poses" / "verification.csv"),
            "--report",
            str(tmp_path / "rep"),
            "--urdf",
            str(tmp_path / "c.urdf"),
            "--csv",
            str(tmp_path / "p.csv"),
            "-q",
        ]
    )
    assert code == 0
    assert (tmp_path / "rep" / "report.html").is_file() and (tmp_path / "rep" / "plots" / "spectrum.png").is_file()
    assert (tmp_path / "c.urdf").is_file() and (tmp_path / "p.csv").read_text().startswith("name,kind")


def test_verify_for_another_robot(tmp_path, pose_file, ur5):
    """A verify file for another robot is named with both joint lists."""
    model = CalibrationModel(ur5, __import__("pincal").offsets_preset(ur5))
    q = sample_configurations(model, 10, np.random.default_rng(1))
    other = tmp_path / "ur5.csv"
    write_pose_set(other, simulate_pose_set(model, model.parameters.nominal, q))
    code = main(["calibrate", str(pose_file), "--verify", str(other), "-q"])
    assert code == 1


def test_cli_calibrate_json(tmp_path, linkage, capsys):
    """Pincal calibrate writes the result JSON with DESIGN's fields and prints the tables."""
    model = CalibrationModel(linkage, paper_preset(linkage))
    rng = np.random.default_rng(4)

    truth = model.parameters.values(PAPER_UPDATED)
    for name, n in (("id.csv", 60), ("ver.csv", 49)):
        write_pose_set(
            tmp_path / name, simulate_pose_set(model, truth, sample_configurations(model, n, rng), rng, 3e-4, 3e-3)
        )
    out = tmp_path / "r.json"
    assert main(["calibrate", str(tmp_path / "id.csv"), "--verify", str(tmp_path / "ver.csv"), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "Table 3" in text and "Table 4" in text and "Table 5" in text and "AT-BOUND" in text
    d = json.loads(out.read_text())
    assert d["robot"] == "linkage" and d["preset"] == "paper"
    assert len([p for p in d["parameters"].values() if p["free"]]) == 20
    a2 = d["parameters"]["a2"]
    assert set(a2) >= {"nominal", "value", "std", "unit", "free", "identifiable", "at_bound"}
    assert a2["unit"] == "m" and a2["nominal"] == pytest.approx(0.6079)
    assert d["rms"]["identification"]["poses"] == 60 and d["rms"]["verification"]["poses"] == 49
    assert d["rms"]["identification"]["after"]["translation_m"] < d["rms"]["identification"]["before"]["translation_m"]
    assert d["identifiability"]["n_free"] == 20 and d["identifiability"]["rank"] == 18
    assert d["solver"]["converged"] is True


def test_cli_errors(tmp_path, pose_file, capsys):
    """Usage errors exit 2, data errors exit 1, each as one line without a traceback."""
    assert main(["calibrate", str(pose_file), "--preset", "nope"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown preset 'nope'" in err and "Traceback" not in err
    assert main(["calibrate", str(tmp_path / "missing.csv")]) == 1
    assert "measurement file not found" in capsys.readouterr().err
    assert main(["calibrate"]) == 2
    assert main(["calibrate", str(pose_file), "--json", str(pose_file)]) == 2
    assert f"refusing to overwrite input {pose_file}" in capsys.readouterr().err


def test_json_to_standard_output_is_the_only_stdout(pose_file, capsys):
    """--json - writes the strict result JSON to stdout; the tables (or -q's summary) go to stderr instead."""
    assert main(["calibrate", str(pose_file), "--json", "-"]) == 0
    out, err = capsys.readouterr()
    doc = json.loads(out)
    assert doc["preset"] == "paper" and "Table 3" in err and "Table 3" not in out
    assert main(["calibrate", str(pose_file), "--json", "-", "-q"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["preset"] == "paper"
    assert err.startswith("identification (12 poses) ") and "Table 3" not in err


def test_every_help_states_its_defaults_and_an_example():
    """Every command's --help has an example, and every option with a default says it (issue 26)."""
    from pincal.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert set(sub.choices) >= {"demo", "simulate", "calibrate", "design", "import-mocap", "view"}
    for name, p in sub.choices.items():
        text = p.format_help()
        assert "example" in text, name
        for action in p._actions:
            if not action.option_strings or action.default in (None, False, [], argparse.SUPPRESS):
                continue
            assert "default" in (p._get_formatter()._get_help_string(action) or ""), (name, action.option_strings)
        if any("--robot" in a.option_strings for a in p._actions):
            assert "xacro" in text, name

    def flat(name: str) -> str:
        return " ".join(sub.choices[name].format_help().split())

    assert "(default: auto)" in flat("calibrate") and "auto (default): least squares" in flat("calibrate")
    assert "(default: D)" in flat("design") and "(default: 1)" in flat("import-mocap")


@pytest.mark.parametrize("where", ["before", "after"])
def test_quiet_before_or_after_the_command(pose_file, capsys, where):
    """-q silences the progress lines whether given before the command (pincal -q calibrate) or after it."""
    args = ["calibrate", str(pose_file), "--preset", "offsets"]
    assert main(args) == 0
    loud = capsys.readouterr().err
    assert "calibrating linkage" in loud
    assert main(["-q", *args] if where == "before" else [*args, "-q"]) == 0
    quiet = capsys.readouterr().err
    assert "calibrating linkage" not in quiet and "registered onto the data" not in quiet
    assert [line for line in quiet.splitlines() if not line.startswith("warning:")] == []


def test_a_reader_that_leaves_ends_the_tables_only(pose_file, tmp_path):
    """``pincal calibrate ... --json r.json | head``: no 'Broken pipe', status 0, the JSON written whole.

    An output asked *on* standard output (``--json -``) whose reader leaves is an error.
    """
    import subprocess
    import sys

    def run(*extra):
        cmd = [sys.executable, "-m", "pincal.cli", "calibrate", str(pose_file), *extra]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        proc.stdout.close()  # the reader leaves before the first line
        err = proc.stderr.read().decode()
        return proc.wait(timeout=120), err

    code, err = run("--json", str(tmp_path / "r.json"))
    assert code == 0 and "Broken pipe" not in err, err
    assert json.loads((tmp_path / "r.json").read_text())["preset"]
    code, err = run("--json", "-", "-q")
    assert code == 1 and "cannot write standard output: Broken pipe" in err, err


def test_the_verdict_ends_the_tables(pose_file, capsys):
    """Without -q the tables end with the verdict and its next steps, as -q prints them alone."""
    assert main(["calibrate", str(pose_file)]) == 0
    out = capsys.readouterr().out
    assert main(["calibrate", str(pose_file), "-q"]) == 0
    quiet = capsys.readouterr().out
    assert quiet.strip() and out.rstrip().endswith(quiet.rstrip())
