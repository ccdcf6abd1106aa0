"""pincal: Pinocchio-based kinematic calibration.

Data flow (DESIGN.md): raw logs -> measurements -> pose set -> identification -> result ->
report / URDF / viewer. The public names below cover each stage. They are imported on first
use (PEP 562), so that ``import pincal`` and ``pincal --help`` do not pay for scipy,
matplotlib or meshcat, and Ctrl-C at start-up reaches the command line's handler.

Notes of a calibration (fixed or released parameters, bound hits, no convergence) are logged
on the ``pincal`` logger at WARNING and kept in :attr:`CalibrationResult.warnings`;
``logging.getLogger("pincal").setLevel(logging.ERROR)`` silences them.

Units: SI everywhere (m, rad, s), quaternions scalar-last ``(qx, qy, qz, qw)``; only reports and
tables show mm and mrad.
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import TYPE_CHECKING, Any

#: Where each public name lives (module -> names).
_WHERE: dict[str, tuple[str, ...]] = {
    "pincal.calibrate": ("calibrate", "errors"),
    "pincal.calibration_model": ("DEFAULT_LENGTH", "CalibrationModel", "FramePrediction"),
    "pincal.compensate": ("compensate",),
    "pincal.exceptions": (
        "ConfigurationError",
        "DataError",
        "FrameNotFound",
        "IdentifiabilityError",
        "JointNotFound",
        "ParameterError",
        "PincalError",
        "RobotFileError",
        "UnknownRobotError",
        "UsageError",
    ),
    "pincal.frames": ("BaseFrameEstimate", "estimate_base_frame", "register", "register_frames"),
    "pincal.identifiability": ("Identifiability", "analyse"),
    "pincal.measurement.sync": ("Prepared", "prepare"),
    "pincal.options": ("AnalysisOptions", "PriorOptions", "SolverOptions", "WorkspaceOptions"),
    "pincal.parameters": ("BASE_NAMES", "Coupling", "Kind", "Motion", "Parameter", "ParameterSet", "Prior", "Target"),
    "pincal.pipeline": ("Calibration", "Setup", "run_calibration"),
    "pincal.poses": ("PoseSet", "read_pose_set", "write_pose_set"),
    "pincal.presets": ("make_preset", "offsets_preset", "paper_preset", "placements_preset", "registration_preset"),
    "pincal.report": ("parameters_csv", "render_report", "write_report"),
    "pincal.residuals": (
        "Evaluation",
        "GaussianPriorBlock",
        "PoseBlock",
        "Problem",
        "WorkspacePriorBlock",
        "evaluate_poses",
    ),
    "pincal.result_io": (
        "file_inputs",
        "load_result",
        "result_json",
        "result_to_dict",
        "write_result",
    ),
    "pincal.results": ("CalibrationResult", "ErrorStats"),
    "pincal.robot": ("Robot", "load_linkage", "load_robot", "load_urdf"),
    "pincal.selection": ("PresetChoice", "choose_preset"),
    "pincal.synthetic": ("perturb_parameters", "sample_configurations", "simulate_pose_set"),
    "pincal.testbed": ("simulate",),
    "pincal.urdf_export": ("CalibratedUrdf", "calibrated_urdf", "export_urdf"),
}
_MODULE_OF = {name: module for module, names in _WHERE.items() for name in names}

__all__ = [
    "AnalysisOptions",
    "BASE_NAMES",
    "BaseFrameEstimate",
    "CalibratedUrdf",
    "Calibration",
    "CalibrationModel",
    "CalibrationResult",
    "ConfigurationError",
    "Coupling",
    "DEFAULT_LENGTH",
    "DataError",
    "ErrorStats",
    "Evaluation",
    "FrameNotFound",
    "FramePrediction",
    "GaussianPriorBlock",
    "Identifiability",
    "IdentifiabilityError",
    "JointNotFound",
    "Kind",
    "Motion",
    "Parameter",
    "ParameterError",
    "ParameterSet",
    "PincalError",
    "PoseBlock",
    "PoseSet",
    "Prepared",
    "PresetChoice",
    "Prior",
    "PriorOptions",
    "Problem",
    "Robot",
    "RobotFileError",
    "Setup",
    "SolverOptions",
    "Target",
    "UnknownRobotError",
    "UsageError",
    "WorkspaceOptions",
    "WorkspacePriorBlock",
    "__version__",
    "analyse",
    "calibrate",
    "calibrated_urdf",
    "choose_preset",
    "compensate",
    "errors",
    "estimate_base_frame",
    "evaluate_poses",
    "export_urdf",
    "file_inputs",
    "load_linkage",
    "load_result",
    "load_robot",
    "load_urdf",
    "make_preset",
    "offsets_preset",
    "paper_preset",
    "parameters_csv",
    "perturb_parameters",
    "placements_preset",
    "prepare",
    "read_pose_set",
    "register",
    "register_frames",
    "registration_preset",
    "render_report",
    "result_json",
    "result_to_dict",
    "run_calibration",
    "sample_configurations",
    "simulate",
    "simulate_pose_set",
    "write_pose_set",
    "write_report",
    "write_result",
]


class _Package(types.ModuleType):
    """The package module: a public function keeps its name when its module of the same name loads.

    ``pincal.calibrate`` is the function ``calibrate``, as with eager imports; importing the
    submodule ``pincal.calibrate`` (which the import system binds on the package) must not
    replace it.
    """

    def __setattr__(self, name: str, value: object) -> None:
        if isinstance(value, types.ModuleType) and _MODULE_OF.get(name) == f"{__name__}.{name}":
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package


def __getattr__(name: str) -> Any:
    if name == "__version__":
        from importlib import metadata

        try:
            version = metadata.version("pincal")
        except metadata.PackageNotFoundError:  # an uninstalled tree
            version = "0+unknown"
        globals()["__version__"] = version
        return version
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module 'pincal' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


if TYPE_CHECKING:  # the same names, for type checkers and editors
    from pincal.calibrate import calibrate, errors
    from pincal.calibration_model import DEFAULT_LENGTH, CalibrationModel, FramePrediction
    from pincal.compensate import compensate
    from pincal.exceptions import (
        ConfigurationError,
        DataError,
        FrameNotFound,
        IdentifiabilityError,
        JointNotFound,
        ParameterError,
        PincalError,
        RobotFileError,
        UnknownRobotError,
        UsageError,
    )
    from pincal.frames import BaseFrameEstimate, estimate_base_frame, register, register_frames
    from pincal.identifiability import Identifiability, analyse
    from pincal.measurement.sync import Prepared, prepare
    from pincal.options import AnalysisOptions, PriorOptions, SolverOptions, WorkspaceOptions
    from pincal.parameters import BASE_NAMES, Coupling, Kind, Motion, Parameter, ParameterSet, Prior, Target
    from pincal.pipeline import Calibration, Setup, run_calibration
    from pincal.poses import PoseSet, read_pose_set, write_pose_set
    from pincal.presets import make_preset, offsets_preset, paper_preset, placements_preset, registration_preset
    from pincal.report import parameters_csv, render_report, write_report
    from pincal.residuals import Evaluation, GaussianPriorBlock, PoseBlock, Problem, WorkspacePriorBlock, evaluate_poses
    from pincal.result_io import file_inputs, load_result, result_json, result_to_dict, write_result
    from pincal.results import CalibrationResult, ErrorStats
    from pincal.robot import Robot, load_linkage, load_robot, load_urdf
    from pincal.selection import PresetChoice, choose_preset
    from pincal.synthetic import perturb_parameters, sample_configurations, simulate_pose_set
    from pincal.testbed import simulate
    from pincal.urdf_export import CalibratedUrdf, calibrated_urdf, export_urdf

    __version__: str
