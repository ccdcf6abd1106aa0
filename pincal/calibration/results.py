"""What a calibration produced: error statistics and the calibration result.

:meth:`CalibrationResult.to_dict` is the body of the result JSON (DESIGN's contract; the
provenance fields are added by :mod:`pincal.calibration.result_file`), :meth:`CalibrationResult.summary` the
console lines, :meth:`CalibrationResult.concerns` what says the calibration did not help.
"""

from __future__ import annotations

import html
import math
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from pincal.estimation.identifiability import Identifiability
from pincal.estimation.problem import BlockStats
from pincal.estimation.solvers import SolverResult
from pincal.estimation.uncertainty import Uncertainty
from pincal.io.text import freeze_field
from pincal.kinds.errors import ErrorStats
from pincal.model.calibration_model import CalibrationModel
from pincal.model.parameters import ParameterSet, base_values

if TYPE_CHECKING:
    from pincal.calibration.excitation import Excitation
    from pincal.calibration.noise_check import NoiseCheck
    from pincal.calibration.outliers import Outliers
    from pincal.calibration.verdict import Verdict
    from pincal.calibration.workspace_prior import (
        WorkspacePrior,  # (a field's type: the module loads when a prior is asked)
    )


@dataclass(frozen=True)
class CalibrationResult:
    """Everything a calibration produced.

    Attributes:
        model: The calibration model (robot + parameter set).
        nominal: Starting values (the parameter set's nominal values) [m, rad].
        values: Identified values [m, rad].
        std: Standard deviation per parameter name (identifiable, not at a bound) [m, rad].
        at_bound: Names of free parameters that ended at a bound.
        identifiability: The analysis before solving.
        uncertainty: Covariance of the identifiable parameters not at a bound.
        solver: Solver outcome.
        identification: Errors ``(before, after)`` on the identification poses.
        verification: Errors ``(before, after)`` on the verification poses, or None.
        warnings: Notes emitted on the way (also logged on the ``pincal`` logger).
        released: Fixed members of dependent groups released again because a partner hit a
            bound (solved by minimum-norm steps; no individual std).
        workspace_prior: The workspace prior applied, or None.
        blocks: With a list of measurement blocks (several kinds), each block's RMS in its own
            unit (m or px) before and after; empty for a single pose set.
        excitation: What the identification data excite (:mod:`pincal.calibration.excitation`),
            or None (a result read from a JSON without it).
        outliers: The observations the noise cannot explain and what was done about them
            (:mod:`pincal.calibration.outliers`), or None.
        noise: The noise model and the normalised chi-square of the residuals
            (:mod:`pincal.calibration.noise_check`), or None.
    """

    model: CalibrationModel
    nominal: np.ndarray
    values: np.ndarray
    std: dict[str, float]
    at_bound: tuple[str, ...]
    identifiability: Identifiability
    uncertainty: Uncertainty
    solver: SolverResult
    identification: tuple[ErrorStats, ErrorStats]
    verification: tuple[ErrorStats, ErrorStats] | None
    warnings: tuple[str, ...] = field(default=())
    released: tuple[str, ...] = field(default=())
    workspace_prior: WorkspacePrior | None = None
    blocks: tuple[BlockStats, ...] = ()
    excitation: Excitation | None = None
    outliers: Outliers | None = None
    noise: NoiseCheck | None = None

    def __post_init__(self) -> None:
        freeze_field(self, "nominal", float)
        freeze_field(self, "values", float)

    @property
    def parameters(self) -> ParameterSet:
        """The parameter set (nominal values = starting point)."""
        return self.model.parameters

    def value(self, name: str) -> float:
        """Identified value of ``name`` [m or rad]."""
        return float(self.values[self.parameters.index(name)])

    def calibrated_model(self) -> pin.Model:
        """Twin model with the identified placements."""
        return self.model.apply(self.values)

    def base_pose(self) -> pin.SE3:
        """Identified ``T_base_ref``."""
        return self.model.base_pose(self.values)

    # -- for people and programs -------------------------------------------------------------

    def __repr__(self) -> str:
        ident = self.identifiability
        b, a = self.identification
        text = (
            f"CalibrationResult(robot={self.model.robot.name!r}, preset={self.parameters.name!r}, "
            f"{len(ident.names)} free / {len(ident.identifiable)} identified, "
            f"identification {a.poses} poses {b.rms_translation * 1e3:.3f} -> {a.rms_translation * 1e3:.3f} mm"
        )
        if self.verification is not None:
            vb, va = self.verification
            text += f", verification {va.poses} poses {vb.rms_translation * 1e3:.3f} -> "
            text += f"{va.rms_translation * 1e3:.3f} mm"
        return text + f", {'converged' if self.solver.converged else 'NOT converged'})"

    def concerns(self) -> tuple[str, ...]:
        """Why the calibration may not have helped: no convergence, worse than nominal on verification.

        Empty when neither applies. ``pincal calibrate --check`` exits with status 3 on any.
        """
        out = []
        sol = self.solver
        if self.excitation is not None and self.excitation.undetermined:
            ex = self.excitation
            out.append(
                f"the identification data cannot determine the result: the weakest direction (mostly "
                f"{', '.join(ex.weakest)}) is excited {ex.ratio:.3g} times less than by an average configuration; "
                "measure configurations spread over the workspace"
            )
        if not sol.converged:
            out.append(
                f"the solver did not converge ({sol.status} after {sol.iterations} iterations): "
                "the identified values are not a least-squares minimum"
            )
        if self.verification is not None:
            before, after = self.verification
            worse = []
            if after.rms_translation > before.rms_translation:
                worse.append(f"translation {before.rms_translation * 1e3:.3f} -> {after.rms_translation * 1e3:.3f} mm")
            if before.rms_rotation is not None and after.rms_rotation is not None:
                if after.rms_rotation > before.rms_rotation:
                    worse.append(f"rotation {before.rms_rotation * 1e3:.3f} -> {after.rms_rotation * 1e3:.3f} mrad")
            if worse:
                out.append(
                    f"the calibrated model is worse than the nominal one on the {after.poses} verification poses "
                    f"(RMS {', '.join(worse)}): do not use it; try another preset (--preset auto) or more poses"
                )
        return tuple(out)

    def verdict(self, labels: dict[str, tuple[str, ...]] | None = None) -> Verdict:
        """Did it work, where, what next (:mod:`pincal.calibration.verdict`); ``labels``: set -> pose labels."""
        from pincal.calibration.verdict import verdict_of

        return verdict_of(
            self.identification,
            self.verification,
            self.concerns(),
            labels,
            self.outliers,
            self.excitation,
            self.compliant_joints(),
        )

    def compliant_joints(self) -> tuple[str, ...]:
        """The joints whose identified compliance is not 0 (what a URDF cannot hold)."""
        return tuple(
            p.owner or p.name
            for i, p in enumerate(self.parameters)
            if p.kind.value == "compliance" and self.values[i] != 0.0
        )

    def notes(self) -> list[str]:
        """The calibration's notes, each distinct problem once (:func:`pincal.calibration.notes.grouped_notes`)."""
        from pincal.calibration.notes import grouped_notes

        ident = self.identifiability
        return grouped_notes(self.warnings, ident.groups, self.parameters, self.released, self.at_bound, self.rigid)

    @property
    def rigid(self) -> tuple[str, ...]:
        """The joint compliances at a bound that are 0 (rigid joints; :attr:`at_bound` holds them too)."""
        from pincal.calibration.notes import rigid_compliances

        return rigid_compliances(self.parameters, self.values, self.at_bound)

    def summary(self) -> str:
        """A few lines for people: robot, model, RMS before -> after (mm, mrad), solver, concerns."""
        ident = self.identifiability
        lines = [
            f"{self.model.robot.name}, measured frame {self.model.robot.frame}, preset {self.parameters.name}: "
            f"{len(ident.names)} free parameters, {len(ident.identifiable)} identified"
            + (f", {len(self.at_bound)} at a bound" if self.at_bound else "")
        ]
        sets = [("identification", self.identification)]
        if self.verification is not None:
            sets.append(("verification", self.verification))
        for name, (b, a) in sets:
            line = f"  {name} ({a.poses} poses): RMS {b.rms_translation * 1e3:.3f} -> {a.rms_translation * 1e3:.3f} mm"
            if b.rms_rotation is not None and a.rms_rotation is not None:
                line += f", {b.rms_rotation * 1e3:.3f} -> {a.rms_rotation * 1e3:.3f} mrad"
            lines.append(line)
        sol = self.solver
        lines.append(
            f"  solver {sol.method}: {'converged' if sol.converged else 'NOT converged'} ({sol.status}), "
            f"{sol.iterations} iterations"
        )
        lines += [f"  WARNING: {c}" for c in self.concerns()]
        return "\n".join(lines)

    def _repr_html_(self) -> str:
        """The summary and the free parameters as an HTML table (Jupyter)."""
        rows = []
        for i, p in enumerate(self.parameters):
            if not p.free:
                continue
            k, unit = 1e3, {"m": "mm", "rad": "mrad", "rad/Nm": "mrad/Nm", "m/N": "mm/N"}.get(p.unit, p.unit)
            std = self.std.get(p.name)
            cells = (
                p.name,
                unit,
                f"{self.nominal[i] * k:.4f}",
                f"{self.values[i] * k:.4f}",
                f"{(self.values[i] - self.nominal[i]) * k:+.4f}",
                "" if std is None else f"{std * k:.3g}",
            )
            rows.append("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + "</tr>")
        head = "".join(f"<th>{h}</th>" for h in ("parameter", "unit", "nominal", "identified", "change", "std"))
        shown = rows[:60] + ([f"<tr><td colspan=6>... {len(rows) - 60} more</td></tr>"] if len(rows) > 60 else [])
        return f"<pre>{html.escape(self.summary())}</pre><table><tr>{head}</tr>" + "".join(shown) + "</table>"

    def to_dict(self) -> dict:
        """The result JSON's body (DESIGN): parameters, RMS, statistics, identifiability, solver, ...

        Numbers in SI units (m, rad); undefined numbers are NaN here and ``null`` in the file
        (:func:`pincal.calibration.result_file.result_json`).
        """
        ident = self.identifiability
        return {
            "robot": self.model.robot.name,
            "preset": self.parameters.name,
            "frame": self.model.robot.frame,
            "parameters": self._parameters_dict(),
            "rms": self._rms_dict(),
            "statistics": self._statistics_dict(),
            "identifiability": {
                "n_free": len(ident.names),
                "rank": ident.rank,
                "condition_number": _finite(ident.condition_number),
                "dependent_groups": [list(g) for g in ident.groups],
                "fixed": [n for n in ident.fixed if n not in self.released],
                "released": list(self.released),
                "singular_values": [float(s) for s in ident.singular_values],
                "observability": {"O1": ident.O1, "O3": ident.O3, "O4": ident.O4},
                "rtol": ident.rtol,
                "names": list(ident.names),
                "identifiable": list(ident.identifiable),
                "subset_singular_values": [float(s) for s in ident.subset_singular_values],
            },
            "uncertainty": self._uncertainty_dict(),
            "solver": {
                "method": self.solver.method,
                "iterations": self.solver.iterations,
                "evaluations": self.solver.evaluations,
                "converged": self.solver.converged,
                "status": self.solver.status,
                "seconds": self.solver.seconds,
                "cost": self.solver.cost,
            },
            "regularization": self._regularization_dict(),
            "length_m_per_rad": self.model.length,
            "base": base_values(self.base_pose()),
            "warnings": list(self.warnings),
            "concerns": list(self.concerns()),
            "blocks": [asdict(b) for b in self.blocks],
            "excitation": None if self.excitation is None else self.excitation.to_dict(),
            "outliers": None if self.outliers is None else self.outliers.to_dict(),
            "noise": None if self.noise is None else self.noise.to_dict(),
            **self._compliance_dict(),
        }

    def _compliance_dict(self) -> dict:
        """The compliance model's definition, with a compliance result (what its values mean)."""
        from pincal.model.presets import COMPLIANCE_MODEL

        return (
            {"compliance_model": COMPLIANCE_MODEL} if any(p.kind.value == "compliance" for p in self.parameters) else {}
        )

    def std_note(self, name: str) -> str:
        """Why parameter ``name`` has no standard deviation ('' when it has one)."""
        p = self.parameters[name]
        if name in self.std:
            return ""
        if not p.free:
            return "fixed"
        if name in self.released:
            return "released: dependent group, no individual std"
        if name not in self.identifiability.identifiable:
            return "not identifiable: dependent group"
        if name in self.rigid:
            return "rigid: compliance 0, its lower bound"
        if name in self.at_bound:
            return "at a bound"
        groups = [g for g in self.identifiability.groups if g[0] in self.released and name in g]
        return "member of a released dependent group" if groups else "no std"

    def _parameters_dict(self) -> dict:
        ident = self.identifiability
        out = {}
        for i, p in enumerate(self.parameters):
            out[p.name] = {
                "nominal": float(self.nominal[i]),
                "value": float(self.values[i]),
                "std": _finite(self.std.get(p.name)),
                "unit": p.unit,
                "free": p.free,
                "identifiable": p.name in ident.identifiable,
                "at_bound": p.name in self.at_bound,
                "rigid": p.name in self.rigid,
                "kind": p.kind.value,
                "owner": p.owner,
                "lower": _finite(p.lower),
                "upper": _finite(p.upper),
                "std_note": self.std_note(p.name),
            }
        return out

    def error_sets(self) -> list[tuple[str, tuple[ErrorStats, ErrorStats]]]:
        """``[(name, (before, after))]``: the identification set, then the verification set if any."""
        sets = [("identification", self.identification)]
        if self.verification is not None:
            sets.append(("verification", self.verification))
        return sets

    def _rms_dict(self) -> dict:
        return {
            name: {
                "before": {"translation_m": b.rms_translation, "rotation_rad": b.rms_rotation},
                "after": {"translation_m": a.rms_translation, "rotation_rad": a.rms_rotation},
                "poses": a.poses,
            }
            for name, (b, a) in self.error_sets()
        }

    def _statistics_dict(self) -> dict:
        return {name: {"before": b.to_dict(), "after": a.to_dict()} for name, (b, a) in self.error_sets()}

    def per_pose(self, labels: dict[str, tuple[str, ...]] | None = None) -> dict:
        """Per-pose residuals per axis of each set, before and after (``labels``: set name -> pose labels)."""
        out = {}
        for name, (b, a) in self.error_sets():
            out[name] = {
                "labels": list((labels or {}).get(name, ())) or None,
                "before": b.per_pose(),
                "after": a.per_pose(),
            }
        return out

    def _rows_whitened(self) -> bool:
        """Whether the measurement rows were divided by their noise (then ``sigma`` has no unit)."""
        return self.noise is not None and self.noise.whitened

    def _sigma(self, sigma: float) -> dict:
        """``sigma_m`` for rows in metres, ``sigma_whitened`` (about 1 when the noise model holds) otherwise."""
        if self._rows_whitened():
            return {"sigma_m": None, "sigma_whitened": _finite(sigma)}
        return {"sigma_m": _finite(sigma)}

    def _uncertainty_dict(self) -> dict:
        unc = self.uncertainty
        return {
            **self._sigma(unc.sigma),
            "dof": unc.dof,
            "names": list(unc.names),
            "correlation": [[_finite(float(c)) for c in row] for row in unc.correlation],
            "high_correlations": [[a, b, c] for a, b, c in unc.high_pairs],
            "covariance": [[_finite(float(c)) for c in row] for row in unc.covariance],
        }

    def _regularization_dict(self) -> dict:
        w = self.workspace_prior
        if w is None:
            return {"kind": "none"}
        return {
            "kind": "workspace",
            "kappa_m2": w.kappa,
            **self._sigma(w.sigma),
            "prior_rms_m": w.prior_rms,
            "effective_parameters": w.effective_parameters,
            "log_evidence": w.log_evidence,
            "parameters": list(w.names),
            "excitation_ratio": [float(x) for x in w.excitation],
            "shrink_factor": [float(x) for x in w.shrink],
            "samples": w.samples,
            "source": w.source,
            "seed": w.seed if w.source == "joint limits" else None,
            "rows": w.rows.tolist(),
            "scale": w.scale.tolist(),
            "linear_estimate": w.linear_estimate.tolist(),
        }


def _stored_sigma(d: dict) -> float:
    """``sigma_m``, or ``sigma_whitened`` for whitened rows (NaN when neither is stored)."""
    value = d.get("sigma_m")
    value = d.get("sigma_whitened") if value is None else value
    return float("nan") if value is None else float(value)


def result_from_dict(doc: dict, model: CalibrationModel) -> CalibrationResult:
    """The :class:`CalibrationResult` a result JSON describes, on ``model`` (rebuilt from the file).

    The inverse of :meth:`CalibrationResult.to_dict`: the same parameters, statistics (from the
    per-pose residuals), identifiability, uncertainty, solver outcome, notes, workspace prior and
    blocks. Raises KeyError, TypeError or ValueError on a document of another shape (the reader
    turns them into one line naming the file).
    """
    ps = model.parameters
    params = doc["parameters"]
    nominal = np.array([params[n]["nominal"] for n in ps.names], dtype=float)
    values = np.array([params[n]["value"] for n in ps.names], dtype=float)
    std = {n: float(params[n]["std"]) for n in ps.names if params[n].get("std") is not None}
    at_bound = tuple(n for n in ps.names if params[n].get("at_bound"))
    per_pose = doc.get("per_pose") or {}
    sets = {
        k: (ErrorStats.from_per_pose(v["before"]), ErrorStats.from_per_pose(v["after"])) for k, v in per_pose.items()
    }
    return CalibrationResult(
        model=model,
        nominal=nominal,
        values=values,
        std=std,
        at_bound=at_bound,
        identifiability=_identifiability(doc["identifiability"], ps),
        uncertainty=_uncertainty(doc.get("uncertainty") or {}, std),
        solver=_solver(doc["solver"], values, ps, doc["identifiability"]),
        identification=sets["identification"],
        verification=sets.get("verification"),
        warnings=tuple(doc.get("warnings", ())),
        released=tuple(doc["identifiability"].get("released", ())),
        workspace_prior=_prior(doc.get("regularization") or {}),
        blocks=tuple(BlockStats(**b) for b in doc.get("blocks", ())),
        excitation=_excitation(doc.get("excitation")),
        outliers=_outliers(doc.get("outliers")),
        noise=_noise(doc.get("noise")),
    )


def _array(values: object) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in values], dtype=float)  # type: ignore[attr-defined]


