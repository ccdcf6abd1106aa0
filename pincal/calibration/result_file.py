"""The result JSON: writing it (DESIGN's contract, with provenance) and rebuilding the model from it.

A result JSON is self-describing: besides the parameters and errors of
:meth:`CalibrationResult.to_dict` it records the pincal version, the date, every input file
(role, resolved path, sha256), the robot source (resolved path or example-robot-data name), the
measured frame, the locked joints, position-only or not, the parameter set as data
(``preset_spec``: :meth:`ParameterSet.to_dict`, with the registered nominal values), the
pipeline's :class:`pincal.calibration.pipeline.Setup`, the per-pose residuals per axis and, for
``--preset auto``, the comparison of the candidate models. :func:`load_result` rebuilds the
exact calibration model from the file alone, from any working directory.

Large sets keep their per-pose residuals out of the JSON: above :data:`INLINE_POSES` entries
(identification and verification together) :func:`result_files` writes them into a binary side
file beside the JSON (``r.json`` -> ``r.residuals.npz``, numpy's ``.npz``: arrays named
``<set>.labels`` and ``<set>.<before|after>.<position_m|rotation_rad|translation_m>``), and each
``per_pose`` entry of the JSON names that file and its sha256 instead of holding the numbers
(``docs/formats.md``). A million poses: 340 MB of JSON text against 125 MB of binary, written in
a fraction of the time. Small sets stay inline, so every existing reader of the JSON keeps working.
"""

from __future__ import annotations

import datetime
import hashlib
import io
import json
import math
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pincal.calibration.results import CalibrationResult, result_from_dict
from pincal.exceptions import DataError, FrameNotFound, PincalError, UsageError
from pincal.io.text import json_text, read_text
from pincal.io.transaction import Outputs, regular_output
from pincal.model.calibration_model import DEFAULT_LENGTH, CalibrationModel
from pincal.model.description import is_xacro, text_sha256
from pincal.model.parameters import BASE_NAMES, ParameterSet
from pincal.model.presets import make_preset
from pincal.model.robot import KNOWN_ROBOTS, Robot, load_robot

if TYPE_CHECKING:  # (the pipeline's import is not needed to read a result: compensate, view)
    from pincal.calibration.pipeline import Calibration

#: Most per-pose entries (every set together) written inline in the result JSON; more go into
#: the side file :func:`residuals_path` (a JSON of 20,000 poses is ~7 MB, of 1M poses 340 MB).
INLINE_POSES = 20_000

#: The side file's name: the JSON's name without ``.json``, then this.
RESIDUALS_SUFFIX = ".residuals.npz"

#: The axes of a per-pose entry, in the side file's array names.
_PER_POSE_ARRAYS = ("position_m", "rotation_rad", "translation_m")


def residuals_path(path: str | Path) -> Path:
    """The side file of the result JSON ``path``: ``r.json`` -> ``r.residuals.npz`` (same folder)."""
    path = Path(path)
    stem = path.name[: -len(".json")] if path.name.lower().endswith(".json") and len(path.name) > 5 else path.name
    return path.with_name(stem + RESIDUALS_SUFFIX)


def pincal_version() -> str:
    """The installed pincal version (``0+unknown`` when run from an uninstalled tree)."""
    import pincal  # one lookup, pincal.__version__'s (cached there)

    return pincal.__version__


def sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def file_inputs(files: Mapping[str, str | Path | None]) -> list[dict]:
    """``[{role, path, sha256}]`` of the files read (role -> path; None entries are skipped).

    Paths are resolved, so that a result names its inputs from any folder.
    """
    out = []
    for role, path in files.items():
        if path is None or str(path) == "-" or not Path(path).is_file():
            continue
        out.append({"role": role, "path": str(Path(path).resolve()), "sha256": sha256(path)})
    return out


def _document(path: Path) -> dict:
    if not path.is_file():
        raise DataError("result file not found", str(path))
    try:
        data = json.loads(read_text(path, "result file"), parse_constant=_no_constant)
    except (json.JSONDecodeError, ValueError) as exc:
        raise DataError(f"not valid JSON ({exc})", str(path)) from None
    if not isinstance(data, dict):
        raise DataError("not a pincal result: the JSON is not an object", str(path))
    for key in ("robot", "preset", "parameters"):
        if key not in data:
            raise DataError(f"not a pincal result: no {key!r} field", str(path))
    if not isinstance(data["parameters"], dict):
        raise DataError("not a pincal result: 'parameters' is not an object", str(path))
    return data


