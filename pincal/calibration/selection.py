"""``--preset auto``: the model of a new robot chosen by the identification data alone.

Candidates, simplest first (:data:`CANDIDATES`): ``registration`` (base and tool only),
``offsets`` (plus a zero offset per joint) and ``placements`` with the workspace prior (a 6-D
correction of every joint placement, shrunk by the empirical-Bayes prior of
:mod:`pincal.calibration.workspace_prior`).

Rule (K-fold cross-validation on the identification poses, K = 5, folds seeded):

1. each candidate is calibrated on K-1 folds and scores the held-out fold; a pose's score is
   its weighted squared residual ``e = |p_meas - p_pred|^2 + L^2 |log3(R_pred^T R_meas)|^2``
   [m^2] (the fit's own weighting, ``docs/notation.md``);
2. the candidate with the lowest mean score is the best; the *simplest* candidate whose mean
   excess over the best, pose by pose (paired), is within one standard error of that excess is
   chosen (the one-standard-error rule: a richer model must beat a simpler one by more than the
   noise of the comparison).

The verification poses are never looked at. The comparison is reported (console, result JSON
``preset_choice``, report).
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace

import numpy as np

from pincal.calibration.identify import calibrate, errors
from pincal.estimation.options import SolverOptions, WorkspaceOptions
from pincal.exceptions import PincalError
from pincal.kinds.pose_set import PoseSet
from pincal.model.calibration_model import CalibrationModel

log = logging.getLogger(__name__)

#: The candidate models, simplest first: (preset, with the workspace prior).
CANDIDATES = (("registration", False), ("offsets", False), ("placements", True))
#: Folds of the cross-validation.
FOLDS = 5


@dataclass(frozen=True)
class Candidate:
    """One candidate model and its cross-validated score.

    Attributes:
        preset: Preset name.
        regularize: ``none`` or ``workspace``.
        free: Free parameters.
        cv_rms: RMS of the weighted held-out residual, ``sqrt(mean e)`` [m] (NaN if not scored).
        cv_translation: RMS held-out translation error [m].
        cv_rotation: RMS held-out rotation error [rad], None for points.
        excess: Mean excess of ``e`` over the best candidate's [m^2].
        excess_se: Standard error of that excess [m^2].
        error: Why the candidate could not be scored ('' when it was).
    """

    preset: str
    regularize: str
    free: int
    cv_rms: float
    cv_translation: float
    cv_rotation: float | None
    excess: float = 0.0
    excess_se: float = 0.0
    error: str = ""

    @property
    def label(self) -> str:
        """``placements + workspace prior`` style name."""
        return self.preset + (" + workspace prior" if self.regularize == "workspace" else "")


@dataclass(frozen=True)
class PresetChoice:
    """The comparison behind ``--preset auto``.

    Attributes:
        candidates: Every candidate, simplest first.
        chosen: The chosen preset.
        regularize: Its regularisation (``none`` or ``workspace``).
        folds: Folds of the cross-validation.
        poses: Identification poses scored.
    """

    candidates: tuple[Candidate, ...]
    chosen: str
    regularize: str
    folds: int
    poses: int

    def rows(self) -> list[list[str]]:
        """Cells of the comparison: model, free, held-out translation [mm], rotation [mrad], weighted [mm], chosen."""
        out = []
        for c in self.candidates:
            chosen = "yes" if (c.preset, c.regularize) == (self.chosen, self.regularize) else ""
            if c.error:
                out.append([c.label, str(c.free), f"not scored: {c.error}", "", "", ""])
                continue
            rot = "-" if c.cv_rotation is None else f"{c.cv_rotation * 1e3:.3f}"
            out.append([c.label, str(c.free), f"{c.cv_translation * 1e3:.3f}", rot, f"{c.cv_rms * 1e3:.3f}", chosen])
        return out

    def summary(self) -> str:
        """The comparison as a small table (mm, mrad)."""
        lines = [
            f"--preset auto: {self.folds}-fold cross-validation on the {self.poses} identification poses "
            "(held-out RMS; the simplest model within one standard error of the best is chosen)"
        ]
        lines.append(f"  {'model':34s}{'free':>6s}{'CV [mm]':>10s}{'CV [mrad]':>11s}{'weighted [mm]':>15s}")
        for label, free, trans, rot, weighted, chosen in self.rows():
            mark = "  <- chosen" if chosen else ""
            lines.append(f"  {label:34s}{free:>6s}{trans:>10s}{rot:>11s}{weighted:>15s}{mark}")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """JSON-ready data (SI units)."""
        return {
            "rule": "K-fold cross-validation on the identification poses; simplest candidate within one "
            "standard error (paired) of the best",
            "folds": self.folds,
            "poses": self.poses,
            "chosen": self.chosen,
            "regularize": self.regularize,
            "candidates": [
                {
                    "preset": c.preset,
                    "regularize": c.regularize,
                    "free": c.free,
                    "cv_rms_weighted_m": c.cv_rms,
                    "cv_translation_m": c.cv_translation,
                    "cv_rotation_rad": c.cv_rotation,
                    "excess_m2": c.excess,
                    "excess_se_m2": c.excess_se,
                    "error": c.error or None,
                }
                for c in self.candidates
            ],
        }


class _Quiet(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return record.levelno >= logging.ERROR


@contextlib.contextmanager
def _quiet_calibrations() -> Iterator[None]:
    """The candidates' and folds' notes (registration, fixed parameters, bound hits) are not the user's."""
    loggers = [
        logging.getLogger(name)
        for name in ("pincal.calibration.identify", "pincal.calibration.pipeline", "pincal.kinds.registration")
    ]
    quiet = _Quiet()
    for logger in loggers:
        logger.addFilter(quiet)
    try:
        yield
    finally:
        for logger in loggers:
            logger.removeFilter(quiet)


