"""pincal: Pinocchio-based kinematic calibration.

Data flow (DESIGN.md): raw logs -> measurements -> pose set -> identification -> result ->
report / URDF / viewer. The public names below cover each stage.

Notes of a calibration (fixed or released parameters, bound hits, no convergence) are logged
on the ``pincal`` logger at WARNING and kept in :attr:`CalibrationResult.warnings`;
``logging.getLogger("pincal").setLevel(logging.ERROR)`` silences them.
"""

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
from pincal.options import AnalysisOptions, PriorOptions, SolverOptions, WorkspaceOptions
from pincal.parameters import BASE_NAMES, Coupling, Kind, Motion, Parameter, ParameterSet, Prior, Target
from pincal.pipeline import Calibration, Setup, run_calibration
from pincal.poses import PoseSet, read_pose_set, write_pose_set
from pincal.presets import make_preset, offsets_preset, paper_preset, placements_preset, registration_preset
from pincal.residuals import Evaluation, GaussianPriorBlock, PoseBlock, Problem, WorkspacePriorBlock, evaluate_poses
from pincal.result_io import load_result, result_to_dict
from pincal.results import CalibrationResult, ErrorStats
from pincal.robot import Robot, load_linkage, load_robot, load_urdf
from pincal.synthetic import simulate_pose_set

__all__ = [
    "AnalysisOptions",
    "BASE_NAMES",
    "BaseFrameEstimate",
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
    "analyse",
    "calibrate",
    "compensate",
    "errors",
    "estimate_base_frame",
    "evaluate_poses",
    "load_linkage",
    "load_result",
    "load_robot",
    "load_urdf",
    "make_preset",
    "offsets_preset",
    "paper_preset",
    "placements_preset",
    "read_pose_set",
    "register",
    "register_frames",
    "registration_preset",
    "result_to_dict",
    "run_calibration",
    "simulate_pose_set",
    "write_pose_set",
]
