"""Measurement configuration: encoders, marker tools, prepare settings, tracker pose and volume.

The tracker's planned pose and measurement volume (``[tracker]``, optional) serve experiment
design (:mod:`pincal.design`): configurations whose markers it cannot see are not proposed.

Read from a TOML file (``robot/linkage.toml`` for the linkage); see that file for the layout.
Joint-level calibration, eqs. (8)-(11) with DESIGN's corrections::

    theta = sign * 2 pi (eta - zero) / (quadrature * lines * gear_internal * gear_external)
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from pincal.exceptions import DataError
from pincal.io.text import read_text
from pincal.measurement.noise import ToolNoise
from pincal.measurement.tools import MarkerTool

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


@dataclass(frozen=True)
class EncoderConfig:
    """One incremental encoder.

    Attributes:
        joint: Joint it reads.
        lines: Lines (cycles) per revolution of the encoder shaft.
        quadrature: Counts per line after quadrature decoding (4 for the Q8 board).
        gear_internal: Motor-internal reduction (134 for j1, j2).
        gear_external: External transmission (4 for j1, j2; 1.6 for j4; 0.997 for j5).
        sign: +1 or -1 (eqs. (9) and (11) are negative).
        zero: Count that reads as zero angle.
    """

    joint: str
    lines: float
    quadrature: float = 4.0
    gear_internal: float = 1.0
    gear_external: float = 1.0
    sign: int = 1
    zero: float = 0.0

    def __post_init__(self) -> None:
        for name in ("lines", "quadrature", "gear_internal", "gear_external"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise DataError(f"encoder {self.joint}: {name} must be a positive number, got {v!r}")
        if self.sign not in (1, -1):
            raise DataError(f"encoder {self.joint}: sign must be 1 or -1, got {self.sign!r}")

    @property
    def pulses_per_rev(self) -> float:
        """Pulses per joint revolution before quadrature (268,000 for j1, j2)."""
        return self.lines * self.gear_internal * self.gear_external

    @property
    def counts_per_rev(self) -> float:
        """Counts per joint revolution after quadrature (1,072,000; 6,400; 797.6)."""
        return self.quadrature * self.pulses_per_rev

    def to_radians(self, counts: np.ndarray | float) -> np.ndarray:
        """Joint angle [rad] from raw counts (eqs. (8)-(11))."""
        return self.sign * 2.0 * np.pi * (np.asarray(counts, dtype=float) - self.zero) / self.counts_per_rev

    def to_counts(self, angle: np.ndarray | float) -> np.ndarray:
        """Counts (rounded to integers, as the board reports them) of a joint angle [rad]."""
        return np.rint(
            self.sign * np.asarray(angle, dtype=float) * self.counts_per_rev / (2 * np.pi) + self.zero
        ).astype(np.int64)


@dataclass(frozen=True)
class PrepareSettings:
    """Settings of static-pose detection and averaging (``pincal prepare``).

    Attributes:
        max_lag_s: Optional bound on the clock lag ``|t_trk - t_daq|`` searched [s]; the
            default, ``inf``, searches every lag at which the logs overlap (a tracker's epoch
            clock reads ~1.7e9 s while a DAQ log starts near 0).
        static_speed_rad_s: Joint speed below which the robot is static [rad/s].
        min_dwell_s: Shortest static window kept [s].
        trim_s: Margin dropped at both ends of a window [s].
        min_frames: Fewest tracker frames (both tools seen) per window.
        max_drift_m: Platform drift within a window above which it counts as moving [m].
    """

    max_lag_s: float = math.inf
    static_speed_rad_s: float = 0.01
    min_dwell_s: float = 1.0
    trim_s: float = 0.3
    min_frames: int = 8
    max_drift_m: float = 0.001

    def __post_init__(self) -> None:
        for name in ("max_lag_s", "static_speed_rad_s", "min_dwell_s", "max_drift_m", "min_frames"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v) or not v > 0:
                raise DataError(f"prepare.{name} must be a number > 0, got {v!r}")
        if isinstance(self.trim_s, bool) or not isinstance(self.trim_s, (int, float)) or not self.trim_s >= 0:
            raise DataError(f"prepare.trim_s must be a number >= 0, got {self.trim_s!r}")
        if not isinstance(self.min_frames, int):
            raise DataError(f"prepare.min_frames must be a whole number, got {self.min_frames!r}")


@dataclass(frozen=True, eq=False)
class TrackerVolume:
    """Where the tracker stands and what it can see: a pyramid frustum along its ``-z`` axis.

    A point ``p_trk`` (tracker frame) is inside when ``near <= d <= far`` with ``d = -z`` and
    ``|x| <= d tan(half_width)``, ``|y| <= d tan(half_height)``. NDI's position sensors report
    in such a frame, their volume in front of the sensor along ``-z``.

    Attributes:
        T_ref_trk: Planned pose of the tracker in the measurement reference frame (``ref``).
        near: Nearest distance measured [m].
        far: Farthest distance measured [m].
        half_width: Half opening angle about the tracker's ``y`` axis (in ``x``) [rad].
        half_height: Half opening angle about the tracker's ``x`` axis (in ``y``) [rad].
    """

    T_ref_trk: pin.SE3
    near: float
    far: float
    half_width: float
    half_height: float

    def __post_init__(self) -> None:
        values = (self.near, self.far, self.half_width, self.half_height)
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values):
            raise DataError(f"tracker volume: near, far and half angles must be finite numbers, got {values}")
        if not 0 <= self.near < self.far:
            raise DataError(f"tracker volume: needs 0 <= near < far [m], got near {self.near}, far {self.far}")
        if not (0 < self.half_width < math.pi / 2 and 0 < self.half_height < math.pi / 2):
            raise DataError("tracker volume: half angles must be in (0, pi/2) rad")

    def contains(self, p_ref: np.ndarray) -> np.ndarray:
        """Which points ``p_ref`` (shape ``(..., 3)``, in ``ref`` [m]) are inside the volume."""
        T = self.T_ref_trk.inverse()
        p = np.asarray(p_ref, dtype=float) @ T.rotation.T + T.translation
        d = -p[..., 2]
        return (
            (d >= self.near)
            & (d <= self.far)
            & (np.abs(p[..., 0]) <= d * math.tan(self.half_width))
            & (np.abs(p[..., 1]) <= d * math.tan(self.half_height))
        )


def _tracker(doc: dict, src: str) -> TrackerVolume | None:
    t = doc.get("tracker")
    if t is None:
        return None
    allowed = {"position", "rpy", "near", "far", "half_width", "half_height"}
    unknown = set(t) - allowed
    missing = allowed - set(t)
    if unknown or missing:
        raise DataError(
            f"[tracker]: needs exactly the keys {sorted(allowed)}; "
            f"unknown {sorted(unknown)}, missing {sorted(missing)}",
            src,
        )
    try:
        position = np.array(t["position"], dtype=float).reshape(3)
        rpy = np.array(t["rpy"], dtype=float).reshape(3)
        numbers = [float(t[k]) for k in ("near", "far", "half_width", "half_height")]
    except (TypeError, ValueError):
        raise DataError("[tracker]: position and rpy are [x, y, z] numbers, the others numbers", src) from None
    return TrackerVolume(pin.SE3(pin.rpy.rpyToMatrix(rpy), position), *numbers)


@dataclass(frozen=True)
class MeasurementConfig:
    """Encoders, tools and prepare settings of one experiment.

    Attributes:
        encoders: Encoder per joint name, in model joint order.
        tools: Marker tools by name (``platform`` and ``reference`` for the linkage).
        prepare: Static-window settings.
        source: File it was read from.
        tracker: Planned tracker pose and measurement volume (``[tracker]``), if given.
        marker_rms: The tracker's 3-D RMS error of one marker [m] (``[noise] marker_rms``), if given.
        noise_source: Where ``marker_rms`` comes from (``[noise] source``).
    """

    encoders: dict[str, EncoderConfig]
    tools: dict[str, MarkerTool]
    prepare: PrepareSettings = field(default_factory=PrepareSettings)
    source: str | None = None
    tracker: TrackerVolume | None = None
    marker_rms: float | None = None
    noise_source: str = ""

    @property
    def encoder_steps(self) -> dict[str, float]:
        """Each encoder's step ``2 pi / counts_per_rev`` by joint [rad]."""
        return {j: 2.0 * math.pi / e.counts_per_rev for j, e in self.encoders.items()}

    @property
    def noise(self) -> ToolNoise | None:
        """The noise model of the relative poses of the tools ``reference`` and ``platform``, if stated."""
        if self.marker_rms is None or "reference" not in self.tools or "platform" not in self.tools:
            return None
        return ToolNoise(self.marker_rms, self.tools["reference"], self.tools["platform"], self.noise_source)

    def tool(self, name: str) -> MarkerTool:
        """Tool ``name``; DataError listing the tools if absent."""
        if name not in self.tools:
            raise DataError(f"no tool {name!r} in the configuration; tools: {', '.join(self.tools)}", self.source)
        return self.tools[name]


