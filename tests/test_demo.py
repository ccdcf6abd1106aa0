"""pincal demo: the paper's experiment end to end and its outputs."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pinocchio as pin
import pytest

ROOT = Path(__file__).resolve().parents[1]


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
        "plots/correlation.png",
        "calibrated_linkage_delta.yaml",
        "meshes/base.stl",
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
    assert html.count("data:image/png;base64,") == 7 and "<table>" in html
    model = pin.buildModelFromUrdf(str(demo / "calibrated_linkage.urdf"), mimic=True)
    assert model.nq == 4


def test_demo_explains_its_numbers(demo):
    """Both protocols side by side with the paper's values, the bound hits named, the viewer linked."""
    md = (demo / "report.md").read_text()
    assert "paper's protocol (base from Table 2)" in md and "base registered from the data" in md
    d = json.loads((demo / "result.json").read_text())
    ver = d["rms"]["verification"]["after"]["translation_m"] * 1e3
    assert f"-> {ver:.3f}" in md  # the paper's protocol column is the result JSON's calibration
    assert "Table 2 poses under the nominal model" in md and "end on a bound" in md
    assert "[Open the 3-D view of the errors](viewer.html)" in md
    assert '<a href="viewer.html">' in (demo / "report.html").read_text()


def test_demo_result_is_self_describing(demo):
    """The demo's JSON names its inputs by their final paths, with sha256, version and date."""
    import hashlib

    d = json.loads((demo / "result.json").read_text())
    assert d["pincal_version"] and d["created"].endswith("+00:00")
    roles = {i["role"]: i for i in d["inputs"]}
    assert set(roles) == {"identification", "verification", "base"}
    ident = Path(roles["identification"]["path"])
    assert ident == (demo / "poses" / "identification.csv").resolve()
    assert roles["identification"]["sha256"] == hashlib.sha256(ident.read_bytes()).hexdigest()
    assert "## Provenance" in (demo / "report.md").read_text()
    # the exported URDF's relative mesh references resolve beside it
    for mesh in __import__("re").findall(r'filename="([^"]+)"', (demo / "calibrated_linkage.urdf").read_text()):
        assert (demo / mesh).is_file(), mesh


def test_demo_last_line_names_every_output(demo):
    """The last line names the report first and every other output of the folder, plots/ included."""
    from pincal.demo import contents_line

    line = contents_line(demo, Path("where"), 1.0)
    assert line.startswith("\nopen where/report.html first; also in where/: ")
    named = line.split(": ", 1)[1].rsplit(" (", 1)[0].split(", ")
    promised = ["calibrated_linkage.urdf", "calibrated_linkage_delta.yaml", "meshes/", "parameters.csv", "plots/"]
    promised += ["poses/", "raw/", "report.md", "result.json", "viewer.html"]
    assert named == promised
