"""``--preset auto``: the model of a new robot chosen by the identification data alone.

Candidates, simplest first (:data:`CANDIDATES`): ``registration`` (base and tool only),
``offsets`` (plus a zero offset per joint), ``placements`` with the workspace prior (a 6-D
correction of every joint placement, shrunk by the empirical-Bayes prior of
:mod:`pincal.calibration.workspace_prior`) and ``compliance`` with it (the placements and each
joint's deflection under gravity, the compliances under a flat prior; a robot whose URDF has no
inertias gains nothing from it, and the rule below then keeps the simpler placements).

Rule (K-fold cross-validation on the identification configurations, K = 5, folds seeded):

1. each candidate is calibrated on K-1 folds and scores the held-out fold; a pose's score is
   its weighted squared residual ``e = |p_meas - p_pred|^2 + L^2 |log3(R_pred^T R_meas)|^2``
   [m^2] (the fit's own weighting, ``docs/notation.md``). When a pose set carries its noise
   (covariance columns, or a noise model), every observation is scored by its log predictive
   density under the fold's fit: its rows ``r`` whitened as the fit weighs them (each pose by
   its own covariance, another kind's observation by its noise), and
   ``e = r^T S^-1 r + log det S`` with ``S = s^2 I + J Sigma J^T`` the predictive covariance
   (the fit's residual scale ``s`` and its parameters' covariance ``Sigma``, ``J`` the rows'
   Jacobian). The noise alone would let one very precise pose decide the comparison: held out,
   its error is the fit's parameter uncertainty, which ``S`` carries;
2. the candidate with the lowest mean score is the best; the *simplest* candidate whose mean
   excess over the best, pose by pose (paired), is within one standard error of that excess is
   chosen (the one-standard-error rule: a richer model must beat a simpler one by more than the
   noise of the comparison).

The verification poses are never looked at. The comparison is reported (console, result JSON
``preset_choice``, report).

Large sets are compared on a seeded subsample of :data:`CV_CONFIGURATIONS` configurations (the
same number from each measurement, in proportion): the cross-validation costs some twenty fits,
and on a million poses the candidates' held-out errors are as well determined by a few hundred
configurations as by all of them, while the comparison would otherwise cost twenty times the
calibration it chooses. Sets up to that size are compared on every configuration, as before.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np

from pincal.calibration.identify import calibrate, errors
from pincal.calibration.setup import MeasurementSetup, verification_blocks
from pincal.estimation.options import SolverOptions, WorkspaceOptions
from pincal.exceptions import DataError, PincalError
from pincal.geometry.linalg import one_blas_thread
from pincal.io.display import html_repr, short_repr
from pincal.io.progress import progress
from pincal.kinds.pose_block import PoseBlock
from pincal.kinds.pose_set import PoseSet
from pincal.kinds.registration import shared_registrations

log = logging.getLogger(__name__)

#: The candidate models, simplest first: (preset, with the workspace prior).
CANDIDATES = (("registration", False), ("offsets", False), ("placements", True), ("compliance", True))
#: Folds of the cross-validation.
FOLDS = 5
#: Most configurations compared (larger sets: a seeded subsample of this many, module docstring).
CV_CONFIGURATIONS = 600
#: A candidate's error when it fits the whole set but not one of its training folds.
FOLD_FAILED = "a training fold could not be fitted"
#: Above this share of a paired comparison in one observation, the choice is said to rest on it.
DOMINANT = 0.5


@dataclass(frozen=True)
class Candidate:
    """One candidate model and its cross-validated score.

    Attributes:
        preset: Preset name.
        regularize: ``none`` or ``workspace``.
        free: Free parameters.
        cv_rms: RMS of the weighted held-out residual, ``sqrt(mean e)`` [m; dimensionless when the
            comparison is whitened] (NaN if not scored).
        cv_translation: RMS held-out translation error [m].
        cv_rotation: RMS held-out rotation error [rad], None for points.
        excess: Mean excess of ``e`` over the best candidate's [m^2, or dimensionless].
        excess_se: Standard error of that excess [m^2, or dimensionless].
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
        poses: Identification configurations scored.
        subsample_of: The identification configurations when ``poses`` are a subsample of them, else None.
        whitened: Whether the held-out residuals were scored whitened by their noise (module
            docstring, rule 1) instead of in metres.
        left_out: Candidates not compared (``compliance`` when the outputs hold geometry only).
    """

    __repr__ = short_repr
    _repr_html_ = html_repr

    candidates: tuple[Candidate, ...]
    chosen: str
    regularize: str
    folds: int
    poses: int
    subsample_of: int | None = None
    whitened: bool = False
    left_out: tuple[str, ...] = ()

    @property
    def cross_validated(self) -> bool:
        """Whether a candidate was scored (else the simplest that fits was taken: too few configurations)."""
        return any(not c.error for c in self.candidates)

    def rows(self) -> list[list[str]]:
        """Cells of the comparison: model, free, held-out translation [mm], rotation [mrad], weighted [mm], chosen."""
        out = []
        for c in self.candidates:
            chosen = "yes" if (c.preset, c.regularize) == (self.chosen, self.regularize) else ""
            if c.error:
                out.append([c.label, str(c.free), f" not scored: {c.error}", "", "", ""])
                continue
            rot = "-" if c.cv_rotation is None else f"{c.cv_rotation * 1e3:.3f}"
            weighted = f"{c.cv_rms:.3f}" if self.whitened else f"{c.cv_rms * 1e3:.3f}"
            out.append([c.label, str(c.free), f"{c.cv_translation * 1e3:.3f}", rot, weighted, chosen])
        return out

    def summary(self) -> str:
        """The comparison as a small table (mm, mrad)."""
        which = f"{self.poses} of the {self.subsample_of}" if self.subsample_of else f"the {self.poses}"
        lines = [
            f"--preset auto: {self.folds}-fold cross-validation on {which} identification configurations "
            "(held-out RMS; the simplest model within one standard error of the best is chosen)"
        ]
        if self.whitened:
            lines[0] += "; scored whitened by each observation's noise"
        weighted = "whitened [-]" if self.whitened else "weighted [mm]"
        lines.append(f"  {'model':34s}{'free':>6s}{'CV [mm]':>10s}{'CV [mrad]':>11s}{weighted:>15s}")
        for label, free, trans, rot, weighted, chosen in self.rows():
            mark = "  <- chosen" if chosen else ""
            lines.append(f"  {label:34s}{free:>6s}{trans:>10s}{rot:>11s}{weighted:>15s}{mark}")
        if self.left_out:
            lines.append(f"  ({', '.join(self.left_out)} left out: --urdf and --delta hold geometry only)")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """JSON-ready data (SI units)."""
        return {
            "rule": "K-fold cross-validation on the identification configurations; simplest candidate within one "
            "standard error (paired) of the best",
            "folds": self.folds,
            "poses": self.poses,
            "subsample_of": self.subsample_of,
            "score": "whitened" if self.whitened else "metres",
            "left_out": list(self.left_out),
            "chosen": self.chosen,
            "regularize": self.regularize,
            "candidates": [
                {
                    "preset": c.preset,
                    "regularize": c.regularize,
                    "free": c.free,
                    "cv_rms_weighted_m": None if self.whitened else c.cv_rms,
                    "cv_rms_whitened": c.cv_rms if self.whitened else None,
                    "cv_translation_m": c.cv_translation,
                    "cv_rotation_rad": c.cv_rotation,
                    "excess_m2" if not self.whitened else "excess": c.excess,
                    "excess_se_m2" if not self.whitened else "excess_se": c.excess_se,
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
        for name in (
            "pincal.calibration.identify",
            "pincal.calibration.pipeline",
            "pincal.calibration.setup",
            "pincal.kinds.registration",
            "pincal.model.presets",
        )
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


def _observations_of(m: Any, configurations: np.ndarray) -> np.ndarray:
    """Indices of the observations of ``configurations`` (in file order)."""
    if isinstance(m, PoseSet):
        return np.sort(configurations)
    return np.flatnonzero(np.isin(m.config, configurations))


class HeldOut(NamedTuple):
    """Per observation, held out (:func:`held_out_scores`).

    Attributes:
        score: What the comparison reads: the weighted squared error [m^2], or with whitened
            rows the negative log predictive density (module docstring, rule 1; up to a constant).
        translation: Translation errors [m].
        rotation: Rotation errors [rad], or None.
        standardized: With whitened rows, ``r^T S^-1 r``; else None.
        whitened: With whitened rows, ``r^T r``: its mean per row is about 1 when the model and
            the noise model hold (what the comparison shows people); else None.
    """

    score: np.ndarray
    translation: np.ndarray
    rotation: np.ndarray | None
    standardized: np.ndarray | None = None
    whitened: np.ndarray | None = None


def held_out_scores(
    build: Callable[[list[Any]], MeasurementSetup],
    measurements: Sequence[Any],
    workspace: WorkspaceOptions | None,
    solver: SolverOptions | None,
    folds: int = FOLDS,
    bar: Any = None,
) -> HeldOut:
    """Per observation, held out: its score, translation [m] and rotation [rad] errors (:class:`HeldOut`).

    Each measurement's configurations are cut into the same number of folds; fold ``k`` of every
    measurement is held out together. ``build`` makes the setup from the training folds alone:
    the nominal base, tool and nuisance objects are fitted on them, so that a prior centred on
    the nominal values never sees a held-out observation. A pose is scored by its translation
    and ``L`` times its rotation error, another kind's observation by its error in metres (or,
    when :func:`scored_whitened`, every observation by its whitened squared residual); the
    arrays are the measurements' observations one after the other, in file order.
    """
    whitened = scored_whitened(measurements)
    splits = [fold_indices(m.configurations, folds) for m in measurements]
    n_folds = min(len(f) for f in splits)
    score = [np.zeros(len(m)) for m in measurements]
    standard = [np.zeros(len(m)) for m in measurements]
    plain = [np.zeros(len(m)) for m in measurements]
    trans = [np.zeros(len(m)) for m in measurements]
    rot = [np.zeros(len(m)) if isinstance(m, PoseSet) and not m.position_only else None for m in measurements]
    with _quiet_calibrations():
        for k in range(n_folds):
            every = [np.arange(m.configurations) for m in measurements]
            train = [
                m.of_configurations(np.setdiff1d(a, f[k])) for m, a, f in zip(measurements, every, splits, strict=True)
            ]
            setup = build(train)
            data: Any = (
                setup.blocks[0] if len(setup.blocks) == 1 and isinstance(train[0], PoseSet) else list(setup.blocks)
            )
            fit = calibrate(setup.model, data, solver=solver, workspace=workspace, excitation_notes=False)
            if bar is not None:
                bar.update(1)
            for i, (m, f) in enumerate(zip(measurements, splits, strict=True)):
                held, rows = m.of_configurations(f[k]), _observations_of(m, f[k])
                if whitened:
                    score[i][rows], standard[i][rows], plain[i][rows] = _predictive_scores(setup, i, held, fit)
                if isinstance(held, PoseSet):
                    e = errors(setup.model, fit.values, held)
                    trans[i][rows] = e.translation
                    r = rot[i]
                    if r is not None and e.rotation is not None:
                        r[rows] = e.rotation
                    if not whitened:
                        score[i][rows] = e.translation**2
                        if r is not None and e.rotation is not None:
                            score[i][rows] += (setup.model.length * e.rotation) ** 2
                else:
                    (block,) = verification_blocks(setup.model, [held])
                    metric = block.error_stats(fit.values).translation
                    trans[i][rows] = metric
                    if not whitened:
                        score[i][rows] = metric**2
    rotation = None if any(r is None for r in rot) else np.concatenate([r for r in rot if r is not None])
    if not whitened:
        return HeldOut(np.concatenate(score), np.concatenate(trans), rotation)
    return HeldOut(
        np.concatenate(score), np.concatenate(trans), rotation, np.concatenate(standard), np.concatenate(plain)
    )


def scored_whitened(measurements: Sequence[Any]) -> bool:
    """Whether the comparison scores whitened residuals: a pose set carries its noise (covariances)."""
    return any(isinstance(m, PoseSet) and m.covariance is not None for m in measurements)


def _predictive_scores(
    setup: MeasurementSetup, i: int, held: Any, fit: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each held-out observation's ``r^T S^-1 r + log det S``, ``r^T S^-1 r`` and ``r^T r`` (module docstring, rule 1).

    ``r`` are its rows as the fit weighs measurement ``i``'s: a pose whitened by its own
    covariance (or divided by the noise its set has in the fit), an observation of another kind by
    its kind's noise. ``S = s^2 I + J Sigma J^T`` over the parameters the fit gives a covariance.
    """
    model = setup.model
    if isinstance(held, PoseSet):
        block: Any = PoseBlock(model, held.reordered(model.robot.joint_names), sigma=setup.blocks[i].sigma)
    else:
        (block,) = verification_blocks(model, [held])
    unc = fit.uncertainty
    cols = np.array([model.parameters.index(n) for n in unc.names], dtype=int)
    rows = block.evaluate(fit.values, cols, jacobian=cols.size > 0)
    n = len(held)
    r = np.asarray(rows.residual, dtype=float).reshape(n, -1)
    k = r.shape[1]
    s2 = float(unc.sigma) ** 2 if np.isfinite(unc.sigma) and unc.sigma > 0 else 1.0
    S = np.broadcast_to(s2 * np.eye(k), (n, k, k)).copy()
    if cols.size:
        J = np.asarray(rows.jacobian, dtype=float).reshape(n, k, cols.size)
        S += J @ np.asarray(unc.covariance, dtype=float)[None] @ np.transpose(J, (0, 2, 1))
    L = np.linalg.cholesky(S)
    z = np.linalg.solve(L, r[..., None])[..., 0]
    standardized = np.einsum("ij,ij->i", z, z)
    logdet = 2.0 * np.log(np.diagonal(L, axis1=1, axis2=2)).sum(axis=1)
    return standardized + logdet, standardized, np.einsum("ij,ij->i", r, r)


