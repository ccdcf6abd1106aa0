"""Pose-set files and bad input: clear errors naming file, row and column; nothing half-written."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import assert_close

from pincal.calibrate import calibrate
from pincal.calibration_model import CalibrationModel
from pincal.cli import main
from pincal.exceptions import DataError, UsageError
from pincal.io_utils import write_text
from pincal.paper_data import PAPER_BASE
from pincal.poses import read_pose_set, write_pose_set
from pincal.presets import paper_preset, rpy_to_base
from pincal.synthetic import sample_configurations, simulate_pose_set

HEADER = "pose,j1,j2,j4,j5,x,y,z,qx,qy,qz,qw\n"


@pytest.fixture()
def pose_file(tmp_path, linkage):
    model = CalibrationModel(linkage, paper_preset(linkage))
    rng = np.random.default_rng(0)
    poses = simulate_pose_set(model, model.parameters.nominal, sample_configurations(model, 12, rng), rng, 1e-4, 1e-3)
    path = tmp_path / "poses.csv"
    write_pose_set(path, poses)
    return path


def test_round_trip(pose_file, linkage):
    """A written pose set reads back identically."""
    ps = read_pose_set(pose_file, linkage.joint_names)
    path2 = pose_file.with_name("again.csv")
    write_pose_set(path2, ps)
    assert path2.read_text() == pose_file.read_text()


def test_base_nominal_is_eq13(linkage):
    """The paper preset's nominal base frame is eq. (13) (X Y Z Rx Ry Rz of Table 4)."""
    model = CalibrationModel(linkage, paper_preset(linkage))
    T = model.base_pose(model.parameters.nominal)
    assert T.isApprox(rpy_to_base(**PAPER_BASE), 1e-12)


