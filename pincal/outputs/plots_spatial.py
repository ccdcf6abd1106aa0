"""Where the errors were: against each joint's value, and on a map of the workspace (matplotlib, no pyplot).

Both plots take :class:`pincal.outputs.diagnosis.SpatialSet` objects: the pose sets with their errors.
Units for people: mm, mrad, degrees (mm for prismatic joints).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from pincal.outputs.diagnosis import SpatialSet
from pincal.outputs.plots import CALIBRATED, NOMINAL, _figure, _png

#: Poses labelled on the map (the worst calibrated errors).
LABELLED = 5
MARKERS = {"identification": "o", "verification": "^"}


def plot_errors_by_joint(sets: Sequence[SpatialSet]) -> bytes:
    """One panel per joint: position error after (and before, faint) against the joint's reading."""
    joints = list(dict.fromkeys(j for s in sets for j in s.joint_names))
    cols = min(4, len(joints))
    rows = math.ceil(len(joints) / cols)
    fig = _figure((3.2 * cols, 2.4 * rows + 0.4))
    axes = fig.subplots(rows, cols, squeeze=False)
    for k, joint in enumerate(joints):
        ax = axes[k // cols, k % cols]
        unit = "deg"
        for s in sets:
            if joint not in s.joint_names:
                continue
            c = s.joint_names.index(joint)
            unit = "mm" if s.prismatic[c] else "deg"
            x = s.joint_values()[:, c]
            before, after = s.errors
            m = MARKERS.get(s.name, "o")
            ax.scatter(x, before.translation * 1e3, s=8, marker=m, color=NOMINAL, alpha=0.25, lw=0)
            ax.scatter(x, after.translation * 1e3, s=10, marker=m, color=CALIBRATED, alpha=0.8, lw=0, label=s.name)
        ax.set_title(joint, fontsize=9)
        ax.set_xlabel(f"{joint} [{unit}]", fontsize=8)
        if k % cols == 0:
            ax.set_ylabel("position error [mm]", fontsize=8)
        ax.set_ylim(bottom=0)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for k in range(len(joints), rows * cols):
        axes[k // cols, k % cols].set_axis_off()
    fig.suptitle(
        "blue: after calibration, red (faint): before; circles identification, triangles verification", fontsize=9
    )
    return _png(fig)


def plot_error_map(sets: Sequence[SpatialSet]) -> bytes:
    """Measured positions in 3-D, coloured by the position error before and after (one colour scale), worst labelled."""
    from matplotlib import colormaps
    from matplotlib.colors import Normalize

    fig = _figure((10.5, 4.8))
    top = max(float(np.max(s.errors[0].translation)) for s in sets) * 1e3
    norm = Normalize(0.0, max(top, 1e-6))
    cmap = colormaps["RdYlBu_r"]
    worst = sorted(
        ((float(s.errors[1].translation[i]), s, i) for s in sets for i in range(len(s.labels))), key=lambda r: -r[0]
    )[:LABELLED]
    for c, (title, which) in enumerate((("before calibration (nominal)", 0), ("after calibration", 1))):
        ax = fig.add_subplot(1, 2, c + 1, projection="3d")
        for s in sets:
            p = s.position * 1e3
            e = s.errors[which].translation * 1e3
            ax.scatter(p[:, 0], p[:, 1], p[:, 2], c=e, cmap=cmap, norm=norm, s=14, marker=MARKERS.get(s.name, "o"),
                       depthshade=False, label=s.name)  # fmt: skip
        for _, s, i in worst:
            x, y, z = s.position[i] * 1e3
            ax.text(x, y, z, f" {s.labels[i]}", fontsize=7)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("x [mm]", fontsize=8)
        ax.set_ylabel("y [mm]", fontsize=8)
        ax.set_zlabel("z [mm]", fontsize=8)
        ax.tick_params(labelsize=6)
        if c == 0 and len(sets) > 1:
            ax.legend(fontsize=7, loc="upper left")
    from matplotlib.cm import ScalarMappable

    fig.colorbar(ScalarMappable(norm, cmap), ax=fig.axes, shrink=0.7, label="position error [mm]")
    fig.suptitle(
        f"measured positions in the measurement frame; the {len(worst)} worst after calibration labelled", fontsize=9
    )
    return _png(fig)
