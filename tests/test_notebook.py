"""Notebook-friendly objects: short reprs, ``_repr_html_`` on what a user holds, one call for view, design, import."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import pincal
from pincal.kinds.pose_set import simulate_pose_set, write_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.presets import make_preset
from pincal.simulation.synthetic import perturb_parameters, sample_configurations

TIAGO = Path(__file__).resolve().parents[2] / "shared" / "data" / "tiago" / "qualisys_2021-11-30_static_postures.csv"


@pytest.fixture(scope="module")
def ur5_run(ur5):
    model = CalibrationModel(ur5, make_preset("placements", ur5))
    rng = np.random.default_rng(31)
    truth = perturb_parameters(model.parameters, rng, 1e-3, 2e-3)
    sets = [simulate_pose_set(model, truth, sample_configurations(model, n, rng), rng, 1e-4, 1e-3) for n in (40, 20)]
    return pincal.run_calibration(*sets, robot=ur5, preset="auto")


def test_what_a_user_holds_has_a_short_repr_and_html(ur5_run):
    """Every object of a run prints in a line or so (no array dumped) and shows itself in a notebook."""
    result = ur5_run.result
    held = [
        ur5_run,
        result,
        result.verdict(),
        ur5_run.choice,
        result.identification[1],
        result.identifiability,
        result.uncertainty,
        result.solver,
        ur5_run.poses,
    ]
    for obj in held:
        text = repr(obj)
        assert len(text) < 600 and "\n" not in text and "array([" not in text, type(obj).__name__
        html = obj._repr_html_() if hasattr(obj, "_repr_html_") else None
        if not isinstance(obj, pincal.PoseSet):
            assert html and html.startswith("<"), type(obj).__name__
    page = ur5_run._repr_html_()
    assert page.startswith("<p") and result.verdict().headline.split(" (")[0] in page  # the verdict first


def test_view_design_and_import_are_one_call(ur5_run, tmp_path):
    """pincal.view, pincal.design_experiment and pincal.import_mocap do what their commands do."""
    viewer = pincal.view(ur5_run, html_path=tmp_path / "v.html")
    assert [s.name for s in viewer.scene.sets] == ["identification", "verification"]
    assert (tmp_path / "v.html").read_text().startswith("<!DOCTYPE html>")
    assert "identification (40)" in repr(viewer) and viewer._repr_html_().startswith("<iframe srcdoc=")
    write_pose_set(tmp_path / "p.csv", ur5_run.verify)
    assert [s.name for s in pincal.view(ur5_run.result, [tmp_path / "p.csv"]).scene.sets] == ["p"]
    design = pincal.design_experiment(8, robot="ur5", preset="offsets", candidates=200, seed=3)
    assert len(design.configurations) == 8 and "Design(" in repr(design) and design._repr_html_().startswith("<pre>")
    if TIAGO.is_file():
        poses = pincal.import_mocap(TIAGO, (1, 2, 3, 4))
        assert len(poses) == 37 and not poses.position_only