def fold_indices(n: int, folds: int, seed: int = 0) -> list[np.ndarray]:
    """``folds`` disjoint index sets covering ``range(n)`` (a seeded permutation, cut in order)."""
    perm = np.random.default_rng(seed).permutation(n)
    return [np.sort(f) for f in np.array_split(perm, min(folds, n))]


def held_out_scores(
    build: Callable[[PoseSet], CalibrationModel],
    poses: PoseSet,
    workspace: WorkspaceOptions | None,
    solver: SolverOptions | None,
    folds: int = FOLDS,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Per pose, held out: weighted squared residual [m^2], translation [m] and rotation [rad] errors.

    ``build`` makes the model from the training folds alone: the nominal base and tool are
    registered on them, so that a prior centred on the nominal values never sees a held-out pose.
    """
    n = len(poses)
    score, trans = np.zeros(n), np.zeros(n)
    rot = None if poses.position_only else np.zeros(n)
    with _quiet_calibrations():
        for test in fold_indices(n, folds):
            train = poses.subset(np.setdiff1d(np.arange(n), test))
            model = build(train)
            fit = calibrate(model, train, solver=solver, workspace=workspace)
            e = errors(model, fit.values, poses.subset(test))
            trans[test] = e.translation
            score[test] = e.translation**2
            if rot is not None and e.rotation is not None:
                rot[test] = e.rotation
                score[test] += (model.length * e.rotation) ** 2
    return score, trans, rot


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a**2)))


def choose_preset(
    build: Callable[[str, PoseSet], CalibrationModel],
    poses: PoseSet,
    workspace: WorkspaceOptions | None = None,
    solver: SolverOptions | None = None,
    folds: int = FOLDS,
) -> PresetChoice:
    """Compare :data:`CANDIDATES` by cross-validation on ``poses`` and choose one (module docstring).

    Args:
        build: ``(preset name, poses) ->`` its calibration model, nominal base and tool registered
            on those poses.
        poses: Identification poses.
        workspace: Options of the placements candidate's workspace prior (default options).
        solver: Solver options.
        folds: Folds.
    """
    scored: list[tuple[Candidate, np.ndarray | None]] = []
    for preset, prior in CANDIDATES:
        regularize = "workspace" if prior else "none"
        options = (workspace or WorkspaceOptions()) if prior else None
        try:
            with _quiet_calibrations():
                free = len(build(preset, poses).parameters.free_names)
            s, t, r = held_out_scores(functools.partial(build, preset), poses, options, solver, folds)
        except PincalError as exc:
            scored.append((Candidate(preset, regularize, 0, math.nan, math.nan, None, error=str(exc)), None))
            continue
        cand = Candidate(preset, regularize, free, float(np.sqrt(s.mean())), _rms(t), None if r is None else _rms(r))
        scored.append((cand, s))
    valid: list[tuple[Candidate, np.ndarray]] = [(c, sc) for c, sc in scored if sc is not None]
    if not valid:
        raise PincalError(f"--preset auto: no candidate model could be fitted ({scored[0][0].error})")
    best = min(valid, key=lambda cs: float(cs[1].mean()))[1]
    out, chosen = [], None
    for c, sc in scored:
        if sc is not None:
            d = sc - best
            se = float(d.std(ddof=1) / np.sqrt(d.size)) if d.size > 1 else 0.0
            c = replace(c, excess=float(d.mean()), excess_se=se)
            if chosen is None and c.excess <= c.excess_se:
                chosen = c
        out.append(c)
    assert chosen is not None  # the best itself has zero excess
    log.info("preset chosen by the data: %s", chosen.label)
    return PresetChoice(tuple(out), chosen.preset, chosen.regularize, min(folds, len(poses)), len(poses))
