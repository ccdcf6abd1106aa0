"""The checks every measurement reader shares (pincal.kinds.validation): every kind refuses what pose sets refuse."""

from __future__ import annotations

import os

import numpy as np
import pytest
from kinds_support import observations

from pincal.calibration.pipeline import run_calibration
from pincal.exceptions import DataError, UsageError
from pincal.kinds import registry
from pincal.kinds.observations import Observations
from pincal.kinds.validation import check_numbers, repeats

TABLE_KINDS = ("points", "plane", "sphere", "pixels", "distance")


def _write(folder, kind, obs, name="m"):
    """The CSV and TOML of ``obs`` in ``folder``; the CSV's path."""
    files = registry.kind(kind).files(obs)
    for suffix, text in files.items():
        (folder / f"{name}{suffix}").write_text(text)
    return folder / f"{name}.csv"


def _lines(path):
    return path.read_text().splitlines(keepends=True)


@pytest.fixture(scope="module")
def simulated(ur5):
    """Noise-free observations of every table kind on the UR5."""
    return {k: observations(ur5, k, n=12, seed=5)[2] for k in TABLE_KINDS}


def test_repeats_points_each_row_to_its_first_equal():
    """repeats() gives, per row, the index of the first equal row: itself when unique."""
    a = np.array([[1.0, 2], [3, 4], [1, 2], [5, 6], [3, 4]])
    assert repeats(a).tolist() == [0, 1, 0, 3, 1]
    assert repeats(a[:, :1], a[:, 1:]).tolist() == [0, 1, 0, 3, 1]
    assert repeats(np.zeros((0, 2))).size == 0


def test_check_numbers_names_row_and_column():
    """An absurd joint or position, and millimetres, are refused with row and column (or the median)."""
    q = np.zeros((3, 2))
    p = np.full((3, 3), 0.5)
    check_numbers(q, ["a", "b"], [2, 3, 4], p, "xyz", [2, 3, 4], "f.csv")
    q[1, 1] = 2e6
    with pytest.raises(DataError, match=r"f.csv: row 3, column b: 2e\+06 is beyond"):
        check_numbers(q, ["a", "b"], [2, 3, 4], p, "xyz", [2, 3, 4], "f.csv")
    with pytest.raises(DataError, match=r"look like millimetres: the median is 866.0 m"):
        check_numbers(np.zeros((3, 2)), ["a", "b"], [2, 3, 4], p * 1000, "xyz", [2, 3, 4], "f.csv")


@pytest.mark.parametrize("kind", TABLE_KINDS)
def test_every_kind_refuses_a_repeated_row(kind, simulated, tmp_path):
    """Each kind's reader refuses a row given twice, naming both rows (as a pose set refuses a repeated label)."""
    path = _write(tmp_path, kind, simulated[kind])
    lines = _lines(path)
    path.write_text("".join([*lines, lines[2]]))
    with pytest.raises(DataError, match=rf"m.csv: row {len(lines) + 1} repeats row 3 \(the same configuration"):
        registry.read_measurement(path)


@pytest.mark.parametrize("kind", ("points", "pixels", "distance"))
def test_every_kind_refuses_an_object_seen_twice_in_one_configuration(kind, simulated, tmp_path):
    """One marker, target point or anchor seen twice in one configuration with other values: refused, rows named."""
    path = _write(tmp_path, kind, simulated[kind])
    lines = _lines(path)
    cells = lines[2].rstrip("\n").split(",")
    cells[-1] = repr(float(cells[-1]) + 0.5)
    path.write_text("".join([*lines, ",".join(cells) + "\n"]))
    with pytest.raises(DataError, match=rf"row {len(lines) + 1} repeats row 3 with other values \(configuration"):
        registry.read_measurement(path)


@pytest.mark.parametrize("kind", TABLE_KINDS)
def test_every_kind_refuses_a_row_copied_under_another_label(kind, simulated, tmp_path):
    """A row copied under a new configuration label (same joints, ids and values) is a duplicate, as in a pose set."""
    path = _write(tmp_path, kind, simulated[kind])
    lines = _lines(path)
    cells = lines[1].split(",", 1)
    path.write_text("".join([*lines, "copied," + cells[1]]))
    with pytest.raises(DataError, match=rf"row {len(lines) + 1} repeats row 2 under another configuration label"):
        registry.read_measurement(path)


