"""Results people use: the demo, reports, the calibrated URDF, the viewer, the command line."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from pincal.calibrate import calibrate
from pincal.calibration_model import CalibrationModel
from pincal.cli import build_parser, main
from pincal.exceptions import UsageError
from pincal.paper_data import PAPER_UPDATED
from pincal.presets import make_preset
from pincal.synthetic import sample_configurations, simulate_pose_set
from pincal.urdf_export import export_urdf

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROME_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
    "--disable-sync",
]


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    assert main(["demo", "--out", str(out), "--poses", "14", "--verify", "8", "--seed", "3", "-q"]) == 0
    return out


def test_demo_outputs_consistent(demo):
    """The demo writes every promised output, consistent with its result JSON."""
    for name in (
        "report.html",
        "report.md",
        "result.json",
        "parameters.csv",
        "calibrated_linkage.urdf",
        "viewer.html",
        "plots/errors.png",
        "plots/histograms.png",
        "plots/parameters.png",
        "plots/spectrum.png",
        "poses/identification.csv",
        "poses/verification.csv",
        "poses/base.csv",
        "raw/truth.json",
        "raw/config.toml",
    ):
        assert (demo / name).is_file(), name
    d = json.loads((demo / "result.json").read_text())
    assert d["rms"]["identification"]["poses"] == 14 and d["rms"]["verification"]["poses"] == 8
    md = (demo / "report.md").read_text()
    after = d["rms"]["identification"]["after"]["translation_m"] * 1e3
    assert f"{after:.3f}" in md
    with (demo / "parameters.csv").open() as fh:
        rows = {r["name"]: r for r in csv.DictReader(fh)}
    for name, p in d["parameters"].items():
        assert float(rows[name]["value"]) == pytest.approx(p["value"], abs=1e-15)
    html = (demo / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 4 and "<table>" in html
    model = pin.buildModelFromUrdf(str(demo / "calibrated_linkage.urdf"), mimic=True)
    assert model.nq == 4


@pytest.mark.parametrize(
    "robot_name,preset", [("linkage", "paper"), ("linkage", "placements"), ("ur5", "placements"), ("ur5", "offsets")]
)
def test_urdf_round_trip(robot_name, preset, request, tmp_path):
    """Pinocchio loading the exported URDF reproduces the calibrated FK to 1e-9 m."""
    robot = request.getfixturevalue(robot_name)
    model = CalibrationModel(robot, make_preset(preset, robot))
    ps = model.parameters
    rng = np.random.default_rng(2)
    truth = ps.values(PAPER_UPDATED) if preset == "paper" else ps.nominal + rng.normal(scale=0.01, size=len(ps))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = calibrate(model, simulate_pose_set(model, truth, sample_configurations(model, 30, rng)))
    out = export_urdf(res, tmp_path / "sub" / "calibrated.urdf")
    exported = pin.buildModelFromUrdf(str(out), mimic=bool(robot.couplings))
    assert exported.nq == robot.nq
    data = exported.createData()
    fid = exported.getFrameId(robot.frame)
    calibrated = res.calibrated_model()
    dc = calibrated.createData()
    for q in sample_configurations(model, 25, rng):
        pin.framesForwardKinematics(exported, data, q)
        pin.framesForwardKinematics(calibrated, dc, robot.expand(q))
        assert np.linalg.norm(data.oMf[fid].translation - dc.oMf[fid].translation) < 1e-9
        assert np.abs(data.oMf[fid].rotation - dc.oMf[fid].rotation).max() < 1e-9
    # names, limits and mesh files survive; the input is never overwritten
    import yourdfpy

    u = yourdfpy.URDF.load(str(out), build_scene_graph=False, load_meshes=False)
    src = yourdfpy.URDF.load(str(robot.urdf_path), build_scene_graph=False, load_meshes=False)
    assert [j.name for j in u.robot.joints] == [j.name for j in src.robot.joints]
    for link in u.robot.links:
        for v in link.visuals:
            if v.geometry.mesh is not None and not v.geometry.mesh.filename.startswith("package://"):
                assert (out.parent / v.geometry.mesh.filename).is_file()
    with pytest.raises(UsageError, match="refusing to overwrite the input"):
        export_urdf(res, robot.urdf_path)


def _nonblank(png: Path) -> tuple[float, int]:
    from PIL import Image

    im = np.asarray(Image.open(png).convert("RGB"), dtype=float)
    # the robot's link colours (blue crank 0.2 0.45 0.8, red link 0.75 0.25 0.25) stand out of
    # meshcat's blue-grey background; count strongly red pixels
    red = int(np.sum((im[..., 0] > 150) & (im[..., 1] < 110) & (im[..., 2] < 110)))
    return float(im.std()), red


@pytest.mark.browser
@pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (Debian package 'chromium'); .ci/run installs it"
)
def test_viewer_page_renders_in_headless_chromium(demo, tmp_path):
    """Pincal view --html writes an offline page that headless Chromium renders with the robot."""
    page = tmp_path / "view.html"
    assert (
        main(
            [
                "view",
                str(demo / "result.json"),
                "--poses",
                str(demo / "poses" / "verification.csv"),
                "--html",
                str(page),
                "-q",
            ]
        )
        == 0
    )
    shot = tmp_path / "shot.png"
    subprocess.run(
        [
            CHROMIUM,
            *CHROME_FLAGS,
            f"--user-data-dir={tmp_path / 'profile'}",
            "--window-size=900,700",
            "--virtual-time-budget=8000",
            f"--screenshot={shot}",
            page.as_uri(),
        ],
        check=True,
        capture_output=True,
        timeout=120,
    )
    std, red = _nonblank(shot)
    assert std > 10.0, "screenshot is blank"
    assert red > 50, "the robot's red link is not visible"


def test_view_serves_on_loopback(demo):
    """Without --html the viewer serves on 127.0.0.1 and prints its URL."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "pincal.cli", "view", str(demo / "result.json")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stdout.readline()
        assert "viewer at http://127.0.0.1:" in line, line + proc.stderr.read() if proc.poll() is not None else line
        import urllib.request

        url = line.split("viewer at ")[1].split()[0]
        with urllib.request.urlopen(url, timeout=10) as r:
            assert r.status == 200
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


def test_every_command_has_help_with_example(capsys):
    """--help of every command shows an example."""
    parser = build_parser()
    commands = parser._subparsers._group_actions[0].choices  # noqa: SLF001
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


DATA = ROOT.parent / "shared" / "data" / "tiago"


@pytest.mark.skipif(not DATA.is_dir(), reason=f"TIAGo data not found in {DATA} (shared/ absent)")
@pytest.mark.parametrize(
    "script,args,expect",
    [
        ("tiago_study.py", ["--quick", "--folds", "3"], "| point 1 | offsets | - | 17/14 | 2.876 |"),
        ("compare_figaroh.py", ["--no-figaroh", "--repeats", "1"], "| TIAGo mocap | offsets | 2.876 | 4.229 |"),
    ],
)
def test_benchmark_scripts_run(script, args, expect):
    """The real-data scripts run and print the reproduced figures."""
    out = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / script), *args], capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr
    assert expect in out.stdout, out.stdout


@pytest.mark.parametrize(
    "script,args",
    [("make_linkage.py", ["--check"]), ("bench_identify.py", ["--sizes", "60", "--repeats", "1", "--fd-max", "60"])],
)
def test_scripts_run(script, args):
    """Every script runs (with small arguments)."""
    out = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / script), *args],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "MPLBACKEND": "Agg"},
    )
    assert out.returncode == 0, out.stderr
