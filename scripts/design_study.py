"""Does experiment design pay on held-out configurations? Designed against uniform sets, K = 10 ... 60.

For each problem (robot, preset, measurement kind) and seed: a true robot, 1,000 valid candidate
configurations (inside the joint limits, free of self-collision and of the floor, and for the
linkage with both tools inside the tracker's volume of ``robot/linkage.toml``) and 300 held-out
configurations drawn the same way. For each K, ``pincal.design`` chooses K candidates (criterion
D, and I over 1,000 more configurations drawn the same way: the workspace is where the held-out
configurations come from); the uniform set is K candidates at random. Each set
is measured by ``pincal.simulation.synthetic.simulate_pose_set`` (the truth plus Gaussian noise), calibrated
by ``pincal.calibrate`` (plain least squares, from nominal) and scored on the held-out
configurations against the true robot (noise-free: the error is the calibration's, not the
tracker's): RMS position error of the measured frame [mm].

Problems:

* ``linkage`` -- the paper preset (20 parameters), full poses, truth = Table 4 "Updated",
  0.35 mm / 3.5 mrad per axis (the benchmark noise of docs/benchmarks.md section 1; the pose sets
  are simulated directly, not through the testbed's raw logs);
* ``ur5``, ``panda`` -- the ``placements`` preset, points (0.1 mm) and full poses (0.1 mm / 1 mrad);
  truth = nominal + 1 mm / 2 mrad on every placement parameter, + 10 mrad on the joint angles.

``--figaroh`` adds, on ur5 points, FIGAROH's optimal configuration selection on the same
candidates (its SOCP relaxation ranked to the K best weights, and its DetMax exchange), scored
the same way, with both toolboxes' D criteria. Needs ``pip install figaroh picos cvxopt``.

Usage::

    python scripts/design_study.py [--seeds 10] [--ks 10,15,20,30,60] [--out DIR] [--figaroh]
"""

from __future__ import annotations

import argparse
import csv
import logging
import os
import platform
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pincal import design as dz
from pincal.calibration.identify import calibrate, errors
from pincal.kinds.pose_set import simulate_pose_set
from pincal.measurement.config import load_config
from pincal.model.calibration_model import CalibrationModel
from pincal.model.configurations import CollisionChecker
from pincal.model.paper_data import PAPER_UPDATED
from pincal.model.robot import load_robot


@dataclass(frozen=True)
class Problem:
    """One robot, preset and kind, with its noise [m, rad]."""

    robot: str
    preset: str
    kind: str
    sigma_t: float
    sigma_r: float

    @property
    def label(self) -> str:
        """``robot preset kind``."""
        return f"{self.robot} {self.preset} {self.kind}"


PROBLEMS = {
    "linkage-pose": Problem("linkage", "paper", "pose", 0.35e-3, 3.5e-3),
    "ur5-point": Problem("ur5", "placements", "point", 1e-4, 0.0),
    "ur5-pose": Problem("ur5", "placements", "pose", 1e-4, 1e-3),
    "panda-point": Problem("panda", "placements", "point", 1e-4, 0.0),
    "panda-pose": Problem("panda", "placements", "pose", 1e-4, 1e-3),
}


def truth_of(model: CalibrationModel, problem: Problem, rng: np.random.Generator) -> np.ndarray:
    """The true parameters of one seed [m, rad]."""
    ps = model.parameters
    if problem.robot == "linkage":
        return ps.values(PAPER_UPDATED)
    truth = ps.nominal.copy()
    for i, p in enumerate(ps):
        if p.free:
            truth[i] += rng.normal(scale=1e-3 if p.unit == "m" else 2e-3)
            if p.name.endswith(".rz") and not p.name.startswith(("tool", "base")):
                truth[i] += rng.normal(scale=0.01)
    return truth