def description_dict(robot: Robot, source: str) -> dict | None:
    """The ``robot_description`` field: the URDF a result was calibrated with, so that it opens without xacro.

    ``urdf`` is the XML the models were built from (a xacro file's expansion), ``sha256`` its
    hash (UTF-8), ``source`` the robot as given (name or resolved path), ``source_sha256`` the
    hash of that file's bytes (``None`` for a name or a file gone) and ``xacro`` whether it was
    expanded from a xacro file. None for a robot built without a description (no text to store).
    """
    if not robot.urdf:
        return None
    file = robot.urdf_path if source in KNOWN_ROBOTS else Path(source)
    return {
        "format": "urdf",
        "sha256": robot.urdf_sha256,
        "source": source,
        "source_sha256": sha256(file) if file.is_file() else None,
        "xacro": is_xacro(source),
        "urdf": robot.urdf,
    }


def _stored_description(data: dict, path: Path) -> dict | None:
    """The result's ``robot_description``, checked (None for a result written before it existed)."""
    desc = data.get("robot_description")
    if desc is None:
        return None
    if not isinstance(desc, dict) or not isinstance(desc.get("urdf"), str) or not isinstance(desc.get("sha256"), str):
        raise DataError("'robot_description' must be an object with the 'urdf' text and its 'sha256'", str(path))
    if text_sha256(desc["urdf"]) != desc["sha256"]:
        raise DataError(
            "'robot_description': the stored URDF does not match its sha256 (the file was edited); "
            "give the robot with --robot ROBOT.urdf",
            str(path),
        )
    return desc


def _beside_source(source: str, desc: dict) -> bool:
    """Whether meshes may be read beside a result's recorded robot file: it is there, byte for byte."""
    if source in KNOWN_ROBOTS:
        return True
    file = Path(source)
    return bool(desc.get("source_sha256")) and file.is_file() and sha256(file) == desc["source_sha256"]


def _robot(data: dict, path: Path, spec: str | Path | None = None, mesh_folders: tuple[Path, ...] = ()) -> Robot:
    source = str(data.get("robot_source") or data["robot"])
    desc = _stored_description(data, path)
    frame = data.get("frame")
    try:
        if spec is not None:  # named by the user: read (and, for a xacro file, expanded) here
            robot = load_robot(spec, frame, mesh_folders=mesh_folders)
            if desc is not None and robot.urdf_sha256 != desc["sha256"]:
                raise DataError(
                    f"robot {spec} is not the robot description the result was calibrated with (its URDF has "
                    f"sha256 {robot.urdf_sha256[:12]}..., the result's {desc['sha256'][:12]}...); leave --robot out "
                    "to use the stored one",
                    str(path),
                )
        elif desc is not None:  # the stored URDF: no file read, no xacro run
            robot = load_robot(
                source, frame, urdf=desc["urdf"], mesh_folders=mesh_folders, beside=_beside_source(source, desc)
            )
        elif is_xacro(source):
            raise DataError(
                f"the result names the xacro file {source} and stores no expanded URDF (written by an older "
                "pincal); pincal does not run a result's xacro (xacro executes code): give the robot with "
                "--robot ROBOT.urdf (expanded: xacro FILE > ROBOT.urdf), or --robot FILE if you trust it",
                str(path),
            )
        else:  # a result written before robot_description: its plain URDF, or a name
            robot = load_robot(source, frame, mesh_folders=mesh_folders)
    except FrameNotFound as exc:  # (the robot is fine: the result's 'frame' field is not one of its frames)
        raise DataError(f"'frame': {exc}", str(path)) from None
    locked = data.get("locked_joints") or {}
    if not isinstance(locked, dict):
        raise DataError("'locked_joints' must be an object {joint: value}", str(path))
    moved = {k: v for k, v in locked.items() if not (isinstance(v, (int, float)) and v == 0)}
    if moved:
        name = next(iter(moved))
        raise DataError(f"locked joint {name} at {moved[name]!r}: pincal holds joints at 0 (neutral)", str(path))
    known = set(robot.joint_names) | set(robot.twin_joint_names) | set(robot.locked)
    unknown = [j for j in locked if j not in known]
    if unknown:
        raise DataError(f"locked joint {unknown[0]} is not a joint of robot {robot.name}", str(path))
    # mimic joints follow the joints they mimic: hold the independent ones, the rest follows
    extra = tuple(j for j in locked if j not in robot.locked and j in robot.joint_names)
    robot = robot.with_locked(extra) if extra else robot
    payload = (data.get("setup") or {}).get("payload")
    if payload:
        try:
            robot = robot.with_payload(float(payload[0]), [float(x) for x in payload[1]])
        except (TypeError, ValueError, IndexError, UsageError) as exc:
            raise DataError(f"'setup.payload' must be [mass, [x, y, z]] ({exc})", str(path)) from None
    return robot


