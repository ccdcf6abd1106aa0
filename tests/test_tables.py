"""Console tables: the paper's names for the paper, generic ones otherwise; mm, mrad and one sign."""

from __future__ import annotations

import re

import numpy as np
import pytest

from pincal.calibration.pipeline import run_calibration
from pincal.kinds.pose_set import simulate_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.paper_data import PAPER_UPDATED
from pincal.model.presets import make_preset
from pincal.outputs.tables import all_tables, error_rows, table4
from pincal.simulation.synthetic import perturb_parameters, sample_configurations


@pytest.fixture(scope="module")
def ur5_run(ur5):
    model = CalibrationModel(ur5, make_preset("placements", ur5))
    rng = np.random.default_rng(11)
    truth = perturb_parameters(model.parameters, rng, 1e-3, 2e-3)
    sets = [simulate_pose_set(model, truth, sample_configurations(model, n, rng), rng, 1e-4, 1e-3) for n in (30, 20)]
    return run_calibration(*sets, robot=ur5, preset="placements")


@pytest.fixture(scope="module")
def linkage_run(linkage):
    model = CalibrationModel(linkage, make_preset("paper", linkage))
    rng = np.random.default_rng(12)
    truth = model.parameters.values(PAPER_UPDATED)
    sets = [simulate_pose_set(model, truth, sample_configurations(model, n, rng), rng, 3e-4, 3e-3) for n in (30, 20)]
    return run_calibration(*sets, robot=linkage)


def test_generic_wording_for_other_robots(ur5_run):
    """No 'platform', no 'Table 3/4/5' for a UR5; the sets and the parameters are named for what they are."""
    text = all_tables(ur5_run.result)
    assert "platform" not in text and not re.search(r"Table [345]", text)
    for words in ("Identification poses (30)", "Verification poses (20)", "Parameters: nominal and identified"):
        assert words in text


def test_paper_names_for_the_paper(linkage_run):
    """The linkage's paper preset keeps the paper's table names and values (orientation in mrad)."""
    text = all_tables(linkage_run.result, paper=True)
    assert "Table 3" in text and "Table 4" in text and "Table 5" in text
    assert "paper Initial" in text and "35.000" in text  # the paper's 0.035 rad, in mrad


def _cell(line: str, k: int) -> float:
    return float(line.split()[k])


def test_change_is_updated_minus_nominal_in_mm_and_mrad(ur5_run):
    """Every row: change = updated - nominal, in mm for lengths and mrad for angles (from the values)."""
    res = ur5_run.result
    rows = {line.split()[0]: line for line in table4(res, show_fixed=True).splitlines()[2:]}
    for i, p in enumerate(res.parameters):
        if not p.free:
            continue
        line = rows[p.name]
        assert f"({'mm' if p.unit == 'm' else 'mrad'})" in line
        nom, upd, change = _cell(line, 2), _cell(line, 3), _cell(line, 4)
        assert nom == pytest.approx(res.nominal[i] * 1e3, abs=5e-4)
        assert upd == pytest.approx(res.values[i] * 1e3, abs=5e-4)
        assert change == pytest.approx((res.values[i] - res.nominal[i]) * 1e3, abs=5e-4)


def test_not_identifiable_parameters_are_one_line_per_owner(ur5_run):
    """Without --show-fixed the not-identifiable parameters are no zero rows but one line per joint or frame."""
    res = ur5_run.result
    text = table4(res)
    hidden = [n for n in res.identifiability.fixed if n not in res.released]
    assert hidden and f"not identifiable, held at their nominal values ({len(hidden)};" in text
    rows = [line.split()[0] for line in text.splitlines()[2:] if line and not line.startswith(" ")]
    assert not set(hidden) & set(rows)
    listed = [line for line in text.splitlines() if line.startswith("  ")]
    owners = {res.parameters[n].owner or res.parameters[n].kind.value for n in hidden}
    assert len(listed) == len(owners)


def test_every_missing_std_says_why(ur5_run, linkage_run):
    """A parameter without std has a flag or a note saying why (not identifiable, at a bound, released)."""
    for res in (ur5_run.result, linkage_run.result):
        for line in table4(res, paper=res.parameters.name == "paper", show_fixed=True).splitlines()[2:]:
            if line.split()[5] == "-":
                assert re.search(r"not-identifiable|AT-BOUND|dependent|fixed|no std: ", line), line
    notes = {ur5_run.result.std_note(n) for n in ur5_run.result.parameters.free_names}
    assert "not identifiable: dependent group" in notes and "" in notes


def test_error_rows_are_the_statistics(ur5_run):
    """RMS, 95th percentile, maximum and RMS per axis come from the per-pose errors (computed here)."""
    before, after = ur5_run.result.verification
    rows = dict(error_rows((before, after)))
    t = after.translation * 1e3
    assert float(rows["translation max (mm)"][1]) == pytest.approx(t.max(), abs=5e-4)
    assert float(rows["translation 95th percentile (mm)"][1]) == pytest.approx(np.percentile(t, 95), abs=5e-4)
    rz = after.rotation_error[:, 2] * 1e3
    assert float(rows["RMS rz (mrad)"][1]) == pytest.approx(np.sqrt(np.mean(rz**2)), abs=5e-4)
    x = before.position_error[:, 0] * 1e3
    assert float(rows["RMS x (mm)"][0]) == pytest.approx(np.sqrt(np.mean(x**2)), abs=5e-4)