def _unscored(
    scored: Sequence[tuple[Candidate, np.ndarray | None]],
    errors: Sequence[PincalError],
    data: list[Any],
    candidates: Sequence[tuple[str, bool]],
) -> PresetChoice:
    """No candidate could be cross-validated: the simplest that fits the whole set, said; or the error."""
    fits = [c for c, _ in scored if c.error.startswith(FOLD_FAILED)]
    if not fits:
        if all(isinstance(e, DataError) for e in errors) and len({str(e) for e in errors}) == 1:
            raise errors[0]  # the data, not a candidate, are at fault: said as is
        raise PincalError(f"--preset auto: no candidate model could be fitted ({scored[0][0].error})")
    n = sum(m.configurations for m in data)
    chosen = fits[0]
    log.warning(
        "--preset auto: %d configurations are too few to compare the models by cross-validation (no candidate "
        "could be fitted on a training fold): %s, the simplest model that fits them all, is used; measure more "
        "configurations, or choose with --preset",
        n,
        chosen.label,
    )
    return PresetChoice(
        tuple(c for c, _ in scored),
        chosen.preset,
        chosen.regularize,
        min(FOLDS, min(m.configurations for m in data)),
        n,
        None,
        scored_whitened(data),
        tuple(c[0] for c in CANDIDATES if c not in candidates),
    )