def _parameter_set(data: dict, robot: Robot, path: Path) -> ParameterSet:
    params = data["parameters"]
    spec = data.get("preset_spec")
    if isinstance(spec, dict):  # the preset as data: no rebuilding from names, no registration
        try:
            return ParameterSet.from_dict(spec)
        except PincalError as exc:
            raise DataError(f"preset_spec: {exc}", str(path)) from None
    # results written before preset_spec: rebuild the preset from its name and the nominal values
    base = {k: params[k]["nominal"] for k in BASE_NAMES if k in params}
    source = data.get("preset_source", data["preset"])
    ps = make_preset(source, robot, bool(data.get("position_only")), base or None)
    missing = [n for n in ps.names if n not in params]
    if missing:
        raise DataError(
            f"parameters {', '.join(missing[:8])} of preset {data['preset']} are not in the result", str(path)
        )
    return ps.with_nominal({n: params[n]["nominal"] for n in ps.names}, recenter_bounds=True)


def load_result(
    path: str | Path,
    robot: str | Path | None = None,
    mesh_folders: tuple[Path, ...] = (),
    package_path: Sequence[str | Path] | None = None,
) -> CalibrationResult:
    """The calibration result of a result JSON written by ``pincal calibrate --json``: its model rebuilt.

    The same type as :func:`pincal.calibrate` returns (:func:`pincal.calibration.results.result_from_dict`):
    parameters, errors before and after, identifiability, uncertainty, solver, notes.

    The robot is the URDF the result stores (``robot_description``): no file is read for it and no
    xacro is run, whatever the JSON says. A result written before pincal stored it names its robot
    file: a plain URDF is read from there; a xacro file is refused (it is a program) unless the
    caller names the robot (``robot``, ``--robot``).

    Args:
        path: The result JSON.
        robot: The robot description to use instead (a name or a file the user named; a xacro
            file is expanded). With a stored description, it must expand to the same URDF.
        mesh_folders: More folders the robot's meshes may be read from (the viewer's ``--package-path``).
        package_path: The same (the name :func:`pincal.load_urdf` uses): folders searched for the
            robot's ``package://`` meshes.

    Raises:
        DataError: Missing file, not a pincal result, parameters that do not match the preset, a
            stored URDF that does not match its sha256, a xacro source without a stored URDF.
        RobotFileError: The robot named (or, for an old result, recorded) cannot be read.
    """
    path = Path(path)
    data = _document(path)
    _read_residuals(data, path)
    try:
        return _load(data, path, robot, tuple(mesh_folders) + tuple(Path(p) for p in package_path or ()))
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise DataError(f"not a pincal result: a field of the wrong type or shape ({exc!r})", str(path)) from None