def setup(problem: Problem, seed: int, n_candidates: int, n_heldout: int):  # type: ignore[no-untyped-def]
    """Model, truth, design space (candidates) and held-out configurations of one seed."""
    robot = load_robot(problem.robot)
    kind = dz.measurement_kind(problem.kind)
    model = dz.design_model(robot, problem.preset, kind)
    rng = np.random.default_rng(seed)
    checker = None if problem.robot == "linkage" else CollisionChecker(robot)
    visible = dz.tracker_visibility(model, load_config()) if problem.robot == "linkage" else None
    validity = dz.Validity(robot, checker, visible)
    candidates = dz.draw_candidates(validity, n_candidates, rng)
    heldout = dz.draw_candidates(validity, n_heldout, rng).q
    workspace = dz.draw_candidates(validity, 1000, rng).q  # where the held-out configurations come from
    space = dz.design_space(model, kind, candidates, workspace, noise=problem.sigma_t)
    return model, truth_of(model, problem, rng), space, heldout, rng


def score(model: CalibrationModel, truth: np.ndarray, q: np.ndarray, heldout: np.ndarray, problem: Problem, rng):  # type: ignore[no-untyped-def]
    """Calibrate on noisy measurements at ``q``; RMS position error on ``heldout`` against the truth [m]."""
    position_only = problem.kind == "point"
    poses = simulate_pose_set(model, truth, q, rng, problem.sigma_t, problem.sigma_r, position_only)
    result = calibrate(model, poses)
    exact = simulate_pose_set(model, truth, heldout, position_only=position_only)
    return errors(model, result.values, exact).rms_translation


