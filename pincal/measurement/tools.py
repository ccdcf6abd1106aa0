"""Optical marker tools: definitions, NDI design rules, pose from observed markers.

NDI's tool design rules (6D Architect guide, cited by the paper, section 4): at least 3 markers,
every pair at least 50 mm apart, and all pairwise distances differing from each other by at
least 5 mm (so that the tracker can tell the markers apart).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from pincal.exceptions import DataError
from pincal.geometry.rigid import kabsch

MIN_MARKERS = 3
MIN_PAIR_DISTANCE = 0.050  # [m]
MIN_DISTANCE_DIFFERENCE = 0.005  # [m]


@dataclass(frozen=True, eq=False)
class MarkerTool:
    """A rigid marker tool.

    Attributes:
        name: Tool name as the tracker reports it (``ToolInfo``).
        marker_names: Marker names, in the tracker's marker order.
        markers: Marker coordinates in the tool frame, shape ``(k, 3)`` [m].
        frame: The frame the tool's pose stands for (``ee`` for the platform tool).
    """

    name: str
    marker_names: tuple[str, ...]
    markers: np.ndarray
    frame: str = ""

    def __post_init__(self) -> None:
        m = np.array(self.markers, dtype=float)
        if m.ndim != 2 or m.shape[1] != 3 or m.shape[0] != len(self.marker_names):
            raise DataError(f"tool {self.name}: markers must be one [x, y, z] per marker name")
        m.setflags(write=False)
        object.__setattr__(self, "markers", m)

    def violations(self) -> list[str]:
        """NDI rule violations, each naming the markers concerned (empty when valid)."""
        out = []
        k = len(self.marker_names)
        if k < MIN_MARKERS:
            out.append(f"tool {self.name} has {k} markers; NDI tools need at least {MIN_MARKERS}")
        pairs = list(itertools.combinations(range(k), 2))
        dist = {p: float(np.linalg.norm(self.markers[p[0]] - self.markers[p[1]])) for p in pairs}
        n = self.marker_names
        for (a, b), d in dist.items():
            if d < MIN_PAIR_DISTANCE:
                out.append(
                    f"tool {self.name}: markers {n[a]}-{n[b]} are {d * 1e3:.1f} mm apart; "
                    f"every pair must be at least {MIN_PAIR_DISTANCE * 1e3:.0f} mm apart"
                )
        for (p, dp), (r, dr) in itertools.combinations(dist.items(), 2):
            if abs(dp - dr) < MIN_DISTANCE_DIFFERENCE:
                out.append(
                    f"tool {self.name}: distances {n[p[0]]}-{n[p[1]]} ({dp * 1e3:.1f} mm) and "
                    f"{n[r[0]]}-{n[r[1]]} ({dr * 1e3:.1f} mm) differ by {abs(dp - dr) * 1e3:.1f} mm; "
                    f"pairwise distances must differ by at least {MIN_DISTANCE_DIFFERENCE * 1e3:.0f} mm"
                )
        return out

    def validate(self) -> None:
        """Raise DataError naming the first broken NDI rule (and how many there are)."""
        v = self.violations()
        if v:
            more = f" (and {len(v) - 1} more)" if len(v) > 1 else ""
            raise DataError(v[0] + more)

    def pose_from_markers(self, observed: np.ndarray) -> tuple[pin.SE3, float]:
        """``T_trk_tool`` from observed marker positions ``(k, 3)`` [m] and the fit RMS [m]."""
        observed = np.asarray(observed, dtype=float)
        if observed.shape != self.markers.shape:
            raise DataError(
                f"tool {self.name}: expected {self.markers.shape[0]} observed markers, "
                f"got array of shape {observed.shape}"
            )
        return kabsch(self.markers, observed)


PLATFORM_TOOL = MarkerTool(
    "platform",
    ("A", "B", "C"),
    np.array([[0.0, -24.5, 0.0], [-34.231, -24.5, -84.272], [-118.570, -24.5, 118.569]]) * 1e-3,
    "ee",
)
REFERENCE_TOOL = MarkerTool(
    "reference",
    ("D", "E", "F"),
    np.array([[60.255, 104.691, 0.0], [0.0, 0.0, 0.0], [87.893, 0.0, 0.0]]) * 1e-3,
    "ref",
)
