"""Numbers published in Notash, Horne and Lee (2008), with DESIGN's checked corrections.

SI units (m, rad). Misprints corrected here are noted where they are fixed.
"""

from __future__ import annotations

import math
from typing import Any

MM = 1e-3
DEG = math.pi / 180.0

#: Table 2: the seven known poses used for the nominal base frame (eq. (12)): joint values
#: ``(j1, j2, j4, j5)`` [rad] and the published pitch [rad] and ``p_x p_y p_z`` [m] of the
#: planar model (d1 = d3 = 0). Pose 7's p_x is printed 1128.957 mm; it is 1127.807 mm.
TABLE2 = (
    ((0.0, 0.0, 0.0, 0.0), 0.0, (1209.250 * MM, 0.0, 0.0)),
    ((0.0, 0.0, 0.0, -90 * DEG), -1.571, (1090.650 * MM, -118.600 * MM, 0.0)),
    ((0.0, 0.0, -30 * DEG, 0.0), -0.524, (1128.685 * MM, -300.675 * MM, 0.0)),
    ((0.0, 0.0, 0.0, -30 * DEG), -0.524, (1193.361 * MM, -59.330 * MM, 0.0)),
    ((30 * DEG, 0.0, -30 * DEG, 0.0), 0.0, (1127.807 * MM, 303.950 * MM, 0.0)),
    ((30 * DEG, 0.0, -30 * DEG, -90 * DEG), -1.571, (1009.207 * MM, 185.350 * MM, 0.0)),
    ((0.0, 30 * DEG, 0.0, 0.0), 0.0, (1127.807 * MM, 0.0, 303.950 * MM)),
)
TABLE2_MISPRINT_PX = 1128.957 * MM

#: Table 4 "Nominal" values of the base frame X Y Z [m], Rx Ry Rz [rad] (eq. (13)).
PAPER_BASE = {"X": 1.095231, "Y": 0.212571, "Z": -0.293864, "Rx": -1.564, "Ry": 0.950, "Rz": 1.596}

#: Eq. (13), A_0,F200 = T_base_ref as printed (4 decimals in the rotation) [m].
EQ13 = (
    (-0.0144, 0.0136, -0.9998, 1095.231 * MM),
    (0.5813, -0.8135, -0.0194, 212.571 * MM),
    (-0.8136, -0.5814, 0.0038, -293.864 * MM),
)

#: Table 4 "Updated" values [m, rad] (X's change is 13.968 mm, not 13.268).
PAPER_UPDATED = {
    "X": 1.081263,
    "Y": 0.231071,
    "Z": -0.294556,
    "Rx": -1.534,
    "Ry": 0.938,
    "Rz": 1.621,
    "dtheta1": 0.077,
    "dtheta2": -0.019,
    "a2": 0.5979,
    "d3": -0.103621,
    "a3": -0.009647,
    "d3p": 0.010,
    "dtheta4": -0.086,
    "a4": 0.49275,
    "alpha4": -0.005,
    "beta4": 0.006,
    "dtheta5": -0.030,
    "a5": 0.119421,
    "alpha5": -0.001,
    "beta5": 0.017,
}

#: Table 3 and Table 5: RMS (translation [m], rotation [rad]) before and after.
PAPER_RMS: dict[str, dict[str, Any]] = {
    "identification": {"before": (14.204 * MM, 0.035), "after": (5.635 * MM, 0.022), "poses": 60},
    "verification": {"before": (16.217 * MM, 0.033), "after": (10.155 * MM, 0.021), "poses": 49},
}
