"""The distance kind: wire or laser lengths from fixed anchors to the tool point.

The properties every kind has (exact Jacobian, whitening, files, simulation, noise-free
recovery) are tests/test_every_kind.py's; here what is the distance kind's own.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from kinds_support import observations, setup_for

from pincal.cli import main
from pincal.exceptions import DataError
from pincal.kinds import registry
from pincal.kinds.distance import fit_anchor, offset_name


def test_an_anchor_and_its_offset_come_back_from_exact_lengths():
    """The closed-form start is exact on noise-free lengths, with the offset free or known."""
    rng = np.random.default_rng(0)
    points = rng.uniform(-0.5, 0.5, size=(20, 3))
    anchor, l0 = np.array([0.9, -0.7, 1.3]), 0.037
    lengths = np.linalg.norm(points - anchor, axis=1) + l0
    c, off = fit_anchor(points, lengths, None)
    np.testing.assert_allclose(c, anchor, atol=1e-12)
    assert abs(off - l0) < 1e-12
    c, off = fit_anchor(points, lengths, l0)
    np.testing.assert_allclose(c, anchor, atol=1e-12)
    assert off == l0


def test_the_anchors_and_offsets_are_nuisance_parameters(ur5):
    """Each anchor has x, y, z and an offset; a known offset (settings) is not identified."""
    _, _, data, sim = observations(ur5, "distance", n=20, sigma=1e-14)
    setup = setup_for(ur5, "distance", data)
    names = setup.model.parameters.names
    for a in sim.world["distance"]:
        assert {f"anchor.{a}.x", f"anchor.{a}.y", f"anchor.{a}.z", offset_name(a)} <= set(names)
    known = registry.kind("distance").settings({"anchor": {"a1": {"offset": 0.05}}}, data.settings, "t.toml")
    fixed = setup_for(ur5, "distance", type(data)(**{**data.__dict__, "settings": known}))
    assert offset_name("a1") not in fixed.model.parameters.names
    assert offset_name("a2") in fixed.model.parameters.names


def test_lengths_fix_the_scale_of_the_robot(ur5):
    """Unlike a sphere of unknown radius, lengths of different sizes see every link length: full rank."""
    from pincal.calibration.identify import calibrate

    _, _, data, _ = observations(ur5, "distance", n=40, sigma=1e-14)
    setup = setup_for(ur5, "distance", data)
    res = calibrate(setup.model, list(setup.blocks))
    assert not res.identifiability.fixed
    assert res.blocks[0].after < 1e-9


@pytest.mark.parametrize(
    "csv,toml,match",
    [
        ("config,j1,anchor,length\nc1,0.1,a1,-0.2\n", None, r"row 2, column length: -0.2 m; a length is > 0"),
        (
            "config,j1,anchor,length\n" + "".join(f"c{i},0.{i},a1,1.{i}\n" for i in range(5)),
            None,
            r"rows 2, 3, 4, 5, 6, column anchor: distance a1 has 5 observation\(s\); a distance needs at least 6",
        ),
        (
            "config,j1,anchor,length\nc1,0.1,a1,1.2\n",
            "[anchor.a1]\nposition = [1, 2]\n",
            r"anchor a1: position \[x, y, z\] must be a list of 3 numbers",
        ),
        (
            "config,j1,anchor,length\nc1,0.1,a1,1.2\n",
            "[anchor.a1]\ncolour = 3\n",
            r"anchor a1: unknown keys \['colour'\]",
        ),
        ("config,j1,anchor,length\nc1,0.1,a1,1200\nc2,0.2,a1,1300\n", None, r"look like millimetres"),
    ],
)
def test_bad_files_are_one_line_naming_the_place(tmp_path, csv, toml, match):
    """A negative length, too few readings, bad settings, millimetres: one DataError line, the file named."""
    path = tmp_path / "d.csv"
    path.write_text(csv)
    if toml is not None:
        path.with_suffix(".toml").write_text(toml)
    with pytest.raises(DataError, match=match) as info:
        registry.read_measurement(path)
    assert "\n" not in str(info.value) and "d." in str(info.value)


def test_simulate_then_calibrate_on_the_command_line(tmp_path, capsys):
    """Pincal simulate --kind distance, then calibrate: the held-out poses' positions improve tenfold."""
    out = tmp_path / "wires"
    assert (
        main(["simulate", "--robot", "ur5", "--kind", "distance", "--seed", "3", "--poses", "40", "--out", str(out)])
        == 0
    )
    truth = json.loads((out / "truth.json").read_text())
    assert truth["kind"] == "distance" and "anchor a1" in truth["objects"]
    code = main(
        [
            "calibrate",
            str(out / "identification.csv"),
            "--robot",
            "ur5",
            "--preset",
            "placements",
            "--regularize",
            "workspace",
            "--verify",
            str(out / "verification.csv"),
            str(out / "verification_poses.csv"),
            "--json",
            str(tmp_path / "r.json"),
        ]
    )
    assert code == 0
    doc = json.loads((tmp_path / "r.json").read_text())
    rms = doc["rms"]["verification"]
    assert rms["after"]["translation_m"] < 0.1 * rms["before"]["translation_m"]
    assert rms["after"]["rotation_rad"] is None  # a point kind does not judge the tool's orientation
    assert "anchor.a1.offset" in doc["parameters"]
    assert "distance" in capsys.readouterr().out
