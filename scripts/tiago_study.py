"""What each model choice gives on FIGAROH's TIAGo motion-capture data (training vs. validation).

For every variant: RMS of the point-1 error on the training postures (fit), a 6-fold
cross-validation RMS computed on the training postures alone (the only admissible basis for
choosing a variant), and the RMS on the validation postures (scoring only). Variants:

* model class: registration, offsets, placements;
* measurement: point 1 (position-only) or all four points (full pose of the hand);
* for placements: Gaussian priors (ridge) on the placement corrections, a stricter rank
  threshold (an identifiable subset), and the workspace prior (``workspace=WorkspaceOptions()``,
  :mod:`pincal.calibration.workspace_prior`), also in its variant with a flat prior on base and tool.

A second table compares the priors on the identifiable placements by their linearised evidence
(log marginal likelihood of the training data), hyper-parameters fitted by maximum evidence.

Usage::

    python scripts/tiago_study.py [--data ../shared/data/tiago] [--folds 6] [--seeds 0,1,2]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.optimize import minimize, minimize_scalar

from pincal.calibration.identify import calibrate, errors
from pincal.calibration.pipeline import robot_for_joints, run_calibration
from pincal.calibration.workspace_prior import log_evidence
from pincal.estimation.identifiability import scale_columns
from pincal.estimation.options import AnalysisOptions, PriorOptions, WorkspaceOptions
from pincal.kinds.pose_block import evaluate_poses
from pincal.kinds.pose_set import PoseSet
from pincal.measurement.mocap import read_mocap_csv, to_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.parameters import Kind, ParameterSet, Prior
from pincal.model.presets import make_preset
from pincal.model.robot import Robot, load_urdf

ROOT = Path(__file__).resolve().parents[1]
JOINTS = ["torso_lift_joint"] + [f"arm_{i}_joint" for i in range(1, 8)]


def fit(  # type: ignore[no-untyped-def]
    robot: Robot,
    preset: str,
    train: PoseSet,
    prior: tuple[float, float] | None = None,
    rtol: float = 1e-9,
    workspace: str | None = None,
):
    """Register, then calibrate ``preset`` (optional priors on placements, workspace prior)."""
    ps = make_preset(preset, robot, train.position_only)
    if prior is not None:
        st, sr = prior
        ps = ParameterSet(
            tuple(
                replace(p, prior=Prior(p.nominal, st if p.unit == "m" else sr)) if p.kind == Kind.PLACEMENT else p
                for p in ps
            ),
            ps.couplings,
            ps.name,
        )
    options = None if workspace is None else WorkspaceOptions(flat_nuisance=workspace == "flat base/tool")
    run = run_calibration(
        train,
        robot=robot,
        preset=ps,
        analysis=AnalysisOptions(rtol=rtol),
        priors=PriorOptions(1e-3),
        workspace=options,
    )
    return run.model, run.result


def cross_validation(robot: Robot, preset: str, train: PoseSet, folds: int, seeds: list[int], **kw) -> float:  # type: ignore[no-untyped-def]
    """K-fold RMS of the point-1 error, on the training postures only, pooled over fold seeds [m]."""
    idx = np.arange(len(train))
    err = []
    for seed in seeds:
        for part in np.array_split(np.random.default_rng(seed).permutation(idx), folds):
            model, res = fit(robot, preset, train.subset(np.setdiff1d(idx, part)), **kw)
            err.append(errors(model, res.values, train.subset(part)).translation)
    return float(np.sqrt(np.mean(np.concatenate(err) ** 2)))


def evidence_rows(robot: Robot, train: PoseSet, valid: PoseSet) -> list[tuple[str, str, float, float]]:
    """Priors on the identifiable placements compared by their (linearised) evidence.

    All priors act on the same scaled corrections ``dz`` of the identifiable parameters of the
    unregularised placements fit; hyper-parameters are fitted by marginal likelihood on the
    training data. Returns ``(prior, hyper-parameters, log evidence, validation RMS [m])``.
    """
    model, res = fit(robot, "placements", train)
    ps = model.parameters
    names = res.identifiability.identifiable
    cols = np.array([ps.index(n) for n in names])
    scale = scale_columns(ps, names, model.length)
    theta = np.array(res.values)
    ev = evaluate_poses(model, theta, train, kinematic=True, columns=cols)
    J = ev.jacobian * scale  # type: ignore[operator]
    sigma2 = float(ev.residual @ ev.residual) / (ev.residual.size - cols.size)
    A = J.T @ J
    dz = (theta[cols] - ps.nominal[cols]) / scale
    rot = np.array([ps[n].unit != "m" for n in names])
    rows = []
    _, wres = fit(robot, "placements", train, workspace="all")
    wp = wres.workspace_prior
    rows.append(
        ("workspace", f"kappa {wp.kappa:.3g} m^2", wp.log_evidence, errors(model, wres.values, valid).rms_translation)
    )

    def diagonal(st: float, sr: float) -> np.ndarray:
        return np.diag(np.where(rot, (sr * model.length) ** 2, st**2))

    opt = minimize(
        lambda x: -log_evidence(dz, sigma2, A, diagonal(*np.exp(x))), np.log([2e-3, 5e-3]), method="Nelder-Mead"
    )
    st, sr = np.exp(opt.x)
    grid = [(st, sr, "diagonal (max. evidence)")] + [
        (a, b, "diagonal") for a, b in ((1e-3, 5e-3), (2e-3, 5e-3), (2e-3, 2e-2), (5e-3, 5e-3))
    ]
    fixed = ps.with_free([n for n in ps.free_names if n not in names], False)
    for a, b, label in grid:
        pr = ParameterSet(
            tuple(
                replace(p, prior=Prior(p.nominal, a if p.unit == "m" else b)) if p.name in names else p for p in fixed
            ),
            fixed.couplings,
            fixed.name,
        )
        m = CalibrationModel(robot, pr)
        r = calibrate(m, train, priors=PriorOptions(float(np.sqrt(sigma2))))
        rows.append(
            (
                label,
                f"{a * 1e3:.2f} mm, {b * 1e3:.2f} mrad",
                log_evidence(dz, sigma2, A, diagonal(a, b)),
                errors(m, r.values, valid).rms_translation,
            )
        )
    iso = minimize_scalar(
        lambda x: -log_evidence(dz, sigma2, A, np.exp(x) * np.eye(dz.size)), bounds=(-30, 0), method="bounded"
    )
    rows.append(("isotropic (max. evidence)", f"{np.exp(0.5 * iso.x) * 1e3:.2f} mm (scaled)", -iso.fun, float("nan")))
    return rows


def main() -> int:
    """Print the study as a Markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "tiago")
    parser.add_argument("--folds", type=int, default=6)
    parser.add_argument("--seeds", default="0,1,2", help="fold assignments (pooled)")
    parser.add_argument("--quick", action="store_true", help="plain model classes on point 1 only (a smoke run)")
    args = parser.parse_args()
    seeds = [int(x) for x in args.seeds.split(",")]
    if not args.data.is_dir():
        print(f"TIAGo data not found at {args.data}")
        return 1
    robot = load_urdf(args.data / "tiago_48_schunk.urdf", frame="arm_7_link", name="tiago")
    robot = robot_for_joints(robot, tuple(JOINTS))
    tr_m = read_mocap_csv(args.data / "qualisys_2021-11-30_static_postures.csv")
    va_m = read_mocap_csv(args.data / "qualisys_2021-11-26_static_postures.csv")
    sets = {"point 1": (1,)} if args.quick else {"point 1": (1,), "4 points": (1, 2, 3, 4)}
    variants: list[tuple[str, dict]] = [("registration", {}), ("offsets", {}), ("placements", {})]
    if not args.quick:
        variants += [("placements", {"prior": (st, sr)}) for st in (1e-3, 2e-3, 5e-3) for sr in (5e-3, 2e-2)]
        variants += [("placements", {"rtol": rt}) for rt in (3e-3, 1e-2)]
        variants += [("offsets", {"workspace": "all"})]
        variants += [("placements", {"workspace": w}) for w in ("all", "flat base/tool")]
    print(f"| data | model | variant | free/rank | train [mm] | {args.folds}-fold CV on train [mm] | validation [mm] |")
    print("|---|---|---|---:|---:|---:|---:|")
    for label, points in sets.items():
        # every posture alike, as FIGAROH weights them (the export's marker_std_mm: section 8.3)
        train = to_pose_set(tr_m, points).reordered(robot.joint_names).with_covariance(None)
        valid = to_pose_set(va_m, points).reordered(robot.joint_names)
        for preset, kw in variants:
            model, res = fit(robot, preset, train, **kw)
            cv = cross_validation(robot, preset, train, args.folds, seeds, **kw)
            val = errors(model, res.values, valid).rms_translation
            desc = ", ".join(f"{k} {v}" for k, v in kw.items()) or "-"
            print(
                f"| {label} | {preset} | {desc} | {len(res.identifiability.names)}/{res.identifiability.rank} | "
                f"{res.identification[1].rms_translation * 1e3:.3f} | {cv * 1e3:.3f} | {val * 1e3:.3f} |"
            )
            sys.stdout.flush()
    if args.quick:
        return 0
    print("\nPriors on the identifiable placements, compared by their evidence (training data only)\n")
    print("| data | prior | hyper-parameters | log evidence | vs workspace | validation [mm] |")
    print("|---|---|---|---:|---:|---:|")
    for label, points in sets.items():
        # every posture alike, as FIGAROH weights them (the export's marker_std_mm: section 8.3)
        train = to_pose_set(tr_m, points).reordered(robot.joint_names).with_covariance(None)
        valid = to_pose_set(va_m, points).reordered(robot.joint_names)
        rows = evidence_rows(robot, train, valid)
        for prior, hyper, lev, val in rows:
            vtxt = "-" if not np.isfinite(val) else f"{val * 1e3:.3f}"
            print(f"| {label} | {prior} | {hyper} | {lev:.2f} | {lev - rows[0][2]:+.2f} | {vtxt} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