def subsample(measurements: list[Any], most: int | None = None, seed: int = 0) -> list[Any]:
    """The measurements, or a seeded subsample of their configurations when they have more than ``most``.

    Each measurement keeps ``round(most * its share)`` configurations (at least one), drawn
    without replacement and kept in file order. ``most`` defaults to :data:`CV_CONFIGURATIONS`.
    """
    most = CV_CONFIGURATIONS if most is None else most
    total = sum(m.configurations for m in measurements)
    if total <= most:
        return measurements
    rng = np.random.default_rng(seed)
    out = []
    for m in measurements:
        k = max(1, round(most * m.configurations / total))
        out.append(m.of_configurations(np.sort(rng.choice(m.configurations, size=k, replace=False))))
    log.info(
        "--preset auto: comparing the candidates on %d of the %d configurations",
        sum(m.configurations for m in out),
        total,
    )
    return out


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a**2)))


def _score_candidates(
    build: Callable[[str, list[Any]], MeasurementSetup],
    data: list[Any],
    workspace: WorkspaceOptions | None,
    solver: SolverOptions | None,
    folds: int,
    bar: Any,
    candidates: Sequence[tuple[str, bool]] = CANDIDATES,
) -> tuple[list[tuple[Candidate, np.ndarray | None]], list[PincalError]]:
    """Each candidate's cross-validated scores (None where it could not be fitted: its error); ``bar`` counts fits.

    A candidate that fits the whole set but not a training fold keeps its number of free
    parameters, and its error says it was a fold's (:func:`_choose` falls back on it).
    """
    scored: list[tuple[Candidate, np.ndarray | None]] = []
    errors: list[PincalError] = []
    whitened = scored_whitened(data)
    for preset, prior in candidates:
        regularize = "workspace" if prior else "none"
        options = (workspace or WorkspaceOptions()) if prior else None
        free, rows = 0, 0
        try:
            with _quiet_calibrations():
                setup = build(preset, data)
            free, rows = len(setup.model.parameters.free_names), sum(b.rows for b in setup.blocks)
            held = held_out_scores(functools.partial(build, preset), data, options, solver, folds, bar)
        except PincalError as exc:
            why = f"{FOLD_FAILED}: {exc}" if free else str(exc)
            scored.append((Candidate(preset, regularize, free, math.nan, math.nan, None, error=why), None))
            errors.append(exc)
            continue
        # whitened: the standardized rows, per row: about 1 when the model and the noise model hold
        if whitened and held.whitened is not None and rows:
            cv = float(np.sqrt(held.whitened.sum() / rows))
        else:
            cv = float(np.sqrt(held.score.mean()))
        t, r = held.translation, held.rotation
        cand = Candidate(preset, regularize, free, cv, _rms(t), None if r is None else _rms(r))
        scored.append((cand, held.score))
    return scored, errors


