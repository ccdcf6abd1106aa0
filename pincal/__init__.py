"""pincal: Pinocchio-based kinematic calibration.

Data flow (DESIGN.md): raw logs -> measurements -> pose set -> identification -> result ->
report / URDF / viewer. The public names below cover each stage.
"""

from pincal.calibrate import CalibrationResult, ErrorStats, calibrate
from pincal.calibration_model import DEFAULT_LENGTH, CalibrationModel, Evaluation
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
from pincal.identifiability import Identifiability, analyse
from pincal.parameters import Coupling, Kind, Parameter, ParameterSet, Prior
from pincal.poses import PoseSet, read_pose_set, write_pose_set
from pincal.presets import make_preset, offsets_preset, paper_preset, placements_preset
from pincal.register import register, register_base, register_frames
from pincal.result_io import load_result, result_to_dict
from pincal.robot import Robot, load_linkage, load_robot, load_urdf
from pincal.synthetic import simulate_pose_set

__all__ = [
    "CalibrationModel",
    "CalibrationResult",
    "ConfigurationError",
    "Coupling",
    "DEFAULT_LENGTH",
    "DataError",
    "ErrorStats",
    "Evaluation",
    "FrameNotFound",
    "Identifiability",
    "IdentifiabilityError",
    "JointNotFound",
    "Kind",
    "Parameter",
    "ParameterError",
    "ParameterSet",
    "PincalError",
    "PoseSet",
    "Prior",
    "Robot",
    "RobotFileError",
    "UnknownRobotError",
    "UsageError",
    "analyse",
    "calibrate",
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
    "register_base",
    "register_frames",
    "result_to_dict",
    "simulate_pose_set",
    "write_pose_set",
]