def _identifiability(d: dict, ps: ParameterSet) -> Identifiability:
    names = tuple(d.get("names") or ps.free_names)
    fixed = tuple(d.get("fixed", ())) + tuple(d.get("released", ()))
    obs = d.get("observability") or {}
    return Identifiability(
        names=names,
        singular_values=_array(d.get("singular_values", ())),
        rank=int(d["rank"]),
        identifiable=tuple(d.get("identifiable") or [n for n in names if n not in fixed]),
        fixed=fixed,
        groups=tuple(tuple(g) for g in d.get("dependent_groups", ())),
        condition_number=float("nan") if d.get("condition_number") is None else float(d["condition_number"]),
        O1=float(obs.get("O1") or "nan"),
        O3=float(obs.get("O3") or "nan"),
        O4=float(obs.get("O4") or "nan"),
        rtol=float(d.get("rtol", 1e-8)),
        subset_singular_values=_array(d.get("subset_singular_values", ())),
    )


def _uncertainty(d: dict, std: dict[str, float]) -> Uncertainty:
    names = tuple(d.get("names", ()))
    n = len(names)
    corr = np.array([_array(r) for r in d.get("correlation", ())]).reshape(n, n)
    cov = np.array([_array(r) for r in d.get("covariance", ())]).reshape(-1, n) if d.get("covariance") else None
    s = np.array([std.get(k, np.nan) for k in names])
    return Uncertainty(
        names=names,
        std=s,
        covariance=cov if cov is not None and cov.shape == (n, n) else corr * np.outer(s, s),
        correlation=corr,
        sigma=_stored_sigma(d),
        dof=int(d.get("dof", 0)),
        high_pairs=tuple((a, b, float(c)) for a, b, c in d.get("high_correlations", ())),
    )


