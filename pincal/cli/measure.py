"""The measurement commands: ``simulate``, ``prepare``, ``import-mocap`` and ``base-frame``."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from pincal.cli.common import add_common, add_frame, at_least, finite, formatter, load_cli_robot, positive
from pincal.exceptions import UsageError

log = logging.getLogger("pincal")

#: Fewest identification poses of a simulated experiment: 20 paper parameters need 4 poses of 6 rows;
#: and fewest poses of each raw-log run (identification, verification): prepare aligns the clocks on
#: the motion between them (1 pose never moves; 3 fitted two lags for 1 of 6 seeds, 4 none of 6).
MIN_POSES = 4
#: Most poses of a simulated experiment (--poses, --verify): the linkage's raw-log testbed takes
#: about 57 ms, 0.23 MB of memory and 66 kB of logs a pose (pincal.simulation.testbed.raw_log_cost,
#: said before the work when longer than 10 s; refused beyond the free memory or disk).
MAX_POSES = 100_000
_AT_MAX = "the linkage's testbed: about 95 min, 23 GB of memory and 6.6 GB of logs"


def add_experiment(p: argparse.ArgumentParser, seed: int, raw_logs: bool = False) -> None:
    """``--seed``, ``--poses`` and ``--verify`` of a simulated experiment (``raw_logs``: always the testbed's)."""
    p.add_argument("--seed", type=at_least(0), default=seed, help=f"random seed of the testbed (>= 0, default {seed})")
    p.add_argument(
        "--poses",
        type=at_least(MIN_POSES, MAX_POSES, _AT_MAX),
        default=60,
        help=f"identification poses ({MIN_POSES} to {MAX_POSES:,}; the linkage's testbed takes about 57 ms, 0.23 MB "
        "of memory and 66 kB of logs a pose, said before the work when longer than 10 s)",
    )
    p.add_argument(
        "--verify",
        type=at_least(MIN_POSES if raw_logs else 1, MAX_POSES, _AT_MAX),
        default=49,
        help=f"verification poses ({MIN_POSES if raw_logs else 1} to {MAX_POSES:,}; {MIN_POSES} at least for raw logs, "
        "whose clocks pincal prepare aligns on the motion between the static poses)",
    )


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Register the commands."""
    _add_simulate(sub)
    _add_prepare_and_imports(sub)


def _add_simulate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate",
        help="write the raw logs of a simulated experiment (virtual testbed)",
        formatter_class=formatter,
        epilog="examples:\n  pincal simulate --out sim --seed 1 --poses 60 --verify 49      # the linkage's raw logs\n"
        "  pincal simulate --robot ur5 --kind plane --seed 1 --out planes   # any robot, any kind",
    )
    p.add_argument("--out", type=Path, required=True, help="output folder")
    add_experiment(p, seed=0)
    p.add_argument(
        "--robot",
        default=None,
        help="any robot: ur5, panda, linkage or a .urdf or .urdf.xacro file (default: the paper's raw-log "
        "testbed of the linkage)",
    )
    add_frame(p)
    p.add_argument(
        "--preset", default="placements", help="preset whose parameters carry the true errors (default placements)"
    )
    p.add_argument(
        "--kind",
        default=None,
        metavar="KIND",
        help="measurement kind (with --robot; default pose): pose, point, points, plane, sphere, pixels or "
        "any other kind of pincal.kinds (docs/measurement-kinds.md)",
    )
    p.add_argument(
        "--eye", default="to-hand", choices=("to-hand", "in-hand"), help="pixels: camera fixed or on the flange"
    )
    p.add_argument(
        "--sigma", type=positive, default=None, help="noise [m, or px for pixels] (default: the kind's, e.g. 0.1 mm)"
    )
    add_common(p)


def _add_prepare_and_imports(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "prepare",
        help="raw encoder and tracker logs -> pose set",
        formatter_class=formatter,
        epilog="example:\n  pincal prepare --encoders sim/identification/encoders.csv \\\n"
        "      --tracker sim/identification/tracker.csv --config sim/config.toml -o poses.csv",
    )
    p.add_argument("--encoders", type=Path, required=True, help="encoder log CSV (time_s,<joints>)")
    p.add_argument("--tracker", type=Path, required=True, help="tracker CSV (NDI layout)")
    p.add_argument(
        "--config", type=Path, default=None, help="encoders/tools TOML (default: the linkage's, robot/linkage.toml)"
    )
    p.add_argument("--lag", type=finite, default=None, help="known lag t_tracker - t_daq [s] (default: estimated)")
    p.add_argument("-o", "--output", type=Path, required=True, help="pose-set CSV to write")
    p.add_argument(
        "--from-markers",
        action="store_true",
        help="recompute each tool pose from its marker positions (tool definitions of --config)",
    )
    add_common(p)

    p = sub.add_parser(
        "import-mocap",
        help="motion-capture postures (FIGAROH TIAGo layout) -> pose set",
        formatter_class=formatter,
        epilog="examples:\n  pincal import-mocap qualisys.csv -o points.csv            # point 1 only\n"
        "  pincal import-mocap qualisys.csv -o poses.csv --points 1,2,3,4  # full hand pose",
    )
    p.add_argument("csv", type=Path, help="mocap CSV (x1,y1,z1,...,<joints>,...)")
    p.add_argument("-o", "--output", type=Path, required=True, help="pose-set CSV to write")
    p.add_argument(
        "--points",
        default="1",
        help="'1': point 1 only, a position-only set; '1,2,3,4': the four points' rigid body, a full pose (default: 1)",
    )
    p.add_argument(
        "--marker-noise",
        action="store_true",
        help="write each posture's covariance from the export's marker_std_mm (covariance columns; default: no: "
        "on FIGAROH's TIAGo days the model, not the markers, limits the fit, and weighting by marker noise "
        "verified better on one order of the days and worse on the other)",
    )
    add_common(p)

    p = sub.add_parser(
        "base-frame",
        help="nominal base frame A_0,F200 from the known poses of Table 2 (eq. 12)",
        formatter_class=formatter,
        epilog="example:\n  pincal base-frame base_poses.csv",
    )
    p.add_argument("poses", type=Path, help="pose set of the known poses")
    add_common(p)


def check_raw_log_sizes(args: argparse.Namespace) -> None:
    """Refuse raw logs that their own ``pincal prepare`` could not use (too few poses to align the clocks).

    Raises:
        UsageError: ``--poses`` or ``--verify`` below :data:`MIN_POSES` (one pose never moves
            the joints; with 3, the motion of a few seeds fits two lags: ambiguous).
    """
    for flag, n in (("--poses", args.poses), ("--verify", args.verify)):
        if n < MIN_POSES:
            raise UsageError(
                f"{flag} {n}: the raw-log testbed needs at least {MIN_POSES} poses in each run: pincal prepare aligns "
                f"the encoder and tracker clocks on the motion between static poses, and with fewer its own logs "
                f"could not be prepared (--robot ROBOT --kind KIND simulates measurements, no raw logs, from 1)"
            )


def run_simulate(args: argparse.Namespace) -> int:
    """``pincal simulate``: the linkage's raw-log testbed, or any robot and kind (``--robot``/``--kind``)."""
    from pincal.io.transaction import Outputs
    from pincal.simulation.testbed import simulate

    if args.robot is not None or args.kind is not None:
        return _simulate_kind(args)
    check_raw_log_sizes(args)

    outputs = Outputs()
    outputs.folder(args.out)
    with outputs.transaction():
        rec = simulate(outputs.staging_folder(args.out), seed=args.seed, n_poses=args.poses, n_verify=args.verify)
    for run, r in rec["runs"].items():
        log.info("%s: %d static poses, %.0f s, lag %.3f s", run, len(r["targets_q"]), r["duration_s"], r["lag_s"])
    print(f"wrote {args.out}/config.toml, truth.json and identification/, verification/, base/ logs")
    return 0


def _simulate_kind(args: argparse.Namespace) -> int:
    """``pincal simulate --robot R --kind K``: :func:`pincal.simulation.experiment.simulate_experiment`."""
    import numpy as np

    from pincal.io.transaction import Outputs
    from pincal.model.robot import robot_file
    from pincal.simulation.experiment import SimulationOptions, experiment_files, simulate_experiment

    outputs = Outputs((robot_file(args.robot or "linkage"),))
    outputs.folder(args.out)
    robot = load_cli_robot(args)
    opts = SimulationOptions(args.kind or "pose", args.poses, args.verify, args.sigma, args.eye)
    exp = simulate_experiment(robot, opts, np.random.default_rng(args.seed), args.preset)
    files = experiment_files(exp)
    with outputs.transaction():
        for name, text in files.items():
            outputs.write_text(args.out / name, text)
    log.info(
        "%s: %d identification and %d verification measurements",
        exp.kind,
        len(exp.identification),
        len(exp.verification),
    )
    print(f"wrote {args.out}/" + ", ".join(files))
    return 0


def run_prepare(args: argparse.Namespace) -> int:
    """``pincal prepare``."""
    from pincal.io.transaction import Outputs
    from pincal.kinds.pose_set import pose_set_csv
    from pincal.measurement.config import default_config_path, load_config
    from pincal.measurement.encoders import read_encoder_csv
    from pincal.measurement.sync import prepare
    from pincal.measurement.tracker import read_tracker_csv
    from pincal.model.robot import load_linkage

    outputs = Outputs((args.encoders, args.tracker, args.config or default_config_path()))
    outputs.file(args.output)
    config = load_config(args.config)
    joints = tuple(config.encoders)
    robot = load_linkage()
    if set(joints) == set(robot.joint_names):
        joints = robot.joint_names
    enc = read_encoder_csv(args.encoders, joints)
    trk = read_tracker_csv(args.tracker)
    result = prepare(
        enc,
        trk,
        config,
        joints,
        lag=args.lag,
        from_markers=args.from_markers,
        robot=robot if joints == robot.joint_names else None,
    )
    with outputs.transaction():
        outputs.write_text(args.output, pose_set_csv(result.poses))
    print(result.summary(), file=sys.stderr if outputs.stdout_taken else sys.stdout)
    log.info("wrote %d poses to %s", len(result.poses), args.output)
    return 0


def run_import_mocap(args: argparse.Namespace) -> int:
    """``pincal import-mocap``."""
    from pincal.io.transaction import Outputs
    from pincal.kinds.pose_set import pose_set_csv
    from pincal.measurement.mocap import check_rigid, read_mocap_csv, to_pose_set

    outputs = Outputs((args.csv,))
    outputs.file(args.output)
    try:
        points = tuple(int(p) for p in args.points.split(","))
    except ValueError:
        raise UsageError(f"--points {args.points!r}: expected point numbers like 1 or 1,2,3,4") from None
    postures = read_mocap_csv(args.csv)
    check_rigid(postures)
    poses = to_pose_set(postures, points, noise=args.marker_noise)
    with outputs.transaction():
        outputs.write_text(args.output, pose_set_csv(poses))
    kind = "position-only" if poses.position_only else "full-pose"
    log.info("wrote %d %s poses with joints %s to %s", len(poses), kind, ", ".join(poses.joint_names), args.output)
    return 0


def run_base_frame(args: argparse.Namespace) -> int:
    """``pincal base-frame``."""
    from pincal.calibration.base_frame import estimate_base_frame
    from pincal.kinds.pose_set import read_pose_set
    from pincal.model.calibration_model import CalibrationModel
    from pincal.model.parameters import BASE_NAMES, base_values
    from pincal.model.presets import paper_preset
    from pincal.model.robot import load_linkage

    robot = load_linkage()
    poses = read_pose_set(args.poses, robot.joint_names)
    est = estimate_base_frame(CalibrationModel(robot, paper_preset(robot)), poses)
    print(est.summary())
    v = base_values(est.fit)
    print("use with: pincal calibrate ... --base " + ",".join(f"{v[k]:.6f}" for k in BASE_NAMES))
    return 0
