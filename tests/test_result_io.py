"""The result JSON: strict, self-describing, and enough to rebuild the exact model from any folder."""

from __future__ import annotations

import datetime
import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pytest

from pincal.calibration.pipeline import run_calibration
from pincal.calibration.result_file import file_inputs, load_result, pincal_version, result_json, write_result
from pincal.cli import main
from pincal.exceptions import DataError
from pincal.kinds.pose_set import PoseSet, simulate_pose_set, write_pose_set
from pincal.measurement.mocap import read_mocap_csv, to_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.paper_data import PAPER_UPDATED
from pincal.model.presets import make_preset
from pincal.simulation.synthetic import perturb_parameters, sample_configurations

TIAGO = Path(__file__).resolve().parents[2] / "shared" / "data" / "tiago"
needs_tiago = pytest.mark.skipif(not (TIAGO / "tiago_48_schunk.urdf").is_file(), reason=f"TIAGo data not in {TIAGO}")


def _poses(robot, n, seed, position_only=False):
    preset = "paper" if robot.name == "linkage" else "placements"
    model = CalibrationModel(robot, make_preset(preset, robot, position_only))
    rng = np.random.default_rng(seed)
    ps = model.parameters
    truth = ps.values(PAPER_UPDATED) if preset == "paper" else perturb_parameters(ps, rng, 1e-3, 2e-3)
    return simulate_pose_set(model, truth, sample_configurations(model, n, rng), rng, 1e-4, 1e-3, position_only)