@pytest.mark.parametrize("kind", ("points", "distance"))
def test_metre_kinds_refuse_millimetres(kind, simulated, tmp_path):
    """Positions (points) and lengths (distance) in millimetres are refused as in a pose set."""
    obs: Observations = simulated[kind]
    mm = obs._with(values=obs.values * 1000)
    with pytest.raises(DataError, match=r"m.csv: the (positions|length values) look like millimetres"):
        registry.read_measurement(_write(tmp_path, kind, mm))


@pytest.mark.parametrize("kind", TABLE_KINDS)
def test_every_kind_refuses_joints_in_degrees(kind, simulated, ur5, tmp_path):
    """Joint readings in degrees are refused by the calibration of any kind, naming the row, joint and degrees."""
    obs: Observations = simulated[kind]
    path = _write(tmp_path, kind, obs._with(q=np.degrees(obs.q)))
    data = registry.read_measurement(path)
    with pytest.raises(DataError, match=r"m.csv: configuration 'c001' \(row 2\), joint .* looks like degrees"):
        run_calibration(data, robot=ur5, preset="offsets")


def test_a_negative_sphere_radius_is_refused(simulated, tmp_path):
    """A sphere of negative radius in the TOML: refused, naming the TOML and the sphere."""
    path = _write(tmp_path, "sphere", simulated["sphere"])
    path.with_suffix(".toml").write_text('kind = "sphere"\n[radius]\ns1 = -0.2\n')
    with pytest.raises(DataError, match=r"m.toml: radius of sphere s1 must be > 0 \[m\], got -0.2"):
        registry.read_measurement(path)


def test_a_file_given_twice_is_refused_by_path_link_and_content(simulated, tmp_path):
    """The same file by its path, another spelling, a link, or a byte copy: refused, naming both and their roles."""
    path = _write(tmp_path, "sphere", simulated["sphere"])
    other = tmp_path / "sub"
    other.mkdir()
    (other / "link.csv").symlink_to(path)
    copy = _write(tmp_path, "sphere", simulated["sphere"], name="copy")
    with pytest.raises(UsageError, match=r"m.csv is given twice, as the identification file 1 and the identification"):
        registry.read_measurements([path, path])
    spelled = tmp_path / "sub" / ".." / "m.csv"
    with pytest.raises(UsageError, match=r"m.csv and .*sub/../m.csv are one file, given twice"):
        registry.read_measurements([path, spelled])
    with pytest.raises(UsageError, match=r"link.csv are one file, given twice, as the identification file and the "):
        registry.read_measurements([path], [other / "link.csv"])
    with pytest.raises(UsageError, match=r"copy.csv \(verification file\) has the same bytes as .*m.csv"):
        registry.read_measurements([path], [copy])
    first, _ = registry.read_measurements([path])  # alone: read
    assert len(first) == 1 and os.path.samefile(first[0].source, path)


def test_two_files_defining_one_object_name_both(simulated, ur5, tmp_path):
    """Two sphere files of the same sphere id (different rows): the calibration names both files and the object."""
    obs: Observations = simulated["sphere"]
    a = _write(tmp_path, "sphere", obs.of_configurations(np.arange(0, 6)), name="a")
    b = _write(tmp_path, "sphere", obs.of_configurations(np.arange(6, 12)), name="b")
    data, _ = registry.read_measurements([a, b])
    with pytest.raises(DataError, match=r"b.csv and .*a.csv both define sphere.s1 \(parameter sphere.s1.x\)"):
        run_calibration(data, robot=ur5, preset="offsets")
    with pytest.raises(DataError, match=r"b.csv and .*a.csv both define sphere.s1"):
        run_calibration(data, robot=ur5, preset="auto")  # (every candidate fails alike: the data are said to)
