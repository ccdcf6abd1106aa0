"""Outliers are found, named and down-weighted by default; clean data keep least squares (issue 24, item 3)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import chi2

from pincal.calibration.outliers import chi2_quantile
from pincal.calibration.pipeline import run_calibration
from pincal.calibration.result_file import result_json
from pincal.calibration.results import result_from_dict
from pincal.estimation.options import SolverOptions
from pincal.kinds.pose_set import PoseSet, simulate_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.presets import paper_preset, placements_preset
from pincal.simulation.synthetic import perturb_parameters, sample_configurations


@pytest.mark.parametrize("k", [1, 2, 3, 6, 12])
@pytest.mark.parametrize("tail", [1e-2, 1e-4, 1.7e-5, 1e-8])
def test_chi2_quantile_is_scipys(k, tail):
    assert chi2_quantile(k, tail) == pytest.approx(chi2.isf(tail, k), rel=1e-9)


def _sets(robot, preset, sigma, seed):
    """A true robot, 60 clean poses, the same with 3 poses moved by 5 cm, and 49 verification poses."""
    rng = np.random.default_rng(seed)
    model = CalibrationModel(robot, preset)
    truth = perturb_parameters(model.parameters, rng, 1e-3, 2e-3)
    clean = simulate_pose_set(model, truth, sample_configurations(model, 60, rng), rng, *sigma)
    verify = simulate_pose_set(model, truth, sample_configurations(model, 49, rng), rng, *sigma)
    moved = np.sort(rng.choice(60, size=3, replace=False))
    position = np.array(clean.position)
    d = rng.normal(size=(3, 3))
    position[moved] += 0.05 * d / np.linalg.norm(d, axis=1, keepdims=True)
    dirty = PoseSet(clean.joint_names, clean.labels, clean.q, position, clean.quaternion)
    return clean, dirty, verify, [clean.labels[i] for i in moved]


@pytest.fixture(scope="module", params=["ur5", "linkage"])
def case(request):
    robot = request.getfixturevalue(request.param)
    if request.param == "ur5":
        return "ur5", "placements", _sets(robot, placements_preset(robot), (1e-4, 1e-3), 11)
    return "linkage", "paper", _sets(robot, paper_preset(robot), (3.5e-4, 3.5e-3), 12)


def _run(robot, preset, poses, verify, loss):
    return run_calibration(poses, verify, robot=robot, preset=preset, solver=SolverOptions(loss=loss)).result


def test_outliers_are_named_and_down_weighted_by_default(case):
    """Three poses moved by 5 cm: exactly they are named; the default verifies within 10 % of the clean fit.

    Plain least squares (``--loss linear``) names them too but is pulled off by several times.
    """
    robot, preset, (clean, dirty, verify, moved) = case
    reference = _run(robot, preset, clean, verify, "auto").verification[1].rms_translation
    auto = _run(robot, preset, dirty, verify, "auto")
    assert sorted(o.label.split("'")[1] for o in auto.outliers.found) == sorted(moved)
    assert auto.outliers.robust == "cauchy" and any("look like outliers" in w for w in auto.warnings)
    assert auto.verification[1].rms_translation < 1.1 * reference
    linear = _run(robot, preset, dirty, verify, "linear")
    assert linear.outliers.robust is None and {o.label for o in linear.outliers.found} >= {
        o.label for o in auto.outliers.found
    }
    assert linear.verification[1].rms_translation > 3 * reference
    # the uncertainty leaves the outliers out: its noise is the clean fit's, not the 5 cm errors'
    assert auto.uncertainty.sigma < 1.5 * _run(robot, preset, clean, verify, "auto").uncertainty.sigma


def test_clean_data_keep_plain_least_squares_exactly(case):
    """No outlier in clean data: the default is least squares to the bit, and says nothing."""
    robot, preset, (clean, _, verify, _) = case
    auto, linear = _run(robot, preset, clean, verify, "auto"), _run(robot, preset, clean, verify, "linear")
    assert not auto.outliers.found and auto.outliers.robust is None
    np.testing.assert_array_equal(auto.values, linear.values)
    assert not any("outlier" in w for w in auto.warnings)


def test_outliers_round_trip_through_the_result_json(case):
    robot, preset, (_, dirty, verify, _) = case
    run = run_calibration(dirty, verify, robot=robot, preset=preset)
    doc = json.loads(result_json(run.result, calibration=run))
    assert len(doc["outliers"]["found"]) == 3 and doc["outliers"]["robust_loss"] == "cauchy"
    assert result_from_dict(doc, run.result.model).outliers == run.result.outliers
