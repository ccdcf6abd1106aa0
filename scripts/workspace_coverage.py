"""Extrapolation from poses that cover little of the workspace: plain least squares vs the workspace prior.

Simulated ur5 (example-robot-data), ``placements`` preset, position-only tool point
(20, -10, 80) mm; per seed a true robot with 1 mm / 2 mrad placement errors, 30 identification
poses with 0.5 mm noise, and 300 test configurations uniform in the joint limits (5 % margin).
Coverage ``narrow``: the identification poses lie within +-0.35 rad of one configuration;
``full``: uniform in the joint limits. Prints the RMS point error on the test configurations
[mm] of the nominal model, the plain fit and the fit with ``workspace=WorkspaceOptions()``.

Usage::

    python scripts/workspace_coverage.py [--seeds 8]
"""

from __future__ import annotations

import argparse
import statistics

import numpy as np

from pincal.calibration.identify import calibrate, errors
from pincal.estimation.options import WorkspaceOptions
from pincal.kinds.pose_set import simulate_pose_set
from pincal.model.calibration_model import CalibrationModel
from pincal.model.presets import make_preset
from pincal.model.robot import load_robot
from pincal.simulation.synthetic import perturb_parameters


def main() -> int:
    """Print one Markdown row per coverage and seed, and the medians."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=8)
    args = parser.parse_args()
    robot = load_robot("ur5")
    ps = make_preset("placements", robot, True)
    start = dict(zip(ps.names, ps.nominal, strict=True))
    start.update({"tool.x": 0.02, "tool.y": -0.01, "tool.z": 0.08})
    ps = ps.with_nominal(start)
    model = CalibrationModel(robot, ps)
    print(
        "| coverage | seed | nominal [mm] | plain [mm] | workspace prior [mm] "
        "| effective / identifiable | weakest excitation |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|")
    for coverage in ("narrow", "full"):
        ratios = []
        for seed in range(args.seeds):
            rng = np.random.default_rng(seed)
            if coverage == "narrow":
                q = robot.random_configuration(rng, 0.3) + rng.uniform(-0.35, 0.35, (30, robot.nq))
            else:
                q = robot.random_configuration(rng, 0.05, size=30)
            truth = perturb_parameters(ps, rng, 1e-3, 2e-3)
            train = simulate_pose_set(model, truth, q, rng, sigma_t=0.5e-3, position_only=True)
            test = simulate_pose_set(
                model, truth, robot.random_configuration(rng, 0.05, size=300), position_only=True, prefix="t"
            )
            plain = calibrate(model, train)
            reg = calibrate(model, train, workspace=WorkspaceOptions())
            wp = reg.workspace_prior
            assert wp is not None
            e = [errors(model, th, test).rms_translation * 1e3 for th in (ps.nominal, plain.values, reg.values)]
            ratios.append(e[2] / e[1])
            print(
                f"| {coverage} | {seed} | {e[0]:.3f} | {e[1]:.3f} | {e[2]:.3f} | "
                f"{wp.effective_parameters:.1f} / {len(wp.names)} | {wp.excitation[0]:.0f}x |"
            )
        print(f"| {coverage} | median ratio prior / plain | | | {statistics.median(ratios):.3f} | | |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
