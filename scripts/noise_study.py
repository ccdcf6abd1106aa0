"""How close each weighting comes to the noise floor on the paper's experiment, simulated independently.

For each of ``--truths`` random true linkages (the paper preset's free parameters perturbed by
2 mm / 2 mrad, base by 5 mm / 5 mrad around the paper's: inside the paper's bounds), 60 identification and 49
verification configurations uniform in the joint limits are measured as the paper did: both
three-marker tools (platform and reference) seen by a tracker 1.5 m away, isotropic marker
noise (``--marker-rms``, 3-D RMS), each tool's pose the Kabsch fit of its markers, the relative
pose ``T_ref_ee``. This simulation uses numpy's SVD and the model's forward kinematics only, not
pincal's noise model or testbed.

Each truth is calibrated twice with pincal's paper preset, plain least squares (``--loss
linear``: the weighting alone compared) and no tolerance prior: ``uniform`` (today's weighting:
positions and rotations times L = 0.1 m, every pose alike) and ``gls`` (each pose whitened by its
covariance from the tracker's marker noise through the tools, :mod:`pincal.measurement.noise`).
The figure of merit is the excess of the verification RMS translation error over the true
model's own (the noise floor): ``RMS_fit / RMS_true - 1``. The Cramér-Rao line is the excess
that an efficient estimator reaches on average, from the Fisher information of the exact
covariances and a finite-difference Jacobian of the model's predictions (neither from the
solver): ``sqrt(1 + tr(Jv F^-1 Jv^T)_translation / (m_v floor^2)) - 1``.

With ``--testbed N``, the same comparison on N runs of pincal's virtual testbed instead (raw
encoder and tracker logs: 20 Hz frames, quantised encoders, clock lag, static windows), through
``pincal prepare`` (its covariance columns: the tracker's noise over each window's frames and the
encoders' steps) and ``run_calibration`` with the base registered from the data.

    python scripts/noise_study.py --truths 50
    python scripts/noise_study.py --testbed 20
"""

from __future__ import annotations

import argparse
import logging
import math
import time

import numpy as np
import pinocchio as pin

from pincal import calibrate
from pincal.estimation.options import AnalysisOptions, SolverOptions
from pincal.kinds.pose_block import PoseBlock
from pincal.kinds.pose_set import PoseSet
from pincal.measurement.noise import ToolNoise
from pincal.measurement.tools import PLATFORM_TOOL, REFERENCE_TOOL
from pincal.model.calibration_model import CalibrationModel
from pincal.model.parameters import Kind
from pincal.model.presets import make_preset
from pincal.model.robot import load_robot


def kabsch(model_pts: np.ndarray, seen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R, t with ``seen ~ model_pts R^T + t`` (least squares), by numpy's SVD."""
    a, b = model_pts.mean(0), seen.mean(0)
    H = (model_pts - a).T @ (seen - b)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, b - R @ a


def measure(T_ref_ee: list[pin.SE3], rng: np.random.Generator, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Relative poses measured through both tools' noisy markers: rotations ``(m, 3, 3)``, positions ``(m, 3)``."""
    T_trk_ref = pin.SE3(pin.rpy.rpyToMatrix(np.array([1.2, -0.3, 2.5])), np.array([0.1, -0.2, 1.5]))
    Rs, ps = [], []
    for T in T_ref_ee:
        T_trk_ee = T_trk_ref * T
        fits = []
        for tool, pose in ((REFERENCE_TOOL, T_trk_ref), (PLATFORM_TOOL, T_trk_ee)):
            seen = tool.markers @ pose.rotation.T + pose.translation + rng.normal(scale=sigma, size=tool.markers.shape)
            fits.append(kabsch(tool.markers, seen))
        (RA, tA), (RB, tB) = fits
        Rs.append(RA.T @ RB)
        ps.append(RA.T @ (tB - tA))
    return np.array(Rs), np.array(ps)


def quaternions(R: np.ndarray) -> np.ndarray:
    out = []
    for r in R:
        q = pin.Quaternion(r)
        q.normalize()
        out.append([q.x, q.y, q.z, q.w])
    return np.array(out)


def translation_rms(model: CalibrationModel, theta: np.ndarray, poses: PoseSet) -> float:
    e = PoseBlock(model, poses).errors(theta)[:, :3]
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))


