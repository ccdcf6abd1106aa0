"""Data that cannot answer are said to be so before the solve, and do not run away (issue 24, item 4)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pincal.calibration.excitation import UNDETERMINED_RATIO, Excitation
from pincal.calibration.pipeline import run_calibration
from pincal.calibration.result_file import result_json
from pincal.calibration.results import result_from_dict
from pincal.cli import main
from pincal.estimation.options import AnalysisOptions
from pincal.kinds.pose_set import simulate_pose_set, write_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.presets import placements_preset
from pincal.simulation.synthetic import perturb_parameters, sample_configurations


@pytest.fixture(scope="module")
def ur5_sets(ur5):
    """A true UR5 (1 mm / 2 mrad off) measured three ways, and verification poses spread over the limits.

    Poses spread over the limits, clustered near one configuration, and spread with one joint frozen.
    """
    rng = np.random.default_rng(7)
    model = CalibrationModel(ur5, placements_preset(ur5))
    truth = perturb_parameters(model.parameters, rng, 1e-3, 2e-3)
    spread = sample_configurations(model, 60, rng)
    clustered = spread[0] + rng.normal(scale=0.005, size=spread.shape)
    frozen = spread.copy()
    frozen[:, 3] = 0.3

    def measured(q):
        return simulate_pose_set(model, truth, q, rng, 1e-4, 1e-3)

    verify = measured(sample_configurations(model, 49, rng))
    return {"spread": measured(spread), "clustered": measured(clustered), "frozen": measured(frozen)}, verify


def _run(poses, verify, tolerance=(1e-3, 1e-3)):
    options = AnalysisOptions(tolerance=tolerance)
    return run_calibration(poses, verify, robot="ur5", preset="placements", analysis=options)


def test_clustered_poses_are_undetermined_and_the_tolerance_prior_keeps_them_from_running_away(ur5_sets):
    """60 poses within 0.005 rad of one configuration: said before the solve, a concern, and not worse than nominal.

    Without the nominal-tolerance prior the same fit extrapolates to several times the nominal error.
    """
    sets, verify = ur5_sets
    run = _run(sets["clustered"], verify)
    ex = run.result.excitation
    assert ex.undetermined and ex.ratio > UNDETERMINED_RATIO and ex.tolerance == (1e-3, 1e-3)
    assert any("cannot determine" in w for w in run.result.warnings)
    assert run.result.concerns() and "cannot determine" in run.result.concerns()[0]
    before, after = run.result.verification
    assert after.rms_translation < 1.05 * before.rms_translation
    loose = _run(sets["clustered"], verify, tolerance=None)
    assert loose.result.excitation.undetermined and loose.result.excitation.tolerance is None
    assert loose.result.verification[1].rms_translation > 2 * before.rms_translation


def test_spread_poses_are_determined_and_solved_as_before(ur5_sets):
    """Well-spread poses: a ratio of the order of ten, no note, no prior: the same values as without the check."""
    sets, verify = ur5_sets
    run = _run(sets["spread"], verify)
    ex = run.result.excitation
    assert not ex.undetermined and 1 <= ex.ratio < 100 and ex.tolerance is None and not ex.still
    assert not any("cannot determine" in w or "never moves" in w for w in run.result.warnings)
    np.testing.assert_array_equal(run.result.values, _run(sets["spread"], verify, tolerance=None).result.values)
    before, after = run.result.verification
    assert after.rms_translation < 0.2 * before.rms_translation


def test_a_joint_that_never_moves_is_named(ur5_sets):
    """wrist_1_joint held at 0.3 rad in every pose: named, with what to do."""
    sets, verify = ur5_sets
    run = _run(sets["frozen"], verify)
    assert [j for j, _ in run.result.excitation.still] == ["wrist_1_joint"]
    assert any("joint wrist_1_joint never moves" in w for w in run.result.warnings)


def test_excitation_round_trips_through_the_result_json(ur5_sets):
    """The result JSON keeps what the data excite; a result read back has the same concern."""
    sets, verify = ur5_sets
    run = _run(sets["clustered"], verify)
    doc = json.loads(result_json(run.result, calibration=run))
    assert doc["excitation"]["undetermined"] is True
    back = Excitation.from_dict(doc["excitation"])
    assert back == run.result.excitation
    loaded = result_from_dict(doc, run.result.model)
    assert loaded.concerns() == run.result.concerns()


def test_check_exits_3_when_the_data_cannot_determine_the_result(ur5_sets, tmp_path, capsys):
    """--check turns undetermined data into status 3 even without verification poses, with the reason."""
    sets, _ = ur5_sets
    path = tmp_path / "clustered.csv"
    write_pose_set(path, sets["clustered"])
    assert main(["-q", "calibrate", str(path), "--robot", "ur5", "--preset", "placements", "--check"]) == 3
    err = capsys.readouterr().err
    assert "CALIBRATION UNDETERMINED" in err and "cannot determine" in err
    spread = tmp_path / "spread.csv"
    write_pose_set(spread, sets["spread"])
    assert main(["-q", "calibrate", str(spread), "--robot", "ur5", "--preset", "placements", "--check"]) == 0
