"""The result JSON: writing it (DESIGN's contract) and reading it back into a calibration model."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pincal.calibration_model import DEFAULT_LENGTH, CalibrationModel
from pincal.exceptions import DataError, PincalError
from pincal.io_utils import read_text
from pincal.parameters import BASE_NAMES, base_values
from pincal.presets import make_preset
from pincal.results import CalibrationResult, ErrorStats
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
        data = json.loads(read_text(path, "result file"), parse_constant=_no_constant)
    except (json.JSONDecodeError, ValueError) as exc:
        raise DataError(f"not valid JSON ({exc})", str(path)) from None
    if not isinstance(data, dict):
        raise DataError(f"not a pincal result: the JSON is a {type(data).__name__}, not an object", str(path))
    for key in ("robot", "preset", "parameters"):
        if key not in data:
            raise DataError(f"not a pincal result: no {key!r} field", str(path))
    try:
        return _rebuild(data)
    except PincalError as exc:
        raise DataError(f"the result does not rebuild: {exc}", str(path)) from None
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise DataError(f"not a pincal result: a field of the wrong type or shape ({exc!r})", str(path)) from None


def _no_constant(name: str) -> float:
    raise ValueError(f"{name} is not strict JSON")


def _number(value: object, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise DataError(f"{what} must be a finite number, got {value!r}")
    return float(value)


def _rebuild(data: dict) -> LoadedResult:
    params = data["parameters"]
    if not isinstance(params, dict) or not all(isinstance(v, dict) for v in params.values()):
        raise DataError("'parameters' must map names to objects with 'nominal' and 'value'")
    for name, p in params.items():
        for key in ("nominal", "value"):
            _number(p.get(key), f"parameter {name}: {key!r}")
    robot = load_robot(data["robot"], data.get("frame"))
    base = {k: params[k]["nominal"] for k in BASE_NAMES if k in params}
    ps = make_preset(data.get("preset_source", data["preset"]), robot, bool(data.get("position_only")), base or None)
    missing = [n for n in ps.names if n not in params]
    if missing:
        raise DataError(f"parameters {', '.join(missing[:8])} of preset {data['preset']} are not in the result")
    ps = ps.with_nominal({n: params[n]["nominal"] for n in ps.names}, recenter_bounds=True)
    model = CalibrationModel(robot, ps, float(data.get("length_m_per_rad", DEFAULT_LENGTH)))
    values = np.array([params[n]["value"] for n in ps.names], dtype=float)
    if not np.isfinite(values).all():
        raise DataError("parameter values must be finite numbers")
    return LoadedResult(model, ps.nominal, values, data)


def strict(value: object) -> object:
    """``value`` with every non-finite float replaced by None (strict JSON has no NaN or Infinity)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict(v) for v in value]
    if isinstance(value, np.generic):
        return strict(value.item())
    return value


def result_json(result: CalibrationResult, **kw: object) -> str:
    """The result JSON text (:func:`result_to_dict`), strict: ``null`` where a number is undefined."""
    return json.dumps(strict(result_to_dict(result, **kw)), indent=2, allow_nan=False) + "\n"  # type: ignore[arg-type]


def _finite(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _regularization(result: CalibrationResult) -> dict:
    w = result.workspace_prior
    if w is None:
        return {"kind": "none"}
    return {
        "kind": "workspace",
        "kappa_m2": w.kappa,
        "sigma_m": w.sigma,
        "prior_rms_m": w.prior_rms,
        "effective_parameters": w.effective_parameters,
        "log_evidence": w.log_evidence,
        "parameters": list(w.names),
        "excitation_ratio": [float(x) for x in w.excitation],
        "shrink_factor": [float(x) for x in w.shrink],
        "samples": w.samples,
        "source": w.source,
        "seed": w.seed if w.source == "joint limits" else None,
    }


def result_to_dict(
    result: CalibrationResult,
    robot_spec: str | None = None,
    preset_spec: str | None = None,
    position_only: bool = False,
) -> dict:
    """The result JSON of DESIGN (plus extra fields that do not break it)."""
    ps = result.parameters
    ident = result.identifiability
    params = {}
    for i, p in enumerate(ps):
        params[p.name] = {
            "nominal": float(result.nominal[i]),
            "value": float(result.values[i]),
            "std": _finite(result.std.get(p.name)),
            "unit": p.unit,
            "free": p.free,
            "identifiable": p.name in ident.identifiable,
            "at_bound": p.name in result.at_bound,
            "kind": p.kind.value,
            "owner": p.owner,
            "lower": _finite(p.lower),
            "upper": _finite(p.upper),
        }

    def stats(pair: tuple[ErrorStats, ErrorStats]) -> dict:
        b, a = pair
        return {
            "before": {"translation_m": b.rms_translation, "rotation_rad": b.rms_rotation},
            "after": {"translation_m": a.rms_translation, "rotation_rad": a.rms_rotation},
            "poses": a.poses,
        }

    rms = {"identification": stats(result.identification)}
    if result.verification is not None:
        rms["verification"] = stats(result.verification)
    sol = result.solver
    unc = result.uncertainty
    return {
        "robot": robot_spec or result.model.robot.name,
        "preset": ps.name,
        "preset_source": preset_spec or ps.name,
        "position_only": position_only,
        "frame": result.model.robot.frame,
        "parameters": params,
        "rms": rms,
        "identifiability": {
            "n_free": len(ident.names),
            "rank": ident.rank,
            "condition_number": _finite(ident.condition_number),
            "dependent_groups": [list(g) for g in ident.groups],
            "fixed": [n for n in ident.fixed if n not in result.released],
            "released": list(result.released),
            "singular_values": [float(s) for s in ident.singular_values],
            "observability": {"O1": ident.O1, "O3": ident.O3, "O4": ident.O4},
            "rtol": ident.rtol,
        },
        "uncertainty": {
            "sigma_m": _finite(unc.sigma),
            "dof": unc.dof,
            "names": list(unc.names),
            "correlation": [[_finite(float(c)) for c in row] for row in unc.correlation],
            "high_correlations": [[a, b, c] for a, b, c in unc.high_pairs],
        },
        "solver": {
            "method": sol.method,
            "iterations": sol.iterations,
            "evaluations": sol.evaluations,
            "converged": sol.converged,
            "status": sol.status,
            "seconds": sol.seconds,
        },
        "regularization": _regularization(result),
        "length_m_per_rad": result.model.length,
        "base": base_values(result.base_pose()),
        "warnings": list(result.warnings),
    }
