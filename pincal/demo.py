"""``pincal demo``: the paper's experiment end to end on the virtual testbed.

1. simulate the raw logs (encoders, tracker) of the identification, verification and
   base-frame runs (:mod:`pincal.testbed`);
2. prepare the pose sets (joint-level calibration, synchronisation, static windows);
3. find the nominal base frame A_0,F200 from the seven Table 2 poses (eq. (12));
4. identify the paper's 20 parameters on the identification poses, with the paper's bounds;
5. verify on the verification poses;
6. write the report (first in the output folder), the result JSON, the parameters CSV, the
   calibrated URDF and the viewer page.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import numpy as np

from pincal.calibrate import calibrate
from pincal.calibration_model import CalibrationModel
from pincal.frames import estimate_base_frame
from pincal.io_utils import write_text
from pincal.measurement.config import load_config
from pincal.measurement.encoders import read_encoder_csv
from pincal.measurement.sync import Prepared, prepare
from pincal.measurement.tracker import read_tracker_csv
from pincal.parameters import base_values
from pincal.poses import write_pose_set
from pincal.presets import paper_preset
from pincal.report import parameters_csv, write_report
from pincal.result_io import result_to_dict
from pincal.robot import Robot, load_linkage
from pincal.tables import all_tables
from pincal.testbed import RUNS, simulate
from pincal.urdf_export import export_urdf

log = logging.getLogger("pincal")


class _Steps:
    """Progress lines: ``[k/n] what ... done (t s)``."""

    def __init__(self, n: int):
        self.n, self.k = n, 0

    def __call__(self, what: str):
        self.k += 1
        return _Step(f"[{self.k}/{self.n}] {what}")


class _Step:
    def __init__(self, text: str):
        self.text = text

    def __enter__(self) -> _Step:
        self.t0 = time.perf_counter()
        log.info("%s ...", self.text)
        return self

    def __exit__(self, *exc: object) -> None:
        if exc[0] is None:
            log.info("      done (%.1f s)", time.perf_counter() - self.t0)


def _prepare_runs(out: Path, robot: Robot, truth: dict) -> dict[str, Prepared]:
    """Pose sets of every simulated run, written to ``out/poses/``."""
    raw = out / "raw"
    config = load_config(raw / "config.toml")
    prepared = {}
    for run in RUNS:
        enc = read_encoder_csv(raw / run / "encoders.csv", robot.joint_names)
        p = prepare(enc, read_tracker_csv(raw / run / "tracker.csv"), config, robot.joint_names)
        write_pose_set(out / "poses" / f"{run}.csv", p.poses)
        kept = sum(w.kept for w in p.windows)
        log.info(
            "    %s: lag %.3f s (true %.3f), %d of %d windows kept",
            run,
            p.lag,
            truth["runs"][run]["lag_s"],
            kept,
            len(p.windows),
        )
        prepared[run] = p
    return prepared


def run_demo(
    out: Path,
    seed: int = 2008,
    n_poses: int = 60,
    n_verify: int = 49,
    viewer: bool = True,
    shown_as: Path | None = None,
) -> int:
    """Run the demo into ``out``; prints the tables beside the paper's values.

    ``shown_as`` is the folder named in the messages when ``out`` is a staging folder that
    will be moved there.
    """
    t0 = time.perf_counter()
    steps = _Steps(7 if viewer else 6)
    out = Path(out)
    raw = out / "raw"
    with steps(f"simulating the experiment's raw logs (seed {seed}, {n_poses} + {n_verify} + 7 poses)"):
        truth = simulate(raw, seed=seed, n_poses=n_poses, n_verify=n_verify)
    robot = load_linkage()
    with steps("preparing pose sets (joint-level calibration, sync, static windows)"):
        prepared = _prepare_runs(out, robot, truth)
    model0 = CalibrationModel(robot, paper_preset(robot))
    with steps("nominal base frame from the 7 Table 2 poses (eq. 12)"):
        base = estimate_base_frame(model0, prepared["base"].poses)
    base_rpy = base_values(base.fit)
    model = CalibrationModel(robot, paper_preset(robot, base_rpy))
    with steps("identifying the paper's 20 parameters (bounded LM)"):
        result = calibrate(model, prepared["identification"].poses, prepared["verification"].poses)
    print(base.summary())
    print()
    print(all_tables(result, paper=True))
    with steps("writing the result JSON, parameters CSV and calibrated URDF"):
        write_text(out / "result.json", json.dumps(result_to_dict(result, "linkage", "paper"), indent=2) + "\n")
        write_text(out / "parameters.csv", parameters_csv(result))
        export_urdf(result, out / "calibrated_linkage.urdf")
    true_vals = model.parameters.values(truth["parameters"])
    _, p_true = model.predict(true_vals, prepared["verification"].poses.q)
    _, p_cal = model.predict(result.values, prepared["verification"].poses.q)
    gap = float(np.sqrt(np.mean(np.sum((p_true - p_cal) ** 2, axis=1))))
    true_lags = ", ".join(f"{truth['runs'][r]['lag_s']:.3f}" for r in RUNS)
    est_lags = ", ".join(f"{prepared[r].lag:.3f}" for r in RUNS)
    extra = (
        "Data: the virtual testbed (`pincal simulate`, seed "
        f"{seed}): true robot = Table 4 Updated values, 0.35 mm marker noise, encoder quantisation, "
        f"clock lags {true_lags} s (estimated {est_lags} s). Nominal base frame from the 7 "
        f"Table 2 poses: X {base_rpy['X'] * 1e3:.3f} Y {base_rpy['Y'] * 1e3:.3f} Z {base_rpy['Z'] * 1e3:.3f} mm, "
        f"Rx {base_rpy['Rx']:.4f} Ry {base_rpy['Ry']:.4f} Rz {base_rpy['Rz']:.4f} rad. RMS distance between "
        f"the calibrated and the true platform positions at the verification poses: {gap * 1e3:.3f} mm."
    )
    with steps("writing the report (report.html, report.md, plots/)"):
        write_report(result, out, paper=True, extra=extra)
    if viewer:
        from pincal.viewer import ViewerScene
        from pincal.viewer_page import write_viewer_page

        with steps("writing the viewer page (viewer.html, offline)"):
            sets = {run: prepared[run].poses for run in ("identification", "verification")}
            scene = ViewerScene.from_model(result.model, result.nominal, result.values, sets)
            write_viewer_page(out / "viewer.html", scene)
    shown = shown_as or out
    print(
        f"\nopen {shown / 'report.html'} first; also in {shown}/: report.md, result.json, parameters.csv, "
        f"calibrated_linkage.urdf{', viewer.html' if viewer else ''}, poses/, raw/ "
        f"({time.perf_counter() - t0:.1f} s)"
    )
    return 0
