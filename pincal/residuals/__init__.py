"""Residual blocks and the least-squares problem they stack into.

A calibration minimises ``1/2 |r(theta)|^2`` where ``r`` stacks the rows of several blocks: the
measurement block of each data set (:class:`PoseBlock` for poses and points of a tracker;
:class:`PointsBlock` for markers, :class:`PlaneBlock` for probe contacts, :class:`SphereBlock`
for a ball bar, :class:`PixelsBlock` for a camera -- each with its nuisance parameters and rows
whitened by its noise), the Gaussian priors (:class:`GaussianPriorBlock`) and the workspace prior
(:class:`WorkspacePriorBlock`). Each block gives its rows and their exact Jacobian over any subset
of the parameters; the :class:`Problem` stacks them. A new measurement kind or prior is a new
block, not a change to :func:`pincal.calibrate`.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

# Names load on first use (PEP 562): a calibration from poses does not import the camera,
# plane and ball-bar blocks (nor what they import).
_MODULE_OF = {
    "BlockStats": "base",
    "Problem": "base",
    "ResidualBlock": "base",
    "Rows": "base",
    "KindBlock": "nuisance",
    "WeightedBlock": "nuisance",
    "PixelsBlock": "pixels",
    "project": "pixels",
    "PlaneBlock": "plane",
    "PointsBlock": "points",
    "Evaluation": "pose",
    "PoseBlock": "pose",
    "evaluate_poses": "pose",
    "GaussianPriorBlock": "priors",
    "WorkspacePriorBlock": "priors",
    "SphereBlock": "sphere",
}


def __getattr__(name: str) -> Any:
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module 'pincal.residuals' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"pincal.residuals.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


if TYPE_CHECKING:
    from pincal.residuals.base import BlockStats, Problem, ResidualBlock, Rows
    from pincal.residuals.nuisance import KindBlock, WeightedBlock
    from pincal.residuals.pixels import PixelsBlock, project
    from pincal.residuals.plane import PlaneBlock
    from pincal.residuals.points import PointsBlock
    from pincal.residuals.pose import Evaluation, PoseBlock, evaluate_poses
    from pincal.residuals.priors import GaussianPriorBlock, WorkspacePriorBlock
    from pincal.residuals.sphere import SphereBlock

__all__ = [
    "BlockStats",
    "Evaluation",
    "GaussianPriorBlock",
    "KindBlock",
    "PixelsBlock",
    "PlaneBlock",
    "PointsBlock",
    "PoseBlock",
    "Problem",
    "ResidualBlock",
    "Rows",
    "SphereBlock",
    "WeightedBlock",
    "WorkspacePriorBlock",
    "evaluate_poses",
    "project",
]