def default_config_path() -> Path:
    """``robot/linkage.toml``."""
    from pincal.model.robot import robot_data_dir

    return robot_data_dir() / "linkage.toml"


def load_config(path: str | Path | None = None) -> MeasurementConfig:
    """Read a measurement configuration TOML (default: the linkage's).

    Raises:
        DataError: Missing file, bad TOML, missing keys, a tool that breaks the NDI rules.
    """
    path = Path(path) if path is not None else default_config_path()
    src = str(path)
    try:
        doc = tomllib.loads(read_text(path, "configuration file"))
    except tomllib.TOMLDecodeError as exc:
        raise DataError(f"not valid TOML ({exc})", src) from None
    if "encoders" not in doc or "tools" not in doc:
        raise DataError("needs [encoders.<joint>] and [tools.<name>] sections", src)
    encoders = {}
    allowed = {"lines", "quadrature", "gear_internal", "gear_external", "sign", "zero"}
    for joint, e in doc["encoders"].items():
        unknown = set(e) - allowed
        if unknown:
            raise DataError(f"encoders.{joint}: unknown keys {sorted(unknown)}; allowed {sorted(allowed)}", src)
        if "lines" not in e:
            raise DataError(f"encoders.{joint}: 'lines' is required", src)
        try:
            encoders[joint] = EncoderConfig(joint, **{k: e[k] for k in e})
        except DataError as exc:
            raise DataError(str(exc), src) from None
    tools = {}
    for name, t in doc["tools"].items():
        markers = t.get("markers")
        if not isinstance(markers, dict) or not markers:
            raise DataError(f"tools.{name}: 'markers' must map marker names to [x, y, z] in m", src)
        try:
            coords = np.array([markers[k] for k in markers], dtype=float)
        except (TypeError, ValueError):
            raise DataError(f"tools.{name}: marker coordinates must be [x, y, z] numbers", src) from None
        try:
            tool = MarkerTool(name, tuple(markers), coords, str(t.get("frame", name)))
            tool.validate()
        except DataError as exc:
            raise DataError(str(exc), src) from None
        tools[name] = tool
    marker_rms, noise_source = _noise(doc.get("noise"), src)
    return MeasurementConfig(
        encoders,
        tools,
        _prepare_settings(doc.get("prepare", {}), src),
        src,
        _tracker(doc, src),
        marker_rms,
        noise_source,
    )