def _solver(d: dict, values: np.ndarray, ps: ParameterSet, ident: dict) -> SolverResult:
    keep = [ps.index(n) for n in ident.get("identifiable") or ps.free_names if n in ps.names]
    return SolverResult(
        x=values[keep],
        cost=float("nan") if d.get("cost") is None else float(d["cost"]),
        iterations=int(d["iterations"]),
        evaluations=int(d.get("evaluations", 0)),
        converged=bool(d["converged"]),
        status=str(d.get("status", "")),
        seconds=float(d.get("seconds") or 0.0),
        method=str(d.get("method", "")),
    )


def _prior(d: dict) -> WorkspacePrior | None:
    if d.get("kind") != "workspace":
        return None
    from pincal.calibration.workspace_prior import WorkspacePrior

    return WorkspacePrior(
        names=tuple(d["parameters"]),
        kappa=float(d["kappa_m2"]),
        sigma=_stored_sigma(d),
        prior_rms=float(d["prior_rms_m"]),
        effective_parameters=float(d["effective_parameters"]),
        excitation=_array(d.get("excitation_ratio", ())),
        rows=np.array(d.get("rows", []), dtype=float),
        scale=_array(d.get("scale", ())),
        samples=int(d["samples"]),
        seed=int(d.get("seed") or 0),
        linear_estimate=_array(d.get("linear_estimate", ())),
        log_evidence=float(d.get("log_evidence") or "nan"),
        source=str(d.get("source", "joint limits")),
        shrink=_array(d.get("shrink_factor", ())),
    )


def _finite(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _excitation(data: object) -> Excitation | None:
    if not isinstance(data, dict):
        return None
    from pincal.calibration.excitation import Excitation

    return Excitation.from_dict(data)


def _noise(data: object) -> NoiseCheck | None:
    if not isinstance(data, dict):
        return None
    from pincal.calibration.noise_check import NoiseCheck

    return NoiseCheck.from_dict(data)


def _outliers(data: object) -> Outliers | None:
    if not isinstance(data, dict):
        return None
    from pincal.calibration.outliers import Outliers

    return Outliers.from_dict(data)
