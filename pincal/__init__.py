"""pincal: Pinocchio-based kinematic calibration.

Data flow (DESIGN.md): raw logs -> measurements -> pose set -> identification -> result ->
report / URDF / viewer. The public names below cover each stage.

Notes of a calibration (fixed or released parameters, bound hits, no convergence) are logged
on the ``pincal`` logger at WARNING and kept in :attr:`CalibrationResult.warnings`;
``logging.getLogger("pincal").setLevel(logging.ERROR)`` silences them.

Units: SI everywhere (m, rad, s), quaternions scalar-last ``(qx, qy, qz, qw)``; only reports and
tables show mm and mrad.
"""

from pincal.calibrate import calibrate, errors
from pincal.calibration_model import DEFAULT_LENGTH, CalibrationModel, FramePrediction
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
from pincal.result_io import file_inputs, load_result, pincal_version, result_json, result_to_dict, write_result
from pincal.results import CalibrationResult, ErrorStats
from pincal.robot import Robot, load_linkage, load_robot, load_urdf
from pincal.selection import PresetChoice, choose_preset
from pincal.synthetic import perturb_parameters, sample_configurations, simulate_pose_set
from pincal.testbed import simulate
from pincal.urdf_export import CalibratedUrdf, calibrated_urdf, export_urdf

__version__ = pincal_version()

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