def _write(tmp_path, text, name="bad.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_missing_joint_column(tmp_path, linkage):
    """Missing or misnamed joint columns list the expected ones."""
    p = _write(tmp_path, "pose,j1,j2,j4,x,y,z,qx,qy,qz,qw\na,0,0,0,1,0,0,0,0,0,1\n")
    with pytest.raises(DataError, match=r"bad.csv: joint columns j1, j2, j4 do not match .* j1, j2, j4, j5"):
        read_pose_set(p, linkage.joint_names)


def test_nan_named_by_row_and_column(tmp_path, linkage):
    """NaN or infinite values name the row and column."""
    p = _write(tmp_path, HEADER + "a,0,0,0,0,1,0,0,0,0,0,1\nb,0,nan,0,0,1,0,0,0,0,0,1\n")
    with pytest.raises(DataError, match="row 3, column j2: value nan is not finite"):
        read_pose_set(p, linkage.joint_names)
    p = _write(tmp_path, HEADER + "a,0,0,0,0,1,0,inf,0,0,0,1\n")
    with pytest.raises(DataError, match="row 2, column z"):
        read_pose_set(p, linkage.joint_names)
    p = _write(tmp_path, HEADER + "a,0,0,0,0,1,0,zero,0,0,0,1\n")
    with pytest.raises(DataError, match="row 2, column z: 'zero' is not a number"):
        read_pose_set(p, linkage.joint_names)


def test_quaternion_norm(tmp_path, linkage):
    """Quaternions far from unit norm are rejected; slightly off ones renormalised with a warning."""
    p = _write(tmp_path, HEADER + "a,0,0,0,0,1,0,0,0,0,0,1.5\n")
    with pytest.raises(DataError, match="row 2: quaternion norm 1.500000 is far from 1"):
        read_pose_set(p, linkage.joint_names)
    p = _write(tmp_path, HEADER + "a,0,0,0,0,1,0,0,0,0,0,1.0001\n")
    with pytest.warns(UserWarning, match="renormalised"):
        ps = read_pose_set(p, linkage.joint_names)
    assert_close(np.linalg.norm(ps.quaternion, axis=1), [1.0], atol=1e-15)


def test_empty_and_header_only(tmp_path, linkage):
    """Empty files and header-only files are clear errors."""
    with pytest.raises(DataError, match="empty file"):
        read_pose_set(_write(tmp_path, ""), linkage.joint_names)
    with pytest.raises(DataError, match="header only"):
        read_pose_set(_write(tmp_path, HEADER), linkage.joint_names)
    with pytest.raises(DataError, match="missing columns y"):
        read_pose_set(_write(tmp_path, "pose,j1,j2,j4,j5,x,z\na,0,0,0,0,1,1\n"), linkage.joint_names)


def test_duplicated_and_too_few(pose_file, linkage):
    """Duplicated poses and fewer residuals than free parameters are refused."""
    model = CalibrationModel(linkage, paper_preset(linkage))
    ps = read_pose_set(pose_file, linkage.joint_names)
    dup = ps.subset([0, 1, 2, 3, 4, 0])
    dup = type(ps)(ps.joint_names, ("a", "b", "c", "d", "e", "f"), dup.q, dup.position, dup.quaternion)
    with pytest.raises(DataError, match="duplicated poses .*a=f"):
        calibrate(model, dup)
    with pytest.raises(DataError, match="3 poses give 18 residuals, fewer than the 20 free parameters"):
        calibrate(model, ps.subset([0, 1, 2]))


def test_verify_for_another_robot(tmp_path, pose_file, ur5):
    """A verify file for another robot is named with both joint lists."""
    model = CalibrationModel(ur5, __import__("pincal").offsets_preset(ur5))
    q = sample_configurations(model, 10, np.random.default_rng(1))
    other = tmp_path / "ur5.csv"
    write_pose_set(other, simulate_pose_set(model, model.parameters.nominal, q))
    code = main(["calibrate", str(pose_file), "--verify", str(other), "-q"])
    assert code == 1


def test_cli_calibrate_json(tmp_path, linkage, capsys):
    """Pincal calibrate writes the result JSON with DESIGN's fields and prints the tables."""
    model = CalibrationModel(linkage, paper_preset(linkage))
    rng = np.random.default_rng(4)
    from pincal.paper_data import PAPER_UPDATED

    truth = model.parameters.values(PAPER_UPDATED)
    for name, n in (("id.csv", 60), ("ver.csv", 49)):
        write_pose_set(
            tmp_path / name, simulate_pose_set(model, truth, sample_configurations(model, n, rng), rng, 3e-4, 3e-3)
        )
    out = tmp_path / "r.json"
    assert main(["calibrate", str(tmp_path / "id.csv"), "--verify", str(tmp_path / "ver.csv"), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "Table 3" in text and "Table 4" in text and "Table 5" in text and "AT-BOUND" in text
    d = json.loads(out.read_text())
    assert d["robot"] == "linkage" and d["preset"] == "paper"
    assert len([p for p in d["parameters"].values() if p["free"]]) == 20
    a2 = d["parameters"]["a2"]
    assert set(a2) >= {"nominal", "value", "std", "unit", "free", "identifiable", "at_bound"}
    assert a2["unit"] == "m" and a2["nominal"] == pytest.approx(0.6079)
    assert d["rms"]["identification"]["poses"] == 60 and d["rms"]["verification"]["poses"] == 49
    assert d["rms"]["identification"]["after"]["translation_m"] < d["rms"]["identification"]["before"]["translation_m"]
    assert d["identifiability"]["n_free"] == 20 and d["identifiability"]["rank"] == 18
    assert d["solver"]["converged"] is True


def test_cli_errors(tmp_path, pose_file, capsys):
    """Usage errors exit 2, data errors exit 1, each as one line without a traceback."""
    assert main(["calibrate", str(pose_file), "--preset", "nope"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown preset 'nope'" in err and "Traceback" not in err
    assert main(["calibrate", str(tmp_path / "missing.csv")]) == 1
    assert "pose set not found" in capsys.readouterr().err
    assert main(["calibrate"]) == 2
    assert main(["calibrate", str(pose_file), "--json", str(pose_file)]) == 2
    assert "refusing to overwrite the input" in capsys.readouterr().err


def test_atomic_write_leaves_nothing(tmp_path):
    """A failed write leaves neither a truncated file nor a temporary one."""
    target = tmp_path / "out.json"
    target.write_text("old")

    class Boom(Exception):
        pass

    from pincal.io_utils import atomic_write

    with pytest.raises(Boom):
        with atomic_write(target) as fh:
            fh.write("half")
            raise Boom
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]
    write_text(target, "new")
    assert target.read_text() == "new"
    assert target.stat().st_mode & 0o644 == 0o644  # readable like any file, not mkstemp's 0600
    with pytest.raises(UsageError):
        write_text(target, "x", inputs=(target,))