def _dominated(scored: Sequence[tuple[Candidate, np.ndarray | None]], best: np.ndarray) -> tuple[float, int]:
    """The largest share one observation has of a candidate's paired difference to the best, and which."""
    share, where = 0.0, -1
    for _, sc in scored:
        if sc is None:
            continue
        d = np.abs(sc - best)
        total = float(d.sum())
        if total > 0 and float(d.max()) / total > share:
            share, where = float(d.max()) / total, int(np.argmax(d))
    return share, where


def _observation_name(data: Sequence[Any], index: int) -> str:
    """``pose w007 of ident.csv``: the ``index``-th observation of the measurements, one after the other."""
    for m in data:
        if index < len(m):
            label = m.labels[index] if isinstance(m, PoseSet) else f"observation {index + 1}"
            return f"{'pose ' if isinstance(m, PoseSet) else ''}{label} of {m.source or 'the measurements'}"
        index -= len(m)
    return "an observation"


def choose_preset(
    build: Callable[[str, list[Any]], MeasurementSetup],
    measurements: Any,
    workspace: WorkspaceOptions | None = None,
    solver: SolverOptions | None = None,
    folds: int = FOLDS,
    geometry_only: bool = False,
) -> PresetChoice:
    """Compare :data:`CANDIDATES` by cross-validation on the identification data and choose one (module docstring).

    Args:
        build: ``(preset name, measurements) ->`` its calibration setup, nominal base, tool and
            nuisance fitted on those measurements.
        measurements: The identification measurements (a pose set, or a list of any kinds).
        workspace: Options of the placements candidate's workspace prior (default options).
        solver: Solver options.
        folds: Folds.
        geometry_only: Leave ``compliance`` out (the outputs asked for, a URDF, hold geometry only).
    """
    full = list(measurements) if isinstance(measurements, (list, tuple)) else [measurements]
    data = subsample(full)
    # twenty small fits: OpenBLAS's second thread only slows their products down on 2 shared
    # cores (600 UR5 poses: 1.9 s against 3.4-4.8 s, the same choice and values to the bit);
    # the candidates register the same base and tool onto each training fold: computed once
    with one_blas_thread(), shared_registrations():
        return _choose(build, full, data, workspace, solver, folds, geometry_only)


