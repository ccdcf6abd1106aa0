"""Robot descriptions (pincal.model.description): xacro, stored URDFs, the environment, meshes.

xacro runs only on files named, results store their URDF, no environment values, meshes only from
known folders.

The malicious xacro here creates a marker file when expanded (``$(eval ...)`` reaches Python's builtins):
the first test shows that it does, so that the others, which check that the marker never appears, can fail.
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import numpy as np
import pytest

from pincal.calibration.result_file import load_result
from pincal.cli import main
from pincal.exceptions import DataError, RobotFileError
from pincal.model.description import MeshSearch, expand_xacro, text_sha256
from pincal.model.robot import linkage_urdf_path, load_robot

XMLNS = '<robot xmlns:xacro="http://www.ros.org/wiki/xacro" name="linkage"'


def _xacro(folder: Path, name: str, extra: str = "", link: str = "base_link") -> Path:
    """The linkage as a xacro file in ``folder`` (its meshes beside it), with ``extra`` before its first link."""
    text = linkage_urdf_path().read_text().replace('<robot name="linkage"', XMLNS, 1)
    text = text.replace('<link name="base_link">', f'{extra}\n  <link name="{link}">', 1)
    path = folder / name
    path.write_text(text)
    if not (folder / "meshes").exists():
        shutil.copytree(linkage_urdf_path().parent / "meshes", folder / "meshes")
    return path


def _evil(folder: Path, marker: Path) -> Path:
    code = f"<xacro:property name=\"code\" value=\"'base_link' + str(open('{marker}', 'w').close())[:0]\"/>"
    return _xacro(folder, "evil.urdf.xacro", code, link="$(eval ${code})")


@pytest.fixture(scope="module")
def xacro_result(tmp_path_factory):
    """A calibration of the linkage given as a xacro file: folder, xacro file, result JSON, configurations."""
    folder = tmp_path_factory.mktemp("xacro")
    robot = _xacro(folder, "arm.urdf.xacro")
    sim = folder / "sim"
    assert (
        main(
            ["simulate", "--robot", str(robot), "--kind", "pose", "--poses", "12", "--verify", "6"]
            + ["--out", str(sim), "-q"]
        )
        == 0
    )
    result = folder / "r.json"
    args = ["calibrate", str(sim / "identification.csv"), "--robot", str(robot), "--preset", "offsets"]
    assert main([*args, "--json", str(result), "-q"]) == 0
    return folder, robot, result, sim / "verification_poses.csv"


def test_the_malicious_xacro_runs_code_when_named(tmp_path):
    """The fixture is dangerous: expanding it (a file the user names) creates its marker."""
    marker = tmp_path / "MARKER"
    expand_xacro(_evil(tmp_path, marker))
    assert marker.exists()


def _pointing_at(result: Path, xacro: Path, out: Path, stored: bool) -> Path:
    data = json.loads(result.read_text())
    data["robot_source"] = data["robot"] = str(xacro)
    if not stored:
        data.pop("robot_description")
    out.write_text(json.dumps(data))
    return out


@pytest.mark.parametrize("stored", [True, False], ids=["stored URDF", "old result without it"])
def test_results_naming_a_malicious_xacro_run_nothing(xacro_result, tmp_path, capsys, stored):
    """load_result, view --html and compensate on a result naming a malicious xacro never run it."""
    _, _, result, joints = xacro_result
    marker = tmp_path / "MARKER"
    evil = _pointing_at(result, _evil(tmp_path, marker), tmp_path / "evil.json", stored)
    if stored:
        loaded = load_result(evil)
        assert loaded.model.robot.nq == 4
    else:
        with pytest.raises(DataError, match="does not run a result's xacro .*--robot"):
            load_result(evil)
    status = 0 if stored else 1
    assert main(["view", str(evil), "--html", str(tmp_path / "v.html"), "-q"]) == status
    assert main(["compensate", str(evil), "--joints", str(joints), "-o", str(tmp_path / "c.csv"), "-q"]) == status
    err = capsys.readouterr().err
    if not stored:
        assert err.count("xacro executes code") == 2, err
    assert not marker.exists()


def test_a_result_stores_its_expanded_urdf_and_opens_without_the_xacro(xacro_result, tmp_path):
    """The JSON holds the expansion and its sha256; with the xacro file gone the result is the same model."""
    folder, robot, result, _ = xacro_result
    data = json.loads(result.read_text())
    desc = data["robot_description"]
    assert desc["xacro"] is True and desc["source"] == str(robot)
    assert desc["sha256"] == text_sha256(desc["urdf"]) and "xacro:" not in desc["urdf"]
    moved = tmp_path / "copy.json"
    data["robot_source"] = data["robot"] = str(tmp_path / "gone.urdf.xacro")
    moved.write_text(json.dumps(data))
    a, b = load_result(result), load_result(moved)
    q = np.array([[0.1, -0.2, 0.3, 0.4], [0.0, 0.1, -0.1, 0.2]])
    for x, y in zip(a.model.predict(a.values, q), b.model.predict(b.values, q), strict=True):
        np.testing.assert_array_equal(x, y)


def test_a_stored_urdf_edited_or_another_robot_is_refused(xacro_result, tmp_path):
    """A stored URDF that does not match its sha256, or --robot of another URDF: errors naming the cause."""
    _, robot, result, _ = xacro_result
    data = json.loads(result.read_text())
    data["robot_description"]["urdf"] = data["robot_description"]["urdf"].replace("0.6079", "0.6080")
    edited = tmp_path / "edited.json"
    edited.write_text(json.dumps(data))
    with pytest.raises(DataError, match="does not match its sha256"):
        load_result(edited)
    with pytest.raises(DataError, match="is not the robot description the result was calibrated with"):
        load_result(result, robot=linkage_urdf_path())
    assert load_result(result, robot=robot).model.robot.urdf_sha256 == data["robot_description"]["sha256"]


def test_old_results_load_as_before_and_a_named_xacro_is_the_opt_in(xacro_result, tmp_path, demo):
    """Without robot_description: a plain URDF (or a name) is read as before; a xacro only with --robot."""
    _, robot, result, _ = xacro_result
    data = json.loads((demo / "result.json").read_text())
    data.pop("robot_description")
    old = tmp_path / "old.json"
    old.write_text(json.dumps(data))
    assert load_result(old).model.robot.name == "linkage"
    data["robot_source"] = str(linkage_urdf_path())
    old.write_text(json.dumps(data))
    assert load_result(old).model.robot.urdf_path == linkage_urdf_path().resolve()
    xacro_old = _pointing_at(result, robot, tmp_path / "xacro_old.json", stored=False)
    with pytest.raises(DataError, match="stores no expanded URDF"):
        load_result(xacro_old)
    assert load_result(xacro_old, robot=robot).model.robot.nq == 4
    assert main(["view", str(xacro_old), "--robot", str(robot), "--html", str(tmp_path / "v.html"), "-q"]) == 0


# -- the environment ---------------------------------------------------------------------------


def test_env_is_refused_naming_the_variable(tmp_path, monkeypatch, capsys, xacro_result):
    """``$(env VAR)``: a RobotFileError naming VAR and the file, even when VAR is set; nothing written."""
    monkeypatch.setenv("PINCAL_SECRET", "s3cret")
    path = _xacro(tmp_path, "env.urdf.xacro", '<xacro:property name="who" value="$(env PINCAL_SECRET)"/>', "b${who}")
    with pytest.raises(RobotFileError, match=r"env.urdf.xacro: \$\(env PINCAL_SECRET\) reads the environment"):
        load_robot(path)
    sim = xacro_result[0] / "sim" / "identification.csv"
    out = tmp_path / "r.json"
    assert main(["calibrate", str(sim), "--robot", str(path), "--json", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "$(env PINCAL_SECRET)" in err[0] and "s3cret" not in err[0]
    assert not out.exists()


def test_optenv_gives_its_default_and_says_so_never_the_value(tmp_path, monkeypatch, caplog, xacro_result):
    """``$(optenv VAR D)`` expands to D with VAR set (one warning naming VAR); the value is in no output."""
    monkeypatch.setenv("PINCAL_SECRET", "s3cret")
    extra = '<xacro:property name="who" value="$(optenv PINCAL_SECRET fallback)"/>'
    path = _xacro(tmp_path, "optenv.urdf.xacro", extra, "base_link")
    tag = '<link name="tag_${who}"/><joint name="tag" type="fixed"><parent link="base_link"/><child link="tag_${who}"/>'
    path.write_text(path.read_text().replace("</robot>", tag + "</joint></robot>"))
    with caplog.at_level(logging.WARNING, logger="pincal"):
        robot = load_robot(path)
    lines = [r.getMessage() for r in caplog.records if "optenv" in r.getMessage()]
    assert len(lines) == 1 and "PINCAL_SECRET (set here, ignored)" in lines[0]
    assert "tag_fallback" in robot.frame_names and "s3cret" not in robot.urdf
    sim = xacro_result[0] / "sim" / "identification.csv"
    frame = json.loads(xacro_result[2].read_text())["frame"]
    out = tmp_path / "r.json"
    args = ["calibrate", str(sim), "--robot", str(path), "--frame", frame, "--preset", "offsets"]
    assert main([*args, "--json", str(out), "-q"]) == 0
    assert "s3cret" not in out.read_text() and "fallback" in out.read_text()


# -- meshes ------------------------------------------------------------------------------------


@pytest.fixture()
def tree(tmp_path):
    """robot/urdf/r.urdf with meshes inside, beside, above, outside; a package with and without package.xml."""
    stl = (linkage_urdf_path().parent / "meshes" / "base.stl").read_bytes()
    for rel in (
        "ws/robot/urdf/in.stl",
        "ws/robot/meshes/up.stl",
        "ws/outside.stl",
        "ws/pkg_ok/m.stl",
        "ws/pkg_bare/m.stl",
        "elsewhere/secret.stl",
        "named/pkg_x/m.stl",
    ):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_bytes(stl)
    (tmp_path / "ws/pkg_ok/package.xml").write_text("<package/>")
    (tmp_path / "ws/robot/urdf/link.stl").symlink_to(tmp_path / "elsewhere/secret.stl")
    return tmp_path


def test_meshes_are_read_only_from_known_folders(tree):
    """Inside the description's folder, its package, packages with a package.xml and named folders; nothing else."""
    base = tree / "ws/robot/urdf"
    search = MeshSearch(base)
    ok = {"in.stl": base / "in.stl", "package://pkg_ok/m.stl": tree / "ws/pkg_ok/m.stl"}
    for ref, path in ok.items():
        assert search.resolve(ref) == (path, ""), ref
    refused = [
        "../meshes/up.stl",
        "../../outside.stl",
        f"file://{tree}/elsewhere/secret.stl",
        str(tree / "elsewhere/secret.stl"),
        "link.stl",
        "package://pkg_bare/m.stl",
        "package://../outside.stl",
        "package://elsewhere/secret.stl",
    ]
    for ref in refused:
        found, why = search.resolve(ref)
        assert found is None and why, ref
    assert "outside the robot description's folder" in search.resolve("../../outside.stl")[1]
    # the ROS package holding the description opens ../meshes; a named folder opens its packages and files
    (tree / "ws/robot/package.xml").write_text("<package/>")
    assert search.resolve("../meshes/up.stl")[0] == tree / "ws/robot/meshes/up.stl"
    named = MeshSearch(None, (tree / "named",))
    assert named.resolve("package://pkg_x/m.stl")[0] == tree / "named/pkg_x/m.stl"
    why = named.resolve("in.stl")[1]
    assert named.resolve("in.stl") == (None, why) and "--package-path" in why
    assert MeshSearch(base, (tree / "elsewhere",)).resolve(f"file://{tree}/elsewhere/secret.stl")[0] is not None