def fd_jacobian(model: CalibrationModel, theta: np.ndarray, q: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """``d[p; log3(R0^T R)] / d theta`` by central differences of the model's predictions, ``(m, 6, n)``."""
    R0, _ = model.predict(theta, q)
    J = np.empty((q.shape[0], 6, cols.size))
    for k, c in enumerate(cols):
        h = 1e-6
        out = []
        for s in (1.0, -1.0):
            t = theta.copy()
            t[c] += s * h
            R, p = model.predict(t, q)
            w = np.array([pin.log3(a.T @ b) for a, b in zip(R0, R, strict=True)])
            out.append(np.hstack([p, w]))
        J[:, :, k] = (out[0] - out[1]) / (2 * h)
    return J


def testbed_study(seeds: int) -> None:
    """The comparison on the virtual testbed's raw logs (module docstring)."""
    import tempfile
    from pathlib import Path

    from pincal.calibration.pipeline import run_calibration
    from pincal.measurement.config import load_config
    from pincal.measurement.encoders import read_encoder_csv
    from pincal.measurement.sync import prepare
    from pincal.measurement.tracker import read_tracker_csv
    from pincal.simulation.testbed import simulate

    robot = load_robot("linkage")
    model = CalibrationModel(robot, make_preset("paper", robot))
    ps = model.parameters
    rows = []
    for seed in range(seeds):
        rng = np.random.default_rng(100 + seed)
        truth = ps.nominal.copy()
        for i, p in enumerate(ps):
            if p.free:
                truth[i] += rng.normal(scale=0.005 if p.kind == Kind.BASE else 0.002)
        truth = np.clip(truth, ps.lower + 1e-6, ps.upper - 1e-6)
        with tempfile.TemporaryDirectory() as tmp:
            raw = Path(tmp) / "raw"
            simulate(raw, seed=seed, truth_values=dict(zip(ps.names, truth.tolist(), strict=True)))
            config = load_config(raw / "config.toml")
            sets = {}
            for run in ("identification", "verification"):
                enc = read_encoder_csv(raw / run / "encoders.csv", robot.joint_names)
                trk = read_tracker_csv(raw / run / "tracker.csv")
                sets[run] = prepare(enc, trk, config, robot.joint_names, robot=robot).poses
        ident, verify = sets["identification"], sets["verification"]
        floor = translation_rms(model, truth, verify)
        excess = {}
        for noise in ("auto", "uniform"):
            run_ = run_calibration(
                ident, robot=robot, preset="paper", base="auto", noise=noise, solver=SolverOptions(loss="linear")
            )
            excess[noise] = translation_rms(run_.model, run_.result.values, verify) / floor - 1
        rows.append(excess)
        print(
            f"testbed seed {seed}: floor {floor * 1e3:.3f} mm, excess uniform {excess['uniform']:+.2%}, "
            f"gls (prepare's covariances) {excess['auto']:+.2%}",
            flush=True,
        )
    print(f"\n{seeds} testbed runs through prepare")
    for n, label in (("uniform", "uniform"), ("auto", "gls")):
        x = np.array([r[n] for r in rows])
        print(
            f"  {label:8s} excess over the floor: median {np.median(x):.2%}, mean {x.mean():.2%}, worst {x.max():.2%}"
        )
    print(f"  gls better than uniform on {sum(r['auto'] < r['uniform'] for r in rows)} of {len(rows)} runs")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--truths", type=int, default=50)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--marker-rms", type=float, default=0.35e-3, help="3-D RMS marker noise [m] (default: 0.35e-3)")
    ap.add_argument("--testbed", type=int, default=0, help="runs of the virtual testbed instead (default: 0)")
    args = ap.parse_args()
    logging.getLogger("pincal").setLevel(logging.ERROR)  # the per-truth notes (outliers, bounds) are not the point
    if args.testbed:
        testbed_study(args.testbed)
        return
    robot = load_robot("linkage")
    model = CalibrationModel(robot, make_preset("paper", robot))
    ps = model.parameters
    noise = ToolNoise(args.marker_rms, REFERENCE_TOOL, PLATFORM_TOOL, "study")
    sigma = noise.sigma
    rng = np.random.default_rng(args.seed)
    lo, hi = robot.model.lowerPositionLimit, robot.model.upperPositionLimit
    rows = []
    t0 = time.perf_counter()
    for k in range(args.truths):
        truth = ps.nominal.copy()
        for i, p in enumerate(ps):
            if p.free:
                base = p.kind == Kind.BASE
                std = 0.005 if base else 0.002  # [m or rad]: inside the paper's bounds (20 and 10 mm)
                truth[i] += rng.normal(scale=std)
        truth = np.clip(truth, ps.lower + 1e-6, ps.upper - 1e-6)
        sets = {}
        for name, m in (("ident", 60), ("verify", 49)):
            q = rng.uniform(lo + 0.05 * (hi - lo), hi - 0.05 * (hi - lo), size=(m, robot.nq))
            R, p = model.predict(truth, q)
            Rm, pm = measure([pin.SE3(a, b) for a, b in zip(R, p, strict=True)], rng, sigma)
            labels = tuple(f"{name[0]}{i:03d}" for i in range(m))
            sets[name] = PoseSet(robot.joint_names, labels, q, pm, quaternions(Rm))
        ident, verify = sets["ident"], sets["verify"]
        floor = translation_rms(model, truth, verify)
        cov = noise.covariance(ident.rotation, ident.position)
        opts = {"analysis": AnalysisOptions(tolerance=None), "solver": SolverOptions(loss="linear")}
        fits = {
            "uniform": calibrate(model, ident, **opts),
            "gls": calibrate(model, ident.with_covariance(cov, "study"), **opts),
        }
        excess = {n: translation_rms(model, r.values, verify) / floor - 1 for n, r in fits.items()}
        # Cramér-Rao: Fisher information of the identifiable columns at the truth
        cols = np.array([ps.index(n) for n in fits["gls"].identifiability.identifiable])
        Ji = fd_jacobian(model, truth, ident.q, cols)
        Cinv = np.linalg.inv(cov)
        F = np.einsum("mji,mjk,mkl->il", Ji, Cinv, Ji)
        Jv = fd_jacobian(model, truth, verify.q, cols)[:, :3, :]
        spread = float(np.einsum("mij,jk,mik->", Jv, np.linalg.inv(F), Jv)) / len(verify)
        excess["crb"] = math.sqrt(1 + spread / floor**2) - 1
        rows.append(excess)
        print(
            f"truth {k + 1:3d}: floor {floor * 1e3:.3f} mm, excess uniform {excess['uniform']:+.2%}, "
            f"gls {excess['gls']:+.2%}, crb {excess['crb']:.2%}",
            flush=True,
        )
    print(f"\n{args.truths} truths, marker noise {args.marker_rms * 1e3:.3g} mm RMS, {time.perf_counter() - t0:.0f} s")
    for n in ("uniform", "gls", "crb"):
        x = np.array([r[n] for r in rows])
        print(f"  {n:8s} excess over the floor: median {np.median(x):.2%}, mean {x.mean():.2%}, worst {x.max():.2%}")
    better = sum(r["gls"] < r["uniform"] for r in rows)
    print(f"  gls better than uniform on {better} of {len(rows)} truths")


if __name__ == "__main__":
    main()