def _choose(
    build: Callable[[str, list[Any]], MeasurementSetup],
    full: list[Any],
    data: list[Any],
    workspace: WorkspaceOptions | None,
    solver: SolverOptions | None,
    folds: int,
    geometry_only: bool = False,
) -> PresetChoice:
    candidates = [c for c in CANDIDATES if not (geometry_only and c[0] == "compliance")]
    with progress("--preset auto: cross-validation", len(candidates) * folds, "fit") as bar:
        scored, errors = _score_candidates(build, data, workspace, solver, folds, bar, candidates)
    valid: list[tuple[Candidate, np.ndarray]] = [(c, sc) for c, sc in scored if sc is not None]
    if not valid:
        return _unscored(scored, errors, data, candidates)
    best = min(valid, key=lambda cs: float(cs[1].mean()))[1]
    share, where = _dominated(scored, best)
    if scored_whitened(data) and share > DOMINANT:
        log.warning(
            "--preset auto: %s weighs %.0f %% of a comparison of the candidates (whitened by its stated noise, "
            "it outweighs the other observations together); the choice rests on it: check its covariance, or "
            "choose with --preset",
            _observation_name(data, where),
            100 * share,
        )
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
    log.debug("preset chosen by the data: %s", chosen.label)  # (the calibration's own line names it)
    n, total = sum(m.configurations for m in data), sum(m.configurations for m in full)
    return PresetChoice(
        tuple(out),
        chosen.preset,
        chosen.regularize,
        min(folds, min(m.configurations for m in data)),
        n,
        total if total > n else None,
        scored_whitened(data),
        tuple(c[0] for c in CANDIDATES if c not in candidates),
    )
