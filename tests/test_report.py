"""Reports: what they say, in which units, and the report and viewer pages in headless Chromium."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
from test_viewer import Chromium, browser_test

from pincal.cli import main
from pincal.kinds.pose_set import simulate_pose_set, write_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.presets import make_preset
from pincal.simulation.synthetic import perturb_parameters, sample_configurations


@pytest.fixture(scope="module")
def ur5_report(tmp_path_factory, ur5):
    """``pincal calibrate --preset auto --report`` on a UR5 with placement errors."""
    out = tmp_path_factory.mktemp("ur5_report")
    model = CalibrationModel(ur5, make_preset("placements", ur5))
    rng = np.random.default_rng(21)
    truth = perturb_parameters(model.parameters, rng, 1e-3, 2e-3)
    for name, n in (("id.csv", 30), ("ver.csv", 20)):
        write_pose_set(
            out / name, simulate_pose_set(model, truth, sample_configurations(model, n, rng), rng, 1e-4, 1e-3)
        )
    args = ["calibrate", str(out / "id.csv"), "--verify", str(out / "ver.csv"), "--robot", "ur5"]
    assert main([*args, "--report", str(out / "report"), "--json", str(out / "r.json"), "-q"]) == 0
    return out


def test_generic_report_for_a_ur5(ur5_report):
    """Generic names, errors per axis with p95 and max, model choice, provenance, mm and mrad only."""
    md = (ur5_report / "report" / "report.md").read_text()
    assert "platform" not in md and "Table 3" not in md and "Table 4" not in md and "Table 5" not in md
    for words in (
        "## Identification poses (30)",
        "## Verification poses (20)",
        "## Errors per axis",
        "translation 95th percentile (mm)",
        "rotation max (mrad)",
        "RMS rz (mrad)",
        "## Model choice (--preset auto)",
        "## Provenance",
        "Change = updated - nominal",
    ):
        assert words in md, words
    assert "(rad)" not in md and "| rad |" not in md
    d = json.loads((ur5_report / "r.json").read_text())
    for item in d["inputs"]:
        assert f"`{item['sha256'][:16]}`" in md
    assert d["pincal_version"] in md and d["created"] in md
    # every empty std cell says why
    for line in md.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) >= 7 and cells[1] in ("mm", "mrad"):
            assert cells[5] != "-" and (not cells[5].startswith("-") or "(" in cells[5]), line


def test_report_warns_when_calibration_did_not_help(tmp_path, ur5):
    """Worse than nominal on verification: a warning at the top of the report and on stderr."""
    model = CalibrationModel(ur5, make_preset("placements", ur5))
    ps = model.parameters
    rng = np.random.default_rng(22)
    truth = perturb_parameters(ps, rng, 1e-3, 2e-3)
    write_pose_set(tmp_path / "id.csv", simulate_pose_set(model, truth, sample_configurations(model, 30, rng)))
    nominal = ps.nominal.copy()
    nominal[[i for i, p in enumerate(ps) if p.kind.value in ("base", "tool")]] = truth[
        [i for i, p in enumerate(ps) if p.kind.value in ("base", "tool")]
    ]
    write_pose_set(tmp_path / "v.csv", simulate_pose_set(model, nominal, sample_configurations(model, 15, rng)))
    args = ["calibrate", str(tmp_path / "id.csv"), "--verify", str(tmp_path / "v.csv"), "--robot", "ur5"]
    assert main([*args, "--preset", "placements", "--report", str(tmp_path / "rep"), "-q", "--check"]) == 3
    md = (tmp_path / "rep" / "report.md").read_text()
    head = md.split("\n## ")[0]  # before the first section
    assert "> **Warning: the calibration did not help.**" in head and "worse than the nominal one" in head
    assert 'class="warning"' in (tmp_path / "rep" / "report.html").read_text()


def _load(chromium: Chromium, url: str, timeout: float = 60) -> None:
    chromium.events.clear()
    chromium.call("Page.navigate", url=url)
    deadline = time.monotonic() + timeout
    while chromium.eval("document.readyState") != "complete" or not chromium.eval(
        "Array.from(document.images).every(i => i.complete)"
    ):
        if time.monotonic() > deadline:
            raise TimeoutError(url)
        time.sleep(0.1)


@browser_test
def test_report_and_viewer_pages_in_chromium(demo, ur5_report):
    """The demo's report, its viewer page and a UR5 report load offline with no console message.

    Every plot decodes, and the report's link opens the viewer page, which loads silently too.
    """
    chromium = Chromium()
    try:
        for page in (demo / "report.html", ur5_report / "report" / "report.html"):
            _load(chromium, page.as_uri())
            assert chromium.messages() == []
            assert all(u.startswith(("file:", "data:")) for u in chromium.requests())
            sizes = chromium.eval("Array.from(document.images).map(i => i.naturalWidth)")
            assert len(sizes) >= 5 and min(sizes) > 100, sizes
        _load(chromium, (demo / "report.html").as_uri())
        href = chromium.eval("document.querySelector('a[href=\"viewer.html\"]').href")
        assert href == (demo / "viewer.html").as_uri()
        chromium.open(href)
        assert chromium.messages() == []
    finally:
        chromium.close()


def test_report_plots_exist_and_are_named(demo):
    """The demo's report embeds its five plots, each also a file under plots/."""
    html = (demo / "report.html").read_text()
    for key in ("errors", "histograms", "parameters", "correlation", "spectrum"):
        assert (demo / "plots" / f"{key}.png").stat().st_size > 5_000
    assert html.count("data:image/png;base64,") == 5
    assert Path(demo / "report.md").read_text().count("](plots/") == 5