def _read_residuals(data: dict, path: Path) -> None:
    """Replace each ``per_pose`` entry that names the side file by the arrays it holds (in place).

    Raises:
        DataError: The side file is missing, is not the one the JSON was written with (sha256),
            or lacks an array (each names the file).
    """
    per_pose = data.get("per_pose")
    if not isinstance(per_pose, dict):
        return
    external = {k: v for k, v in per_pose.items() if isinstance(v, dict) and "file" in v}
    if not external:
        return
    names = {str(v["file"]) for v in external.values()}
    if len(names) != 1 or Path(next(iter(names))).name != next(iter(names)):
        raise DataError(f"per_pose: expected one side file beside the result, got {sorted(names)}", str(path))
    side = path.parent / next(iter(names))
    if not side.is_file():
        raise DataError(f"the per-pose residuals are in {side.name}, which is not beside the result", str(path))
    blob = side.read_bytes()
    digest = hashlib.sha256(blob).hexdigest()
    for name, entry in external.items():
        if entry.get("sha256") not in (None, digest):
            raise DataError(
                f"per_pose.{name}: {side.name} is not the side file this result was written with (sha256 differs)",
                str(path),
            )
    try:
        with np.load(io.BytesIO(blob), allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise DataError(f"not a residuals file ({exc})", str(side)) from None
    for name, entry in external.items():
        rebuilt: dict = {"labels": None}
        if f"{name}.labels" in arrays:
            rebuilt["labels"] = arrays[f"{name}.labels"].tolist()
        for when in ("before", "after"):
            block: dict = {"what": entry.get("what", "poses")}
            for axis in _PER_POSE_ARRAYS:
                block[axis] = arrays.get(f"{name}.{when}.{axis}")
            if block["position_m"] is None and block["translation_m"] is None:
                raise DataError(f"no {name}.{when} residuals in the file", str(side))
            rebuilt[when] = block
        per_pose[name] = rebuilt


def _no_constant(name: str) -> float:
    raise ValueError(f"{name} is not strict JSON")


def _number(value: object, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise DataError(f"{what} must be a finite number, got {value!r}")
    return float(value)


def _load(data: dict, path: Path, robot_spec: str | Path | None, mesh_folders: tuple[Path, ...]) -> CalibrationResult:
    for name, p in data["parameters"].items():
        if not isinstance(p, dict):
            raise DataError(f"parameter {name}: expected an object with 'nominal' and 'value', got {p!r}", str(path))
        for key in ("nominal", "value"):
            try:
                _number(p.get(key), f"parameter {name}: {key!r}")
            except DataError as exc:
                raise DataError(str(exc), str(path)) from None
    robot = _robot(data, path, robot_spec, mesh_folders)
    ps = _parameter_set(data, robot, path)
    params = data["parameters"]
    missing = [n for n in ps.names if not isinstance(params.get(n), dict) or "value" not in params[n]]
    if missing:
        raise DataError(f"parameters {', '.join(missing[:8])} have no identified value in the result", str(path))
    try:
        model = CalibrationModel(robot, ps, float(data.get("length_m_per_rad", DEFAULT_LENGTH)))
        values = np.array([params[n]["value"] for n in ps.names], dtype=float)
    except (TypeError, ValueError, PincalError) as exc:
        raise DataError(f"the result does not describe a model of {robot.name} ({exc})", str(path)) from None
    if not np.all(np.isfinite(values)):
        raise DataError("identified values must be finite numbers", str(path))
    _check_compliances(data, ps, values, path)
    return result_from_dict(data, model)


def _check_compliances(data: dict, ps: ParameterSet, values: np.ndarray, path: Path) -> None:
    """Refuse compliances a result does not define as pincal does now (sign, bounds)."""
    from pincal.model.presets import COMPLIANCE_MODEL

    names = [p.name for p in ps if p.kind.value == "compliance"]
    if not names:
        return
    if data.get("compliance_model") != COMPLIANCE_MODEL:
        raise DataError(
            f"its joint compliances ({', '.join(names[:3])}) were written before a compliance was 1 / stiffness "
            "(the joint sagging by compliance x gravity torque): read now they would mean the other sign; "
            "calibrate again to use them",
            str(path),
        )
    for i, p in enumerate(ps):
        if p.kind.value == "compliance" and not (p.lower <= values[i] <= p.upper):
            raise DataError(
                f"{p.name} = {values[i]:.6g} is outside its bounds [{p.lower:.6g}, {p.upper:.6g}]: not a result "
                "pincal wrote",
                str(path),
            )


def result_json(result: CalibrationResult, **kw: object) -> str:
    """The result JSON text (:func:`result_to_dict`), strict: ``null`` where a number is undefined."""
    return json_text(result_to_dict(result, **kw))  # type: ignore[arg-type]


def _labels(calibration: Calibration) -> dict[str, tuple[str, ...]]:
    labels = {}
    if calibration.poses is not None:  # None for measurement kinds other than poses and points
        labels["identification"] = calibration.poses.labels
    if calibration.verify is not None:
        labels["verification"] = calibration.verify.labels
    return labels


def _provenance(
    calibration: Calibration, inputs: list[dict] | None, created: str | None, per_pose: dict | None
) -> dict:
    setup = calibration.setup
    out = {
        "pincal_version": pincal_version(),
        "created": created or datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "inputs": list(inputs or []),
        "robot_source": setup.robot,
        "frame": setup.frame,
        "locked_joints": dict.fromkeys(setup.locked, 0.0),
        "position_only": setup.position_only,
        "preset_spec": calibration.model.parameters.to_dict(),
        "setup": asdict(setup),
        "per_pose": calibration.result.per_pose(_labels(calibration)) if per_pose is None else per_pose,
    }
    description = description_dict(calibration.model.robot, setup.robot)
    if description is not None:
        out["robot_description"] = description
    if calibration.choice is not None:
        out["preset_choice"] = calibration.choice.to_dict()
    return out


def result_to_dict(
    result: CalibrationResult,
    robot_spec: str | None = None,
    preset_spec: str | None = None,
    position_only: bool = False,
    *,
    calibration: Calibration | None = None,
    inputs: list[dict] | None = None,
    created: str | None = None,
    per_pose: dict | None = None,
) -> dict:
    """The result JSON of DESIGN, with the provenance fields when ``calibration`` is given.

    Args:
        result: The calibration result.
        robot_spec: Robot source (default: the calibration's, else the robot's name).
        preset_spec: Preset name or resolved TOML path (``preset_source``).
        position_only: Whether the data are points (default: the calibration's).
        calibration: The pipeline run (:func:`pincal.run_calibration`): setup, pose labels.
        inputs: The files read (:func:`file_inputs`).
        created: ISO 8601 UTC time stamp (default: now).
        per_pose: The ``per_pose`` field instead of the inline residuals (:func:`result_files`
            names the side file there).
    """
    out = result.to_dict()
    loaded = result.model.robot
    robot = robot_spec or (calibration.setup.robot if calibration else None)
    out["robot"] = robot or (loaded.name if loaded.name in KNOWN_ROBOTS else str(loaded.urdf_path))
    out["preset_source"] = preset_spec or (calibration.setup.preset if calibration else None) or result.parameters.name
    out["position_only"] = calibration.setup.position_only if calibration else position_only
    if calibration is not None:
        out.update(_provenance(calibration, inputs, created, per_pose))
    else:
        out.setdefault("pincal_version", pincal_version())
        out["per_pose"] = result.per_pose() if per_pose is None else per_pose
        out["preset_spec"] = result.parameters.to_dict()
        out["locked_joints"] = dict.fromkeys(result.model.robot.locked, 0.0)
        out["robot_source"] = out["robot"]
        description = description_dict(loaded, out["robot"])
        if description is not None:
            out["robot_description"] = description
    return out


def residuals_npz(result: CalibrationResult, labels: Mapping[str, tuple[str, ...]] | None = None) -> bytes:
    """The side file's bytes: every set's per-pose residuals as float64 arrays (and its labels)."""
    arrays: dict[str, np.ndarray] = {}
    for name, (before, after) in result.error_sets():
        if (labels or {}).get(name):
            arrays[f"{name}.labels"] = np.array(labels[name], dtype=str)  # type: ignore[index]
        for when, stats in (("before", before), ("after", after)):
            for axis, a in zip(_PER_POSE_ARRAYS, stats.per_pose_arrays(), strict=True):
                if a is not None:
                    arrays[f"{name}.{when}.{axis}"] = np.ascontiguousarray(a, dtype=float)
    fh = io.BytesIO()
    np.savez(fh, allow_pickle=False, **arrays)
    return fh.getvalue()


def result_files(
    calibration: Calibration,
    path: str | Path,
    inputs: list[dict] | None = None,
    created: str | None = None,
    inline_poses: int | None = None,
) -> dict[Path, bytes]:
    """The result JSON of a pipeline run at ``path`` and, for large sets, its residuals side file.

    With more than ``inline_poses`` (default :data:`INLINE_POSES`) per-pose entries (identification
    and verification together) and ``path`` a regular file (not ``-``, a device or a FIFO), the residuals go into
    :func:`residuals_path` (``.npz``) and each ``per_pose`` entry of the JSON is
    ``{"file": NAME, "sha256": HEX, "poses": N, "what": ...}``; otherwise they are inline and the JSON is the only file.

    Returns:
        ``{path: bytes}``, the JSON first: to be written together (one transaction).
    """
    path = Path(path)
    result = calibration.result
    sets = result.error_sets()
    entries = sum(after.poses for _, (_, after) in sets)
    if entries <= (INLINE_POSES if inline_poses is None else inline_poses) or not regular_output(path):
        text = result_json(result, calibration=calibration, inputs=inputs, created=created)
        return {path: text.encode("utf-8")}
    side = residuals_path(path)
    blob = residuals_npz(result, _labels(calibration))
    digest = hashlib.sha256(blob).hexdigest()
    per_pose = {
        name: {"file": side.name, "sha256": digest, "poses": after.poses, "what": after.what}
        for name, (_, after) in sets
    }
    text = result_json(result, calibration=calibration, inputs=inputs, created=created, per_pose=per_pose)
    return {path: text.encode("utf-8"), side: blob}


def write_result(calibration: Calibration, path: str | Path, inputs: list[dict] | None = None) -> Path:
    """Write the result JSON of a pipeline run (and, for large sets, its side file) all or none.

    Never over one of ``inputs``; :func:`result_files` says when the residuals go into a side file.
    """
    path = Path(path)
    files = result_files(calibration, path, inputs)
    outputs = Outputs([i["path"] for i in inputs or ()])
    planned = {p: outputs.file(p) for p in files}
    with outputs.transaction():
        for p, data in files.items():
            target = planned[p]
            assert target is not None
            outputs.write_bytes(target, data)
    return path