def _noise(table: object, src: str) -> tuple[float | None, str]:
    """``[noise]``: ``marker_rms`` [m] and its ``source``."""
    if table is None:
        return None, ""
    if not isinstance(table, dict) or "marker_rms" not in table:
        raise DataError("[noise]: needs marker_rms (the tracker's 3-D RMS per marker [m]) and optionally source", src)
    unknown = sorted(set(table) - {"marker_rms", "source"})
    if unknown:
        raise DataError(f"[noise]: unknown keys {', '.join(unknown)}; allowed marker_rms [m] and source", src)
    v = table["marker_rms"]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and 1e-7 <= v < 0.05):
        hint = " (millimetres? give metres)" if isinstance(v, (int, float)) and 0.05 <= v < 50 else ""
        raise DataError(f"[noise] marker_rms must be a number of metres in [1e-7, 0.05), got {v!r}{hint}", src)
    source = table.get("source", "")
    if not isinstance(source, str):
        raise DataError("[noise] source must be text", src)
    return float(v), source


def _prepare_settings(table: object, src: str) -> PrepareSettings:
    allowed = set(PrepareSettings.__dataclass_fields__)
    if not isinstance(table, dict):
        raise DataError(f"[prepare] must be a table of settings, got {table!r}", src)
    unknown = set(table) - allowed
    if unknown:
        raise DataError(f"[prepare]: unknown keys {sorted(unknown)}; allowed {sorted(allowed)}", src)
    try:
        return PrepareSettings(**table)
    except DataError as exc:
        raise DataError(str(exc), src) from None


def config_to_toml(config: MeasurementConfig) -> str:
    """TOML text of a configuration (written beside simulated logs)."""
    lines = ["# Measurement configuration written by pincal (m, rad, s)."]
    for joint, e in config.encoders.items():
        lines += [
            f"[encoders.{joint}]",
            f"lines = {e.lines!r}",
            f"quadrature = {e.quadrature!r}",
            f"gear_internal = {float(e.gear_internal)!r}",
            f"gear_external = {float(e.gear_external)!r}",
            f"sign = {e.sign}",
            f"zero = {e.zero!r}",
            "",
        ]
    for name, t in config.tools.items():
        markers = ", ".join(
            f"{m} = [{', '.join(repr(float(v)) for v in c)}]" for m, c in zip(t.marker_names, t.markers, strict=True)
        )
        lines += [f"[tools.{name}]", f'frame = "{t.frame}"', f"markers = {{ {markers} }}", ""]
    p = config.prepare
    lines += ["[prepare]"] + [f"{k} = {getattr(p, k)!r}" for k in p.__dataclass_fields__]
    if config.tracker is not None:
        v = config.tracker
        xyz = ", ".join(repr(float(x)) for x in v.T_ref_trk.translation)
        rpy = ", ".join(repr(float(x)) for x in pin.rpy.matrixToRpy(v.T_ref_trk.rotation))
        lines += ["", "[tracker]", f"position = [{xyz}]", f"rpy = [{rpy}]"]
        lines += [f"{k} = {float(getattr(v, k))!r}" for k in ("near", "far", "half_width", "half_height")]
    if config.marker_rms is not None:
        lines += ["", "[noise]", f"marker_rms = {config.marker_rms!r}", f"source = {json.dumps(config.noise_source)}"]
    return "\n".join(lines) + "\n"
