"""Residual blocks and the least-squares problem they stack into.

A calibration minimises ``1/2 |r(theta)|^2`` where ``r`` stacks the rows of several blocks: the
measurement block of each data set (:class:`PoseBlock` for poses and points), the Gaussian
priors (:class:`GaussianPriorBlock`) and the workspace prior (:class:`WorkspacePriorBlock`).
Each block gives its rows and their exact Jacobian over any subset of the parameters; the
:class:`Problem` stacks them. A new measurement kind or prior is a new block, not a change to
:func:`pincal.calibrate`.
"""

from pincal.residuals.base import Problem, ResidualBlock, Rows
from pincal.residuals.pose import Evaluation, PoseBlock, evaluate_poses
from pincal.residuals.priors import GaussianPriorBlock, WorkspacePriorBlock

__all__ = [
    "Evaluation",
    "GaussianPriorBlock",
    "PoseBlock",
    "Problem",
    "ResidualBlock",
    "Rows",
    "WorkspacePriorBlock",
    "evaluate_poses",
]
