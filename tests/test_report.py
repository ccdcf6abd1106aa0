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
    """The demo's report embeds its seven plots (the map and the joints' among them), each also a file under plots/."""
    html = (demo / "report.html").read_text()
    for key in ("map", "joints", "errors", "histograms", "parameters", "correlation", "spectrum"):
        assert (demo / "plots" / f"{key}.png").stat().st_size > 5_000
    assert html.count("data:image/png;base64,") == 7
    assert Path(demo / "report.md").read_text().count("](plots/") == 7


def _section(md: str, title: str) -> list[str]:
    lines = md.splitlines()
    start = lines.index(title)
    end = next((k for k in range(start + 1, len(lines)) if lines[k].startswith("## ")), len(lines))
    return lines[start + 1 : end]


def test_report_answers_did_it_work_where_and_what_next(ur5_report):
    """The verdict's numbers are the result's, the worst poses are sorted, the registration is its own step.

    Also: the not-identifiable parameters are one line per joint instead of zero rows, the glossary
    explains the jargon, the viewer command is given, ISO 9283 says what it needs.
    """
    md = (ur5_report / "report" / "report.md").read_text()
    d = json.loads((ur5_report / "r.json").read_text())
    v = d["rms"]["verification"]
    b, a = v["before"]["translation_m"] * 1e3, v["after"]["translation_m"] * 1e3
    verdict = _section(md, "## Verdict")
    assert verdict[1].startswith(f"**verification (20 poses) {b:.3f} -> {a:.3f} mm, {100 * (1 - a / b):.0f} % better")
    assert any(line.startswith("- next: ") for line in verdict)
    assert "`pincal view RESULT.json --poses " in md
    steps = _section(md, "## What was done")
    assert any("**Base and tool registered onto the identification data**" in line for line in steps)
    registered = next(line for line in steps if "Registered:" in line)
    assert f"X {d['parameters']['X']['nominal'] * 1e3:.3f} mm" in registered
    rows = [line for line in _section(md, "## Worst poses") if line.startswith("| ") and line[2:5] in ("ide", "ver")]
    after = [float(r.split("|")[3]) for r in rows]
    assert len(rows) == 10 and after == sorted(after, reverse=True)
    worst = max(  # the per-pose residuals of the JSON
        np.linalg.norm(d["per_pose"][k]["after"]["position_m"], axis=1).max()
        for k in ("identification", "verification")
    )
    assert after[0] == pytest.approx(worst * 1e3, abs=5e-4)
    params = _section(md, "## Parameters")
    hidden = [n for n, p in d["parameters"].items() if p["free"] and not p["identifiable"]]
    assert hidden and not any(f"| {n} |" in line for line in params for n in hidden)
    assert any(line.startswith("Not identifiable from these data") and f"({len(hidden)};" in line for line in params)
    glossary = "\n".join(_section(md, "## Glossary"))
    for term in ("O1, O3, O4", "released", "dependent group", "excitation ratio", "not identifiable"):
        assert f"**{term}**" in glossary
    assert "No pose is repeated in these data" in "\n".join(
        _section(md, "## Pose accuracy and repeatability (ISO 9283)")
    )


def test_iso_9283_accuracy_and_repeatability_of_repeated_poses():
    """AP is the distance from the prediction to the measurements' barycentre, RP = mean + 3 std (ISO 9283 7.2)."""
    from pincal.calibration.iso9283 import pose_accuracy, repeated_groups
    from pincal.kinds.errors import ErrorStats

    rng = np.random.default_rng(5)
    q = np.repeat(rng.uniform(-1, 1, (3, 4)), [5, 1, 30], axis=0) + rng.normal(0, 1e-5, (36, 4))
    groups = repeated_groups(q)
    assert sorted(len(g) for g in groups) == [5, 30]
    measured = rng.normal(0, 1e-4, (36, 3)) + 0.5
    bias = np.array([1e-3, 0, 0])
    e_before = measured - (0.5 - bias)  # the nominal model predicts 1 mm off the barycentre
    e_after = measured - 0.5
    pair = (
        ErrorStats(np.linalg.norm(e_before, axis=1), None, e_before),
        ErrorStats(np.linalg.norm(e_after, axis=1), None, e_after),
    )
    ap = pose_accuracy(q, measured, pair)
    assert [len(r.rows) for r in ap] == [30, 5]
    rows = np.array(ap[0].rows)
    bary = measured[rows].mean(axis=0)
    assert ap[0].ap_before == pytest.approx(np.linalg.norm(bary - (0.5 - bias)), rel=1e-12)
    assert ap[0].ap_after == pytest.approx(np.linalg.norm(bary - 0.5), rel=1e-12)
    dist = np.linalg.norm(measured[rows] - bary, axis=1)
    assert ap[0].rp == pytest.approx(dist.mean() + 3 * dist.std(ddof=1), rel=1e-12)
    assert ap[0].ap_rotation_after is None


def test_verdict_and_worst_poses_name_the_outliers(ur5):
    """Three poses moved by 5 cm: the headline counts them, the next step names them once.

    The worst-poses table marks them ``outlier``; the verdict section shows the data's excitation ratio.
    """
    from test_outliers import _sets

    from pincal.calibration.pipeline import run_calibration
    from pincal.model.presets import placements_preset
    from pincal.outputs.report import report_markdown

    _, dirty, verify, moved = _sets(ur5, placements_preset(ur5), (1e-4, 1e-3), 11)
    run = run_calibration(dirty, verify, robot=ur5, preset="placements")
    verdict = run.verdict()
    assert "3 outliers down-weighted (cauchy loss)" in verdict.headline
    assert not verdict.headline.startswith("CALIBRATION")
    (step,) = [s for s in verdict.next_steps if "outlier" in s]
    assert all(f"'{m}'" in step for m in moved)
    assert not any("flagged poses" in s for s in verdict.next_steps)  # the flagged ones are the outliers
    md = report_markdown(run.result, {}, False, calibration=run)
    worst = md.split("## Worst poses")[1].split("\n## ")[0]
    marked = [line for line in worst.splitlines() if "outlier (" in line]
    assert sorted(line.split(" | ")[1] for line in marked) == sorted(moved)
    verdict_md = md.split("## Verdict")[1].split("\n## ")[0]
    assert "- data: excitation ratio" in verdict_md and "- data: 3 of 60 observations look like outliers" in verdict_md


def test_undetermined_data_head_the_verdict(ur5):
    """Poses bunched around one configuration: the verdict starts CALIBRATION UNDETERMINED, says spread them."""
    from pincal.calibration.pipeline import run_calibration

    model = CalibrationModel(ur5, make_preset("placements", ur5))
    rng = np.random.default_rng(5)
    truth = perturb_parameters(model.parameters, rng, 1e-3, 2e-3)
    q0 = sample_configurations(model, 1, rng)
    q = q0 + rng.uniform(-0.005, 0.005, size=(60, q0.shape[1]))
    poses = simulate_pose_set(model, truth, q, rng, 1e-4, 1e-3)
    verdict = run_calibration(poses, robot=ur5, preset="placements").verdict()
    assert verdict.headline.startswith("CALIBRATION UNDETERMINED: ")
    assert "spread over the workspace" in verdict.next_steps[0]
