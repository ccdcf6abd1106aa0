"""Reading a result JSON back into a calibration model (for the viewer and exports)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pincal.calibration_model import DEFAULT_LENGTH, CalibrationModel
from pincal.exceptions import DataError
from pincal.presets import make_preset
from pincal.robot import load_robot


@dataclass(frozen=True, eq=False)
class LoadedResult:
    """A result JSON with its model rebuilt.

    Attributes:
        model: Calibration model (robot + parameter set of the result).
        nominal: Nominal values [m, rad].
        values: Identified values [m, rad].
        data: The JSON document.
    """

    model: CalibrationModel
    nominal: np.ndarray
    values: np.ndarray
    data: dict


def load_result(path: str | Path) -> LoadedResult:
    """Rebuild the model of a result JSON written by ``pincal calibrate --json``.

    Raises:
        DataError: Missing file, not a pincal result, parameters that do not match the preset.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError("result file not found", str(path))
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise DataError(f"not valid JSON ({exc})", str(path)) from None
    for key in ("robot", "preset", "parameters"):
        if key not in data:
            raise DataError(f"not a pincal result: no {key!r} field", str(path))
    robot = load_robot(data["robot"], data.get("frame"))
    params = data["parameters"]
    base = {k: params[k]["nominal"] for k in ("X", "Y", "Z", "Rx", "Ry", "Rz") if k in params}
    ps = make_preset(data.get("preset_source", data["preset"]), robot, bool(data.get("position_only")), base or None)
    missing = [n for n in ps.names if n not in params]
    if missing:
        raise DataError(
            f"parameters {', '.join(missing[:8])} of preset {data['preset']} are not in the result", str(path)
        )
    ps = ps.with_nominal({n: params[n]["nominal"] for n in ps.names}, recenter_bounds=True)
    model = CalibrationModel(robot, ps, float(data.get("length_m_per_rad", DEFAULT_LENGTH)))
    values = np.array([params[n]["value"] for n in ps.names], dtype=float)
    return LoadedResult(model, ps.nominal, values, data)