def test_a_mesh_pointing_elsewhere_is_not_embedded_in_the_page(tree, tmp_path, caplog):
    """A visual pointing outside the robot's folders (file://, ../) is left out of the page, with a warning."""
    from pincal.model.calibration_model import CalibrationModel
    from pincal.model.presets import paper_preset
    from pincal.outputs.viewer import ViewerScene
    from pincal.outputs.viewer_page import page_data

    folder = tmp_path / "robot"
    shutil.copytree(linkage_urdf_path().parent / "meshes", folder / "meshes")
    secret = tree / "elsewhere" / "secret.stl"  # one triangle, a valid binary STL
    triangle = np.array([0, 0, 1, 0.123, 0.456, 0.789, 0.5, 0.6, 0.7, 0.9, 0.8, 0.7], dtype="<f4")
    secret.write_bytes(b"\0" * 80 + (1).to_bytes(4, "little") + triangle.tobytes() + b"\0\0")

    def meshes(ref: str, named: tuple[Path, ...] = ()) -> int:
        urdf = folder / "r.urdf"
        urdf.write_text(linkage_urdf_path().read_text().replace("meshes/yoke.stl", ref))
        robot = load_robot(urdf, "ee", mesh_folders=named)
        model = CalibrationModel(robot, paper_preset(robot))
        nominal = model.parameters.nominal
        return len(page_data(ViewerScene.from_model(model, nominal, nominal))["meshes"])

    plain = meshes("meshes/yoke.stl")
    with caplog.at_level(logging.WARNING, logger="pincal"):
        assert meshes(f"file://{secret}") == plain - 1
        assert meshes("../elsewhere/secret.stl") == plain - 1
    assert any("left out of the view" in r.getMessage() and "secret.stl" in r.getMessage() for r in caplog.records)
    assert meshes(f"file://{secret}", (tree / "elsewhere",)) == plain  # a folder the user names