def run_problem(problem: Problem, args: argparse.Namespace, writer) -> None:  # type: ignore[no-untyped-def]
    """Every seed and K of one problem; one CSV row per calibration."""
    for seed in range(args.seeds):
        t0 = time.perf_counter()
        model, truth, space, heldout, rng = setup(problem, args.seed + seed, args.candidates, args.heldout)
        order = rng.permutation(len(space.candidates))
        figaroh = (
            _figaroh_ranking(problem, space, seed) if args.figaroh and problem.label == "ur5 placements point" else None
        )
        n_free = int(model.parameters.free_mask.sum())
        for k in args.ks:
            if k * space.rows < n_free:  # pincal.calibrate needs as many rows as free parameters
                continue
            sets = {"uniform": order[:k]}
            for c in args.criteria:
                sets[f"designed {c}"] = dz.select(space, k, c).indices
            if figaroh is not None:
                sets.update(figaroh(k))
            for method, idx in sets.items():
                q = space.candidates.q[idx]
                rms = score(model, truth, q, heldout, problem, rng)
                qual = dz.quality(space, idx)
                fig_d = f"{figaroh.figaroh_logdet(idx):.6f}" if figaroh is not None else ""
                row = [problem.label, seed, k, method, f"{rms:.6e}", f"{qual.objective['D']:.6f}"]
                writer.writerow([*row, f"{qual.workspace_rms:.6e}", fig_d])
        print(f"  {problem.label} seed {seed}: {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)


# -- FIGAROH ---------------------------------------------------------------------------------


def _figaroh_ranking(problem: Problem, space: dz.DesignSpace, seed: int):  # type: ignore[no-untyped-def]
    """FIGAROH's optimal configuration selection on the same candidates: ``k -> {method: indices}``.

    FIGAROH 1.0.2 (``figaroh.optimal.base_optimal_calibration``): its kinematic regressor of
    the ``full_params`` model (point measured, base and tool frames unknown) on the candidates,
    one information matrix per candidate, then ``SOCPOptimizer``: the D-optimal relaxation
    ``max det(sum w_i X_i)^(1/n), sum w <= 1`` (picos + cvxopt). Its own rule keeps every weight
    above 1e-5; at a given K the K largest weights are its choice (the ranking its ``iroc``
    rule and its plot use). Its ``Detmax`` exchange keeps its final set in a local variable
    (``main_algo`` returns only the criterion history), so it cannot be scored.
    """
    import contextlib
    import io
    import tempfile
    import warnings

    from compare_figaroh import _figaroh_config, _strip_meshes  # same folder
    from figaroh.optimal.base_optimal_calibration import BaseOptimalCalibration, SOCPOptimizer
    from figaroh.tools.robot import load_robot as fig_load_robot

    from pincal.model.robot import example_robot_urdf

    robot = load_robot(problem.robot)
    with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        folder = Path(tmp)
        urdf = _strip_meshes(example_robot_urdf(problem.robot), folder)
        dummy = folder / "dummy.csv"
        dummy.write_text("x\n")
        config = _figaroh_config(folder, list(robot.joint_names), robot.frame, dummy, dummy)
        fig_robot = fig_load_robot(str(urdf), load_by_urdf=True)
        opt = BaseOptimalCalibration(fig_robot, str(config))
        opt.calib_config["calib_model"] = "full_params"
        opt.calib_config["known_baseframe"] = False
        opt.calib_config["known_tipframe"] = False
        q = np.zeros((len(space.candidates), fig_robot.model.nq))
        for k, name in enumerate(robot.joint_names):
            q[:, fig_robot.model.joints[fig_robot.model.getJointId(name)].idx_q] = space.candidates.q[:, k]
        opt.q_measured = q
        opt.calib_config["NbSample"] = q.shape[0]
        t0 = time.perf_counter()
        opt.calculate_regressor()
        _, ranked = SOCPOptimizer(opt._subX_dict, opt.calib_config).solve()
        seconds = time.perf_counter() - t0
    order = np.array([int(i) for i in ranked], dtype=int)
    kept = sum(1 for v in ranked.values() if v > 1e-5)
    print(
        f"  FIGAROH seed {seed}: {len(opt.calib_config['param_name'])} base parameters, SOCP {seconds:.1f} s, "
        f"{kept} weights > 1e-5",
        file=sys.stderr,
        flush=True,
    )

    def figaroh_detroot(idx: np.ndarray) -> float:
        M = sum(opt._subX_dict[int(i)] for i in idx)
        sign, logdet = np.linalg.slogdet(M)
        return float(logdet) if sign > 0 else float("-inf")

    def select(k: int) -> dict[str, np.ndarray]:
        return {"FIGAROH SOCP": order[:k]}

    select.figaroh_logdet = figaroh_detroot  # type: ignore[attr-defined]
    return select


# -- TIAGo ---------------------------------------------------------------------------------

TIAGO_JOINTS = ("torso_lift_joint", *(f"arm_{i}_joint" for i in range(1, 8)))


def _tiago_robot(data: Path):  # type: ignore[no-untyped-def]
    from pincal.calibration.pipeline import robot_for_joints
    from pincal.model.robot import load_urdf

    robot = load_urdf(data / "tiago_48_schunk.urdf", frame="arm_7_link", name="tiago")
    return robot_for_joints(robot, TIAGO_JOINTS)


def _tiago_days(data: Path, robot):  # type: ignore[no-untyped-def]
    from pincal.measurement.mocap import read_mocap_csv, to_pose_set

    train = to_pose_set(read_mocap_csv(data / "qualisys_2021-11-30_static_postures.csv")).reordered(robot.joint_names)
    train = train.with_covariance(None)  # every posture alike, as the study's earlier figures
    valid = to_pose_set(read_mocap_csv(data / "qualisys_2021-11-26_static_postures.csv")).reordered(robot.joint_names)
    return train, valid


def _plot_ranges(names, train, added, valid, path: Path, k: int, c: str) -> None:  # type: ignore[no-untyped-def]
    """Each joint's values: training day, the designed additions, validation day."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 3.0))
    for j in range(len(names)):
        for dx, (q, colour, label) in zip(
            (-0.22, 0.0, 0.22),
            (
                (train, "tab:blue", "training day"),
                (added, "tab:red", f"+{k} designed ({c})"),
                (valid, "tab:green", "validation day"),
            ),
            strict=True,
        ):
            ax.plot(np.full(len(q), j + dx), q[:, j], ".", color=colour, ms=4, label=label if j == 0 else None)
    ax.set_xticks(range(len(names)), [n.replace("_joint", "") for n in names], fontsize=8)
    ax.set_ylabel("joint value [rad; torso m]")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def tiago(data: Path, ks: list[int], samples: int, seed: int, criteria: list[str], out: Path | None = None) -> None:
    """Which configurations design adds to TIAGo's training day (validation measurements never used).

    Candidates: the 37 training configurations (kept, so never proposed) and ``samples`` uniform
    draws inside the arm's joint limits (the URDF in shared/ has no meshes: no collision checks).
    Workspace of I: 1,000 further draws in the joint limits. The validation configurations (not
    their measurements) only score: predicted RMS there and the joint ranges covered.
    """
    from pincal.model.configurations import ConfigurationSet

    robot = _tiago_robot(data)
    train, valid = _tiago_days(data, robot)
    kind = dz.measurement_kind("point")
    model = dz.design_model(robot, "placements", kind)
    rng = np.random.default_rng(seed)
    keep = ConfigurationSet(robot.joint_names, train.labels, train.q)
    drawn = ConfigurationSet.of(robot.joint_names, robot.random_configuration(rng, size=samples), prefix="s")
    work = robot.random_configuration(rng, size=1000)
    space = dz.design_space(model, kind, dz.exclude_kept(drawn, keep), work, keep, noise=1e-3)
    check = dz.design_space(model, kind, drawn, valid.q, keep, noise=1e-3)  # the validation configurations score
    base = dz.quality(check, [])
    print(f"\nTIAGo, placements, point 1: {space.p} identifiable parameters, noise 1 mm (predictions scale with it)")
    print("| added | criterion | predicted RMS, joint-limit workspace [mm] | predicted RMS, validation configs [mm] |")
    print("|---:|---|---:|---:|")
    print(f"| 0 | - | {dz.quality(space, []).workspace_rms * 1e3:.2f} | {base.workspace_rms * 1e3:.2f} |")
    chosen = {}
    for k in ks:
        for c in criteria:
            idx = dz.select(space, k, c).indices
            chosen[(k, c)] = space.candidates.q[idx]
            q_idx = [drawn.labels.index(space.candidates.labels[i]) for i in idx]
            rms = (dz.quality(space, idx).workspace_rms * 1e3, dz.quality(check, q_idx).workspace_rms * 1e3)
            print(f"| {k} | {c} | {rms[0]:.2f} | {rms[1]:.2f} |")
    k, c = ks[0], criteria[0]
    print(f"\njoint ranges [rad, torso m]: training day, training + {k} designed ({c}), validation day")
    print("| joint | training | + designed | validation |")
    print("|---|---|---|---|")
    both = np.vstack([train.q, chosen[(k, c)]])
    for j, name in enumerate(robot.joint_names):
        cells = [f"{a[:, j].min():+.2f} .. {a[:, j].max():+.2f}" for a in (train.q, both, valid.q)]
        print(f"| {name} | " + " | ".join(cells) + " |")
    if out is not None:
        _plot_ranges(robot.joint_names, train.q, chosen[(k, c)], valid.q, out / "design_tiago.png", k, c)
    print(f"\nthe {k} configurations design ({c}) adds [rad, torso m]:")
    print("| config | " + " | ".join(robot.joint_names) + " |")
    print("|---|" + "---:|" * robot.nq)
    order = dz.order_path(chosen[(k, c)], train.q[-1])
    for i, q in enumerate(chosen[(k, c)][order]):
        print(f"| a{i + 1:02d} | " + " | ".join(f"{v:+.2f}" for v in q) + " |")


def tiago_retrospective(data: Path, ks: list[int], seed: int, splits: int = 5, draws: int = 20) -> None:
    """Real-data check: add K validation-day postures, chosen by design or at random, to the training day.

    Each split halves the validation day at random: a pool of 31 postures (their configurations
    are the candidates; the design never sees their measurements) and 31 test postures. Design
    (criterion I, workspace uniform in the joint limits, training day kept) or a uniform draw
    picks K from the pool; ``run_calibration`` (placements, point 1, base and tool registered)
    fits the training day plus those K measured postures; the score is the RMS point error on
    the test half [mm]. Median over splits (and over ``draws`` random picks).
    """
    from pincal.calibration.pipeline import run_calibration
    from pincal.kinds.pose_set import PoseSet
    from pincal.model.configurations import ConfigurationSet

    robot = _tiago_robot(data)
    train, valid = _tiago_days(data, robot)
    kind = dz.measurement_kind("point")
    model = dz.design_model(robot, "placements", kind)
    rng = np.random.default_rng(seed)
    work = robot.random_configuration(rng, size=1000)
    keep = ConfigurationSet(robot.joint_names, train.labels, train.q)

    def fit(extra: PoseSet | None, test: PoseSet) -> float:
        poses = train if extra is None else _join(train, extra)
        run = run_calibration(poses, robot=robot, preset="placements")
        return errors(run.model, run.result.values, test).rms_translation

    results: dict[tuple[int, str], list[float]] = {}
    for s in range(splits):
        perm = rng.permutation(len(valid))
        pool, test = valid.subset(perm[:31]), valid.subset(perm[31:])
        results.setdefault((0, "training day only"), []).append(fit(None, test))
        space = dz.design_space(model, kind, ConfigurationSet(robot.joint_names, pool.labels, pool.q), work, keep)
        for k in ks:
            idx = dz.select(space, k, "I").indices
            results.setdefault((k, "designed I"), []).append(fit(pool.subset(idx), test))
            rand = [fit(pool.subset(rng.choice(31, size=k, replace=False)), test) for _ in range(draws)]
            results.setdefault((k, "uniform"), []).append(float(np.median(rand)))
        print(f"  TIAGo split {s}", file=sys.stderr, flush=True)
    print(f"\nTIAGo real data: training day + K validation postures, scored on the other half ({splits} splits)")
    print("| K added | method | test RMS median over splits [mm] | min-max [mm] | splits where designed < uniform |")
    print("|---:|---|---:|---:|---:|")
    for (k, method), v in sorted(results.items()):
        e = np.array(v) * 1e3
        wins = ""
        if method == "designed I":
            wins = f"{int(np.sum(np.array(v) < np.array(results[(k, 'uniform')])))} of {len(v)}"
        print(f"| {k} | {method} | {np.median(e):.3f} | {e.min():.3f}-{e.max():.3f} | {wins} |")


def _join(a, b):  # type: ignore[no-untyped-def]
    from pincal.kinds.pose_set import PoseSet

    labels = tuple(a.labels) + tuple(f"v_{x}" for x in b.labels)
    return PoseSet(a.joint_names, labels, np.vstack([a.q, b.q]), np.vstack([a.position, b.position]), None, None)


# -- report ----------------------------------------------------------------------------------


def read_rows(path: Path) -> list[dict]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


def table(rows: list[dict]) -> str:
    """Median [25 %, 75 %] held-out RMS per problem, K and method [mm]."""
    fig = any(r.get("figaroh_logdet") for r in rows)
    out = [
        "| problem | K | method | held-out RMS median [mm] | 25-75 % [mm] | seeds | predicted workspace RMS [mm] "
        "| pincal log det M |" + (" FIGAROH log det M |" if fig else "")
    ]
    out.append("|---|---:|---|---:|---:|---:|---:|---:|" + ("---:|" if fig else ""))
    keys = sorted({(r["problem"], int(r["k"]), r["method"]) for r in rows}, key=lambda x: (x[0], x[1], x[2]))
    for prob, k, method in keys:
        sel = [r for r in rows if (r["problem"], int(r["k"]), r["method"]) == (prob, k, method)]
        e = np.array([float(r["heldout_rms_m"]) for r in sel]) * 1e3
        w = np.array([float(r["predicted_rms_m"]) for r in sel]) * 1e3
        d = np.median([float(r["criterion_D"]) for r in sel])
        lo, hi = np.percentile(e, [25, 75])
        line = f"| {prob} | {k} | {method} | {np.median(e):.3f} | {lo:.3f}-{hi:.3f} | {e.size} | {np.median(w):.3f}"
        line += f" | {d:.2f} |"
        if fig:
            line += f" {np.median([float(r['figaroh_logdet']) for r in sel]):.2f} |"
        out.append(line)
    return "\n".join(out)


def pivot(rows: list[dict]) -> str:
    """One line per problem and K: each method's median held-out RMS (predicted) [mm]."""
    methods = sorted({r["method"] for r in rows}, key=lambda m: (m != "uniform", m))
    out = ["| problem | K | " + " | ".join(methods) + " |", "|---|---:|" + "---:|" * len(methods)]
    for prob in sorted({r["problem"] for r in rows}):
        sel = [r for r in rows if r["problem"] == prob]
        for k in sorted({int(r["k"]) for r in sel}):
            cells = []
            for m in methods:
                e, w = _median_of(sel, m, k), _median_of(sel, m, k, "predicted_rms_m")
                cells.append(f"{e * 1e3:.3f} ({w * 1e3:.3f})" if np.isfinite(e) else "-")
            out.append(f"| {prob} | {k} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def _median_of(rows: list[dict], method: str, k: int, column: str = "heldout_rms_m") -> float:
    e = [float(r[column]) for r in rows if r["method"] == method and int(r["k"]) == k]
    return float(np.median(e)) if e else float("nan")


def _equivalent(ks: list[int], uniform: list[float], error: float) -> float:
    """The K at which the uniform sets' median error equals ``error``.

    Log-log interpolation of the uniform curve, extrapolated along its end segments.
    """
    if len(ks) < 2 or not np.isfinite(error):
        return float("nan")
    lk, le = np.log(ks), np.log(uniform)
    for i in range(len(ks) - 1):
        if le[i] >= np.log(error) >= le[i + 1]:
            t = (np.log(error) - le[i]) / (le[i + 1] - le[i]) if le[i + 1] != le[i] else 0.0
            return float(np.exp(lk[i] + t * (lk[i + 1] - lk[i])))
    i = 0 if np.log(error) > le[0] else len(ks) - 2
    slope = (le[i + 1] - le[i]) / (lk[i + 1] - lk[i])
    return float(np.exp(lk[i] + (np.log(error) - le[i]) / slope)) if slope < 0 else float("nan")


def reach(rows: list[dict]) -> str:
    """For each designed K: the uniform K of the same median error (held-out, and predicted)."""
    out = [
        "| problem | method | K | uniform K of the same held-out error | the same, predicted error |",
        "|---|---|---:|---:|---:|",
    ]
    for prob in sorted({r["problem"] for r in rows}):
        sel = [r for r in rows if r["problem"] == prob]
        ks = sorted({int(r["k"]) for r in sel if r["method"] == "uniform"})
        curves = {c: [_median_of(sel, "uniform", k, c) for k in ks] for c in ("heldout_rms_m", "predicted_rms_m")}
        for method in sorted({r["method"] for r in sel} - {"uniform"}):
            for k in ks:
                eq = [_equivalent(ks, curves[c], _median_of(sel, method, k, c)) for c in curves]
                out.append(f"| {prob} | {method} | {k} | {eq[0]:.0f} | {eq[1]:.0f} |")
    return "\n".join(out)


def plot(rows: list[dict], path: Path) -> None:
    """Held-out RMS against K (median and 25-75 % band), one panel per problem."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FormatStrFormatter

    problems = sorted({r["problem"] for r in rows})
    fig, axes = plt.subplots(1, len(problems), figsize=(3.2 * len(problems), 3.0), squeeze=False)
    for ax, prob in zip(axes[0], problems, strict=True):
        sel = [r for r in rows if r["problem"] == prob]
        for method in sorted({r["method"] for r in sel}):
            ks = sorted({int(r["k"]) for r in sel if r["method"] == method})
            e = [
                np.array([float(r["heldout_rms_m"]) * 1e3 for r in sel if r["method"] == method and int(r["k"]) == k])
                for k in ks
            ]
            med = [np.median(x) for x in e]
            ax.plot(ks, med, marker="o", ms=3, label=method)
            ax.fill_between(ks, [np.percentile(x, 25) for x in e], [np.percentile(x, 75) for x in e], alpha=0.2)
        ax.set_title(prob, fontsize=9)
        ax.set_xlabel("configurations K")
        ax.set_yscale("log")
        ax.yaxis.set_major_formatter(FormatStrFormatter("%.2f"))
        ax.yaxis.set_minor_formatter(FormatStrFormatter("%.2f"))
        ax.tick_params(axis="y", which="both", labelsize=6)
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].set_ylabel("held-out RMS [mm]")
    axes[0][-1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def run_all(args: argparse.Namespace, path: Path) -> list[dict]:
    """Run every problem into the CSV ``path``; returns its rows."""
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(
            ["problem", "seed", "k", "method", "heldout_rms_m", "criterion_D", "predicted_rms_m", "figaroh_logdet"]
        )
        for name in args.problems.split(","):
            run_problem(PROBLEMS[name], args, writer)
            fh.flush()
    return read_rows(path)


def main() -> int:
    """Run the study (or only report on a previous run's CSV) and print Markdown tables."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=10, help="seeds per problem (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="first seed")
    parser.add_argument("--ks", default="10,15,20,30,60", help="set sizes K")
    parser.add_argument("--problems", default=",".join(PROBLEMS), help=f"some of {', '.join(PROBLEMS)}")
    parser.add_argument("--criteria", default="D,I", help="design criteria (default D,I)")
    parser.add_argument("--candidates", type=int, default=1000, help="candidates per seed")
    parser.add_argument("--heldout", type=int, default=300, help="held-out configurations per seed")
    parser.add_argument("--figaroh", action="store_true", help="add FIGAROH's selections on ur5 points")
    parser.add_argument(
        "--out", type=Path, default=None, help="folder for results.csv and design_study.png (default: none kept)"
    )
    parser.add_argument("--report", type=Path, nargs="+", default=None, help="only report on these results.csv files")
    parser.add_argument("--tiago", type=Path, default=None, help="folder of the TIAGo data: the TIAGo part only")
    parser.add_argument("--splits", type=int, default=5, help="TIAGo: random halvings of the validation day")
    args = parser.parse_args()
    args.ks = [int(k) for k in args.ks.split(",")]
    args.criteria = [c for c in args.criteria.split(",") if c]
    logging.getLogger("pincal").setLevel(logging.ERROR)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}")
    if args.tiago is not None:
        tiago(args.tiago, args.ks, args.candidates, args.seed, args.criteria, args.out)
        tiago_retrospective(args.tiago, [k for k in args.ks if k <= 31], args.seed, args.splits)
        return 0
    if args.report is not None:
        rows = [r for path in args.report for r in read_rows(path)]
        if args.out is not None:
            plot(rows, args.out / "design_study.png")
    else:
        with tempfile.TemporaryDirectory() as tmp:
            out = args.out or Path(tmp)
            out.mkdir(parents=True, exist_ok=True)
            rows = run_all(args, out / "results.csv")
            if args.out is not None:
                plot(rows, out / "design_study.png")
    print(table(rows))
    print()
    print(pivot(rows))
    print()
    print(reach(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
