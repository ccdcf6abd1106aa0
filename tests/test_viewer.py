"""The meshcat viewer page and server."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import CHROME_FLAGS, CHROMIUM

from pincal.cli import main

ROOT = Path(__file__).resolve().parents[1]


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
