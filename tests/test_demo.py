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