def _strict_load(text: str) -> dict:
    def refuse(name):
        raise AssertionError(f"non-strict JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


def _tiago_without_torso() -> PoseSet:
    """FIGAROH's TIAGo points with the torso column dropped (the model then holds the torso at 0)."""
    full = to_pose_set(read_mocap_csv(TIAGO / "qualisys_2021-11-30_static_postures.csv"))
    keep = [i for i, j in enumerate(full.joint_names) if j != "torso_lift_joint"]
    return PoseSet(tuple(full.joint_names[i] for i in keep), full.labels, full.q[:, keep], full.position)


@pytest.mark.parametrize(
    "case", ["linkage", "ur5-auto", "panda-points", pytest.param("tiago-no-torso", marks=needs_tiago)]
)
def test_round_trip_rebuilds_the_same_predictions(case, request, tmp_path):
    """Write, read, rebuild: the same predictions to 1e-12 on every pose, from the JSON alone."""
    if case == "tiago-no-torso":
        tiago = TIAGO / "tiago_48_schunk.urdf"
        run = run_calibration(_tiago_without_torso(), robot=tiago, frame="arm_7_link", preset="offsets")
    else:
        name = case.split("-")[0]
        robot = request.getfixturevalue(name)
        run = run_calibration(_poses(robot, 30, 1, case.endswith("points")), robot=robot)
    path = write_result(run, tmp_path / "result.json")
    loaded = load_result(path)
    assert loaded.model.parameters.names == run.model.parameters.names
    assert np.array_equal(loaded.values, run.result.values)
    R0, p0 = run.result.model.predict(run.result.values, run.poses.q)
    R1, p1 = loaded.model.predict(loaded.values, run.poses.q)
    assert np.abs(p1 - p0).max() < 1e-12 and np.abs(R1 - R0).max() < 1e-12
    # the nominal model too (the registered base and tool are in preset_spec, not re-registered)
    _, q0 = run.result.model.predict(run.result.nominal, run.poses.q)
    _, q1 = loaded.model.predict(loaded.nominal, run.poses.q)
    assert np.abs(q1 - q0).max() < 1e-12
    assert loaded.model.robot.locked == run.model.robot.locked


def test_provenance_fields(ur5, tmp_path):
    """Version, UTC date, inputs with their sha256, robot source, frame, locks, kind, preset as data."""
    poses, verify = _poses(ur5, 24, 2), _poses(ur5, 12, 3)
    write_pose_set(tmp_path / "p.csv", poses)
    run = run_calibration(poses, verify, robot=ur5, preset="offsets")
    inputs = file_inputs({"poses": tmp_path / "p.csv", "verify": None})
    d = _strict_load(result_json(run.result, calibration=run, inputs=inputs))
    assert d["pincal_version"] == pincal_version()
    created = datetime.datetime.fromisoformat(d["created"])
    assert created.utcoffset() == datetime.timedelta(0)
    assert d["inputs"] == [
        {
            "role": "poses",
            "path": str((tmp_path / "p.csv").resolve()),
            "sha256": hashlib.sha256((tmp_path / "p.csv").read_bytes()).hexdigest(),
        }
    ]
    assert d["robot_source"] == "ur5" and d["frame"] == "tool0" and d["position_only"] is False
    assert d["locked_joints"] == {} and d["setup"]["preset"] == "offsets" and d["setup"]["base"] == "auto"
    assert [p["name"] for p in d["preset_spec"]["parameters"]] == list(run.model.parameters.names)
    assert d["preset_spec"]["parameters"][0]["nominal"] == pytest.approx(run.model.parameters.nominal[0], abs=0)


def test_per_pose_residuals_are_the_measurement_errors(ur5, tmp_path):
    """per_pose holds p_meas - p_pred and log3(R_pred^T R_meas) per axis, computed here independently."""
    import pinocchio as pin

    poses, verify = _poses(ur5, 20, 4), _poses(ur5, 10, 5)
    run = run_calibration(poses, verify, robot=ur5, preset="offsets")
    d = _strict_load(result_json(run.result, calibration=run))
    for name, ps in (("identification", poses), ("verification", verify)):
        block = d["per_pose"][name]
        assert block["labels"] == list(ps.labels)
        R, p = run.result.model.predict(run.result.values, ps.q)
        assert np.abs(np.array(block["after"]["position_m"]) - (ps.position - p)).max() < 1e-12
        rot = np.array([pin.log3(R[k].T @ ps.rotation[k]) for k in range(len(ps))])
        assert np.abs(np.array(block["after"]["rotation_rad"]) - rot).max() < 1e-12
    stats = d["statistics"]["verification"]["after"]
    t = np.linalg.norm(np.array(d["per_pose"]["verification"]["after"]["position_m"]), axis=1)
    assert stats["max_translation_m"] == pytest.approx(t.max(), rel=1e-12)
    assert stats["p95_translation_m"] == pytest.approx(np.percentile(t, 95), rel=1e-12)


def _calibrate_here(args: list[str]) -> None:
    assert main(["calibrate", *args, "-q"]) == 0


@pytest.mark.parametrize("robot", ["linkage", "ur5", pytest.param("tiago", marks=needs_tiago)])
def test_view_from_another_folder(robot, request, tmp_path, monkeypatch):
    """A result written with relative paths (robot included) opens in ``pincal view`` from any folder."""
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    if robot == "tiago":
        poses = _tiago_without_torso()
        tiago = os.path.relpath(TIAGO / "tiago_48_schunk.urdf", work)
        robot_arg = ["--robot", tiago, "--frame", "arm_7_link", "--preset", "offsets"]
    else:
        r = request.getfixturevalue(robot)
        poses = _poses(r, 20, 6)
        robot_arg = ["--robot", robot] if robot != "ur5" else ["--robot", os.path.relpath(r.urdf_path, work)]
    write_pose_set(work / "poses.csv", poses)
    _calibrate_here(["poses.csv", *robot_arg, "--json", "result.json"])
    d = json.loads((work / "result.json").read_text())
    assert d["robot_source"] == "linkage" or Path(d["robot_source"]).is_absolute()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert main(["view", "../work/result.json", "--poses", "../work/poses.csv", "--html", "v.html", "-q"]) == 0
    assert (elsewhere / "v.html").stat().st_size > 10_000


def test_bad_documents_are_named(tmp_path, linkage):
    """A result whose preset_spec or locks are malformed is refused with the file and the field named."""
    run = run_calibration(_poses(linkage, 14, 7), robot=linkage)
    d = json.loads(result_json(run.result, calibration=run))
    bad = dict(d, preset_spec={"parameters": [{"name": "a2"}]})
    (tmp_path / "a.json").write_text(json.dumps(bad))
    with pytest.raises(DataError, match=r"a\.json.*preset_spec: parameter a2: missing or malformed field"):
        load_result(tmp_path / "a.json")
    (tmp_path / "b.json").write_text(json.dumps(dict(d, locked_joints={"j1": 0.5})))
    with pytest.raises(DataError, match=r"locked joint j1 at 0\.5"):
        load_result(tmp_path / "b.json")
    (tmp_path / "c.json").write_text(json.dumps(dict(d, locked_joints={"nope": 0.0})))
    with pytest.raises(DataError, match="locked joint nope is not a joint of robot linkage"):
        load_result(tmp_path / "c.json")


def test_a_loaded_result_is_the_calibration_result_it_was(ur5, tmp_path):
    """load_result gives a CalibrationResult equal to the one written: values, stds, errors, solver, notes."""
    import pincal
    from pincal.calibration.results import CalibrationResult

    rng = np.random.default_rng(5)
    model = pincal.CalibrationModel(ur5, pincal.placements_preset(ur5))
    truth = perturb_parameters(model.parameters, rng, 1e-3, 2e-3)
    sets = [simulate_pose_set(model, truth, sample_configurations(model, n, rng), rng, 1e-4, 1e-3) for n in (40, 20)]
    run = pincal.run_calibration(sets[0], sets[1], robot=ur5, preset="placements")
    path = write_result(run, tmp_path / "r.json")
    loaded = load_result(path)
    res = run.result
    assert isinstance(loaded, CalibrationResult)
    np.testing.assert_array_equal(loaded.values, res.values)
    np.testing.assert_array_equal(loaded.nominal, res.nominal)
    assert loaded.std == res.std and loaded.at_bound == res.at_bound and loaded.warnings == res.warnings
    for a, b in ((loaded.identification, res.identification), (loaded.verification, res.verification)):
        for x, y in zip(a, b, strict=True):
            assert x.rms_translation == y.rms_translation and x.rms_rotation == y.rms_rotation
            np.testing.assert_array_equal(x.position_error, y.position_error)
    assert loaded.identifiability.identifiable == res.identifiability.identifiable
    assert loaded.solver.iterations == res.solver.iterations and loaded.solver.cost == res.solver.cost
    np.testing.assert_allclose(loaded.uncertainty.covariance, res.uncertainty.covariance, rtol=1e-15)
    assert loaded.summary() == res.summary() and loaded.concerns() == res.concerns()
    again = json.loads(result_json(loaded))
    assert again["parameters"] == json.loads(path.read_text())["parameters"]


def test_residuals_side_file_round_trip_equals_inline(ur5, tmp_path, monkeypatch):
    """Above the inline limit the residuals go into NAME.residuals.npz; loading it equals the inline file to the bit."""
    from pincal.calibration import result_file

    poses, verify = _poses(ur5, 30, 8), _poses(ur5, 12, 9)
    run = run_calibration(poses, verify, robot=ur5, preset="offsets")
    inline = write_result(run, tmp_path / "inline.json")
    assert not result_file.residuals_path(inline).exists()
    monkeypatch.setattr(result_file, "INLINE_POSES", 40)  # 42 entries: one too many
    side = write_result(run, tmp_path / "side.json")
    npz = tmp_path / "side.residuals.npz"
    assert result_file.residuals_path(side) == npz and npz.is_file()
    d = _strict_load(side.read_text())
    sha = hashlib.sha256(npz.read_bytes()).hexdigest()
    assert d["per_pose"]["identification"] == {"file": npz.name, "sha256": sha, "poses": 30, "what": "poses"}
    assert d["per_pose"]["verification"]["poses"] == 12
    with np.load(npz, allow_pickle=False) as arrays:
        assert arrays["identification.labels"].tolist() == list(poses.labels)
        inline_doc = _strict_load(inline.read_text())
        for name in ("identification", "verification"):
            for when in ("before", "after"):
                for axis in ("position_m", "rotation_rad"):
                    got = arrays[f"{name}.{when}.{axis}"]
                    assert np.array_equal(got, np.array(inline_doc["per_pose"][name][when][axis]))
    a, b = load_result(inline), load_result(side)
    for (na, (ba, aa)), (nb, (bb, ab)) in zip(a.error_sets(), b.error_sets(), strict=True):
        assert na == nb
        for x, y in ((ba, bb), (aa, ab)):
            assert np.array_equal(x.position_error, y.position_error)
            assert np.array_equal(x.rotation_error, y.rotation_error)
            assert x.to_dict() == y.to_dict()
    assert np.array_equal(a.values, b.values)


def test_residuals_side_file_missing_or_foreign_is_named(ur5, tmp_path, monkeypatch):
    """A result whose side file is gone, or is another run's (sha256), is refused naming the side file."""
    from pincal.calibration import result_file

    monkeypatch.setattr(result_file, "INLINE_POSES", 10)
    run = run_calibration(_poses(ur5, 20, 10), robot=ur5, preset="offsets")
    other = run_calibration(_poses(ur5, 20, 11), robot=ur5, preset="offsets")
    write_result(run, tmp_path / "r.json")
    write_result(other, tmp_path / "o.json")
    (tmp_path / "o.residuals.npz").replace(tmp_path / "r.residuals.npz")
    with pytest.raises(DataError, match=r"r\.residuals\.npz is not the side file this result was written with"):
        load_result(tmp_path / "r.json")
    (tmp_path / "r.residuals.npz").unlink()
    with pytest.raises(DataError, match=r"residuals are in r\.residuals\.npz, which is not beside the result"):
        load_result(tmp_path / "r.json")


def test_cli_writes_the_side_file_with_the_json_and_stdout_stays_inline(ur5, tmp_path, monkeypatch, capsys):
    """The CLI's --json r.json writes r.residuals.npz in the same transaction; --json - keeps them inline."""
    from pincal.calibration import result_file

    monkeypatch.setattr(result_file, "INLINE_POSES", 10)
    write_pose_set(tmp_path / "p.csv", _poses(ur5, 20, 12))
    args = [str(tmp_path / "p.csv"), "--robot", "ur5", "--preset", "offsets"]
    _calibrate_here([*args, "--json", str(tmp_path / "r.json")])
    d = json.loads((tmp_path / "r.json").read_text())
    assert d["per_pose"]["identification"]["file"] == "r.residuals.npz"
    assert (tmp_path / "r.residuals.npz").is_file()
    assert not list(tmp_path.glob(".*pincal*"))  # no scratch or lock file left
    assert load_result(tmp_path / "r.json").identification[1].poses == 20
    capsys.readouterr()
    _calibrate_here([*args, "--json", "-"])
    out = capsys.readouterr().out
    d = json.loads(out[out.index("{\n") :])
    assert len(d["per_pose"]["identification"]["after"]["position_m"]) == 20
