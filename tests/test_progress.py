"""Progress bars: off by default and when stderr is not a terminal, on with --progress, never with -q."""

from __future__ import annotations

import numpy as np
import pytest

from pincal.cli import main
from pincal.io import progress
from pincal.kinds.pose_set import simulate_pose_set, write_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.presets import offsets_preset
from pincal.simulation.synthetic import sample_configurations


@pytest.fixture()
def no_delay(monkeypatch):
    """Bars shown from the first item (the 2 s delay would make every test step too short)."""
    monkeypatch.setattr(progress, "DELAY", 0.0)
    monkeypatch.setattr(progress, "REFRESH", 0.0)


def test_off_by_default_yields_every_item(capsys, no_delay):
    """The library leaves bars off: ``track`` yields the items and writes nothing."""
    assert list(progress.track(range(5), "counting")) == [0, 1, 2, 3, 4]
    with progress.stage("a stage"):
        progress.step("part")
        progress.detail("iteration %d", 3)
    assert capsys.readouterr().err == ""


def test_bar_has_stage_count_rate_and_estimate(capsys, no_delay):
    """A bar names its stage and shows the count out of the total, the rate and the estimate."""
    with progress.showing(True):
        for _ in progress.track(range(40), "design: checking candidates", unit="candidate"):
            pass
    err = capsys.readouterr().err.replace("\r", "\n")
    assert "design: checking candidates" in err
    assert "40/40" in err and "candidate/s" in err and "<00:00" in err  # count, rate, estimate
    assert not progress.enabled()  # showing() restores the state


def test_stage_names_its_part_and_detail(capsys, no_delay, monkeypatch):
    """A stage shows the part running (``step``) and a detail (``detail``) beside the elapsed time."""
    with progress.showing(True), progress.stage("calibrate") as bar:
        progress.step("solving")
        progress.detail("iteration %d, cost %.4g", 7, 0.5)
        bar.refresh()
    err = capsys.readouterr().err
    assert "calibrate: solving: 00:00, iteration 7, cost 0.5" in err
    assert progress._stages == []


def _ur5_poses(tmp_path, ur5, n=40):
    model = CalibrationModel(ur5, offsets_preset(ur5))
    rng = np.random.default_rng(2)
    path = tmp_path / "ur5.csv"
    poses = simulate_pose_set(model, model.parameters.nominal, sample_configurations(model, n, rng), rng, 1e-4, 1e-3)
    write_pose_set(path, poses)
    return path


def test_cli_progress_only_when_asked(tmp_path, ur5, capsys, no_delay):
    """``--preset auto`` shows its cross-validation fits with --progress; none without it (no terminal) or with -q."""
    path = _ur5_poses(tmp_path, ur5)
    args = ["calibrate", str(path), "--robot", "ur5", "--preset", "auto"]
    assert main([*args, "--progress"]) == 0
    err = capsys.readouterr().err.replace("\r", "\n")
    assert "--preset auto: cross-validation" in err and "fit/s" in err
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "cross-validation:" not in err and "\r" not in err  # stderr is not a terminal here
    assert main([*args, "-q", "--progress"]) == 0
    assert "cross-validation" not in capsys.readouterr().err  # -q wins over --progress


def test_terminal_shows_bars_without_asking(tmp_path, ur5, capsys, no_delay, monkeypatch):
    """On a terminal, bars are on by default (the design's draw and its relaxation named)."""
    import sys

    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    out = tmp_path / "plan.csv"
    args = ["design", "--robot", "ur5", "--preset", "offsets", "--candidates", "150", "--select", "8", "-o", str(out)]
    assert main(args) == 0
    err = capsys.readouterr().err.replace("\r", "\n")
    assert "drawing configurations free of collisions" in err and "150/150" in err
    assert "design: relaxation (D-optimal weights)" in err and "iteration/s" in err


def test_bars_show_on_a_terminal_of_size_zero(no_delay, monkeypatch):
    """A pseudo-terminal that reports 0 x 0 (script, some CI runners) still gets its bars."""
    import os
    import pty
    import select
    import sys

    master, slave = pty.openpty()  # a new pseudo-terminal has no size (0 x 0) until one is set
    assert os.get_terminal_size(slave).columns == 0
    with os.fdopen(slave, "w") as tty:
        monkeypatch.setattr(sys, "stderr", tty)
        with progress.showing(True):
            for _ in progress.track(range(5), "drawing", unit="config"):
                pass
        tty.flush()
        monkeypatch.undo()
        out = ""  # read what arrives (in pieces on a busy machine) until the last count or 5 s
        while "5/5" not in out:
            ready, _, _ = select.select([master], [], [], 5.0)  # (nothing written: nothing to read)
            if not ready:
                break
            out += os.read(master, 65536).decode(errors="replace")
    os.close(master)
    assert "drawing" in out and "5/5" in out
