"""``pincal demo``: the paper's experiment, end to end, on simulated data.

The true robot is the nominal linkage moved to Table 4's "Updated" values; 60 identification
and 49 verification poses are drawn uniformly in the workspace and measured with
Polaris-like noise; the paper preset is identified on the first set and scored on the second.
"""

from __future__ import annotations

import json
import logging
import time
import warnings
from pathlib import Path

import numpy as np

from pincal.calibrate import calibrate, result_to_dict
from pincal.calibration_model import CalibrationModel
from pincal.io_utils import write_text
from pincal.paper_data import PAPER_UPDATED, TABLE2
from pincal.poses import write_pose_set
from pincal.presets import paper_preset
from pincal.robot import load_linkage
from pincal.synthetic import sample_configurations, simulate_pose_set
from pincal.tables import all_tables

log = logging.getLogger("pincal")

#: Measurement noise of the simulated pose sets: 0.35 mm per axis, 3.5 mrad per axis.
SIGMA_T, SIGMA_R = 0.35e-3, 3.5e-3


def nominal_summary() -> str:
    """The nominal linkage and its FK at the Table 2 poses."""
    robot = load_linkage()
    lines = [
        f"robot linkage: independent joints {', '.join(robot.joint_names)}; twin joints "
        f"{', '.join(robot.twin_joint_names)}; measured frame {robot.frame}",
        "FK of ee at the Table 2 poses (nominal model, d1 and d3 included) [mm]:",
    ]
    for k, (q, _, p_paper) in enumerate(TABLE2, start=1):
        p = robot.fk(np.array(q)).translation * 1e3
        lines.append(
            f"  pose {k}: ({p[0]:9.3f}, {p[1]:9.3f}, {p[2]:9.3f})  "
            f"paper planar ({p_paper[0] * 1e3:9.3f}, {p_paper[1] * 1e3:9.3f}, {p_paper[2] * 1e3:9.3f})"
        )
    return "\n".join(lines)


def run_demo(out: Path, seed: int = 2008, n_poses: int = 60, n_verify: int = 49) -> int:
    """Run the demo, print the tables, write the pose sets and result JSON under ``out``."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    print(nominal_summary())
    robot = load_linkage()
    model = CalibrationModel(robot, paper_preset(robot))
    truth = model.parameters.values(PAPER_UPDATED)
    q_id = sample_configurations(model, n_poses, rng)
    q_ver = sample_configurations(model, n_verify, rng)
    poses = simulate_pose_set(model, truth, q_id, rng, SIGMA_T, SIGMA_R, prefix="id")
    verify = simulate_pose_set(model, truth, q_ver, rng, SIGMA_T, SIGMA_R, prefix="ver")
    out.mkdir(parents=True, exist_ok=True)
    write_pose_set(out / "identification_poses.csv", poses)
    write_pose_set(out / "verification_poses.csv", verify)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = calibrate(model, poses, verify)
    for note in result.warnings:
        log.warning("warning: %s", note)
    print()
    print(all_tables(result, paper=True))
    write_text(out / "result.json", json.dumps(result_to_dict(result, "linkage"), indent=2) + "\n")
    print(f"\nwrote {out}/result.json and the pose sets in {time.perf_counter() - t0:.1f} s")
    return 0
