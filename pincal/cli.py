"""The ``pincal`` command line.

Errors are one line on stderr: exit code 2 for usage errors, 1 for data errors; ``--debug``
shows the traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import sys
import threading
import time
import traceback
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path

from pincal.exceptions import PincalError, UsageError

log = logging.getLogger("pincal")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(f"{self.prog}: {message}")


def _fmt(prog: str) -> argparse.HelpFormatter:
    return argparse.RawDescriptionHelpFormatter(prog, max_help_position=32)


def _add_common(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("-q", "--quiet", action="store_true", help="print only errors and results")
    g.add_argument("-v", "--verbose", action="store_true", help="print progress details")
    p.add_argument("--debug", action="store_true", help="show tracebacks on errors")


def _robot_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="linkage", help="linkage (default), ur5, panda or the path of a .urdf file")
    p.add_argument("--frame", default=None, help="measured frame (default: the robot's end frame)")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every command."""
    parser = _Parser(prog="pincal", description="Pinocchio-based kinematic calibration.", formatter_class=_fmt)
    _add_common(parser)
    sub = parser.add_subparsers(dest="command", parser_class=_Parser, metavar="COMMAND")

    p = sub.add_parser(
        "demo",
        help="the paper's experiment end to end on the virtual testbed",
        formatter_class=_fmt,
        epilog="example:\n  pincal demo --out pincal-demo",
    )
    p.add_argument("--out", type=Path, default=Path("pincal-demo"), help="output folder")
    p.add_argument("--seed", type=int, default=2008, help="random seed of the testbed")
    p.add_argument("--poses", type=int, default=60, help="identification poses")
    p.add_argument("--verify", type=int, default=49, help="verification poses")
    _add_common(p)

    p = sub.add_parser(
        "calibrate",
        help="identify kinematic parameters from a pose set",
        formatter_class=_fmt,
        epilog="examples:\n  pincal calibrate poses.csv --verify verify.csv --json result.json\n"
        "  pincal calibrate ur5.csv --robot ur5 --preset placements\n"
        "  pincal calibrate train.csv --verify valid.csv --robot tiago.urdf --frame arm_7_link \\\n"
        "      --preset placements --regularize workspace",
    )
    p.add_argument("poses", type=Path, help="pose-set CSV (pose,<joints>,x,y,z[,qx,qy,qz,qw])")
    p.add_argument("--verify", type=Path, help="verification pose-set CSV (scored, not fitted)")
    _robot_args(p)
    p.add_argument(
        "--preset", default=None, help="paper (linkage default), offsets, placements, registration or a .toml file"
    )
    p.add_argument(
        "--base",
        default=None,
        help="nominal base frame: 'paper' (eq. 13; linkage default), 'auto' (registered "
        "from the data; default elsewhere) or X,Y,Z,Rx,Ry,Rz in m and rad",
    )
    p.add_argument("--method", default="auto", choices=("auto", "lm", "trf"), help="solver")
    p.add_argument(
        "--loss", default="linear", choices=("linear", "huber", "soft_l1", "cauchy"), help="robust loss (trf)"
    )
    p.add_argument("--f-scale", type=float, default=1e-3, help="robust loss scale [m]")
    p.add_argument(
        "--length",
        type=float,
        default=None,
        help="characteristic length weighting rotation errors [m/rad] (default 0.1)",
    )
    p.add_argument(
        "--strict", action="store_true", help="refuse rank-deficient parameter sets instead of fixing a minimal subset"
    )
    p.add_argument(
        "--regularize",
        default="none",
        choices=("none", "workspace"),
        help="'workspace': shrink the directions the poses barely excite but the workspace does "
        "(empirical-Bayes prior, strength from the data; see pincal.workspace)",
    )
    p.add_argument(
        "--workspace",
        type=Path,
        default=None,
        help="with --regularize workspace: CSV of the configurations where the robot will work "
        "(one column per joint, e.g. a pose set; default: 1000 samples in the joint limits)",
    )
    p.add_argument("--json", type=Path, help="write the result JSON here")
    p.add_argument("--urdf", type=Path, help="write the calibrated URDF here")
    p.add_argument("--csv", type=Path, help="write the parameters as CSV here")
    p.add_argument("--report", type=Path, help="write report.md, report.html and plots/ into this folder")
    p.add_argument("--show-fixed", action="store_true", help="list fixed parameters in Table 4")
    _add_common(p)

    p = sub.add_parser(
        "view",
        help="meshcat view: calibrated robot beside the nominal ghost, measured frames",
        formatter_class=_fmt,
        epilog="examples:\n  pincal view result.json --poses verify.csv --html view.html\n"
        "  pincal view result.json            # serves on 127.0.0.1 and prints the URL",
    )
    p.add_argument("result", type=Path, help="result JSON of pincal calibrate")
    p.add_argument("--poses", type=Path, help="pose set to show (measured frames and errors)")
    p.add_argument("--html", type=Path, help="write an offline page instead of serving")
    _add_common(p)

    p = sub.add_parser(
        "simulate",
        help="write the raw logs of a simulated experiment (virtual testbed)",
        formatter_class=_fmt,
        epilog="example:\n  pincal simulate --out sim --seed 1 --poses 60 --verify 49",
    )
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument("--poses", type=int, default=60, help="identification poses")
    p.add_argument("--verify", type=int, default=49, help="verification poses")
    _add_common(p)

    p = sub.add_parser(
        "prepare",
        help="raw encoder and tracker logs -> pose set",
        formatter_class=_fmt,
        epilog="example:\n  pincal prepare --encoders sim/identification/encoders.csv \\\n"
        "      --tracker sim/identification/tracker.csv --config sim/config.toml -o poses.csv",
    )
    p.add_argument("--encoders", type=Path, required=True, help="encoder log CSV (time_s,<joints>)")
    p.add_argument("--tracker", type=Path, required=True, help="tracker CSV (NDI layout)")
    p.add_argument("--config", type=Path, default=None, help="encoders/tools TOML (default robot/linkage.toml)")
    p.add_argument("--lag", type=float, default=None, help="known lag t_tracker - t_daq [s] (default: estimated)")
    p.add_argument("-o", "--output", type=Path, required=True, help="pose-set CSV to write")
    p.add_argument(
        "--from-markers",
        action="store_true",
        help="recompute each tool pose from its marker positions (tool definitions of --config)",
    )
    _add_common(p)

    p = sub.add_parser(
        "import-mocap",
        help="motion-capture postures (FIGAROH TIAGo layout) -> pose set",
        formatter_class=_fmt,
        epilog="examples:\n  pincal import-mocap qualisys.csv -o points.csv            # point 1 only\n"
        "  pincal import-mocap qualisys.csv -o poses.csv --points 1,2,3,4  # full hand pose",
    )
    p.add_argument("csv", type=Path, help="mocap CSV (x1,y1,z1,...,<joints>,...)")
    p.add_argument("-o", "--output", type=Path, required=True, help="pose-set CSV to write")
    p.add_argument("--points", default="1", help="'1' (position-only) or '1,2,3,4' (full pose)")
    _add_common(p)

    p = sub.add_parser(
        "base-frame",
        help="nominal base frame A_0,F200 from the known poses of Table 2 (eq. 12)",
        formatter_class=_fmt,
        epilog="example:\n  pincal base-frame base_poses.csv",
    )
    p.add_argument("poses", type=Path, help="pose set of the known poses")
    _add_common(p)
    return parser


def cmd_simulate(args: argparse.Namespace) -> int:
    """``pincal simulate``."""
    from pincal.testbed import simulate  # noqa: PLC0415

    if args.poses < 1 or args.verify < 0:
        raise UsageError("--poses must be >= 1 and --verify >= 0")
    rec = simulate(args.out, seed=args.seed, n_poses=args.poses, n_verify=args.verify)
    for run, r in rec["runs"].items():
        log.info("%s: %d static poses, %.0f s, lag %.3f s", run, len(r["targets_q"]), r["duration_s"], r["lag_s"])
    print(f"wrote {args.out}/config.toml, truth.json and identification/, verification/, base/ logs")
    return 0


def cmd_prepare(args: argparse.Namespace) -> int:
    """``pincal prepare``."""
    from pincal.measurement.config import load_config  # noqa: PLC0415
    from pincal.measurement.encoders import read_encoder_csv  # noqa: PLC0415
    from pincal.measurement.sync import prepare  # noqa: PLC0415
    from pincal.measurement.tracker import read_tracker_csv  # noqa: PLC0415
    from pincal.poses import write_pose_set  # noqa: PLC0415
    from pincal.robot import load_linkage  # noqa: PLC0415

    config = load_config(args.config)
    joints = tuple(config.encoders)
    robot = load_linkage()
    if set(joints) == set(robot.joint_names):
        joints = robot.joint_names
    enc = read_encoder_csv(args.encoders, joints)
    trk = read_tracker_csv(args.tracker)
    result = prepare(enc, trk, config, joints, lag=args.lag, from_markers=args.from_markers)
    write_pose_set(args.output, result.poses, inputs=(args.encoders, args.tracker))
    print(result.summary())
    print(f"wrote {len(result.poses)} poses to {args.output}")
    return 0


def cmd_import_mocap(args: argparse.Namespace) -> int:
    """``pincal import-mocap``."""
    from pincal.measurement.mocap import check_rigid, read_mocap_csv, to_pose_set  # noqa: PLC0415
    from pincal.poses import write_pose_set  # noqa: PLC0415

    try:
        points = tuple(int(p) for p in args.points.split(","))
    except ValueError:
        raise UsageError(f"--points {args.points!r}: expected point numbers like 1 or 1,2,3,4") from None
    postures = read_mocap_csv(args.csv)
    check_rigid(postures)
    poses = to_pose_set(postures, points)
    write_pose_set(args.output, poses, inputs=(args.csv,))
    kind = "position-only" if poses.position_only else "full-pose"
    print(f"wrote {len(poses)} {kind} poses with joints {', '.join(poses.joint_names)} to {args.output}")
    return 0


def cmd_base_frame(args: argparse.Namespace) -> int:
    """``pincal base-frame``."""
    from pincal.calibration_model import CalibrationModel  # noqa: PLC0415
    from pincal.measurement.base_frame import estimate_base_frame  # noqa: PLC0415
    from pincal.poses import read_pose_set  # noqa: PLC0415
    from pincal.presets import base_to_rpy, paper_preset  # noqa: PLC0415
    from pincal.robot import load_linkage  # noqa: PLC0415

    robot = load_linkage()
    poses = read_pose_set(args.poses, robot.joint_names)
    est = estimate_base_frame(CalibrationModel(robot, paper_preset(robot)), poses)
    print(est.summary())
    v = base_to_rpy(est.fit)
    print("use with: pincal calibrate ... --base " + ",".join(f"{v[k]:.6f}" for k in ("X", "Y", "Z", "Rx", "Ry", "Rz")))
    return 0


def _setup_logging(args: argparse.Namespace) -> None:
    level = logging.WARNING if args.quiet else logging.DEBUG if args.verbose else logging.INFO
    logging.basicConfig(level=level, format="%(message)s", stream=sys.stderr, force=True)


@contextlib.contextmanager
def _heartbeat(what: str, every: float = 5.0) -> Iterator[None]:
    """Log ``still <what> (N s)`` every ``every`` seconds while the block runs: no step is silent for long."""
    done = threading.Event()
    t0 = time.perf_counter()

    def beat() -> None:
        while not done.wait(every):
            log.info("      still %s (%.0f s)", what, time.perf_counter() - t0)

    thread = threading.Thread(target=beat, name="pincal-heartbeat", daemon=True)
    thread.start()
    try:
        yield
    finally:
        done.set()
        thread.join()


def _parse_base(text: str | None, robot_name: str, preset: str) -> dict[str, float] | str:
    from pincal.presets import PAPER_BASE  # noqa: PLC0415

    if text is None:
        return dict(PAPER_BASE) if preset == "paper" else "auto"
    if text == "paper":
        return dict(PAPER_BASE)
    if text == "auto":
        return "auto"
    parts = text.split(",")
    try:
        values = [float(x) for x in parts]
    except ValueError:
        values = []
    if len(values) != 6:
        raise UsageError(f"--base {text!r}: expected paper, auto or six numbers X,Y,Z,Rx,Ry,Rz")
    return dict(zip(("X", "Y", "Z", "Rx", "Ry", "Rz"), values, strict=True))


def _robot_for(robot, path: Path):
    """The robot with the joints a pose set lacks held at their neutral value."""
    from pincal.exceptions import DataError  # noqa: PLC0415
    from pincal.poses import joint_columns  # noqa: PLC0415

    cols = joint_columns(path)
    unknown = [j for j in cols if j not in robot.joint_names]
    if unknown:
        raise DataError(
            f"joint columns {', '.join(unknown)} are not independent joints of robot {robot.name}; "
            f"the file has {', '.join(cols)}, the robot has {', '.join(robot.joint_names)}",
            str(path),
        )
    rest = tuple(j for j in robot.joint_names if j not in cols)
    if rest:
        log.info(
            "holding %d joints the pose set lacks at their neutral value (%s%s)",
            len(rest),
            ", ".join(rest[:5]),
            ", ..." if len(rest) > 5 else "",
        )
        robot = robot.with_locked(rest)
    return robot


def cmd_calibrate(args: argparse.Namespace) -> int:
    """``pincal calibrate``."""
    from pincal.calibrate import calibrate  # noqa: PLC0415
    from pincal.calibration_model import DEFAULT_LENGTH, CalibrationModel  # noqa: PLC0415
    from pincal.io_utils import write_text  # noqa: PLC0415
    from pincal.poses import read_pose_set  # noqa: PLC0415
    from pincal.presets import make_preset  # noqa: PLC0415
    from pincal.register import register  # noqa: PLC0415
    from pincal.result_io import result_to_dict  # noqa: PLC0415
    from pincal.robot import load_robot  # noqa: PLC0415
    from pincal.tables import all_tables  # noqa: PLC0415

    robot = load_robot(args.robot, args.frame)
    robot = _robot_for(robot, args.poses)
    poses = read_pose_set(args.poses, robot.joint_names)
    verify = read_pose_set(args.verify, robot.joint_names) if args.verify else None
    if verify is not None and verify.position_only != poses.position_only:
        raise UsageError("--verify must have the same kind of measurement (poses or points)")
    workspace = None
    if args.workspace is not None:
        if args.regularize != "workspace":
            raise UsageError("--workspace needs --regularize workspace")
        from pincal.workspace import read_configurations  # noqa: PLC0415

        workspace = read_configurations(args.workspace, robot.joint_names)
    preset = args.preset or ("paper" if robot.name == "linkage" else "offsets")
    base = _parse_base(args.base, robot.name, preset)
    given = None if isinstance(base, str) else base
    ps = make_preset(preset, robot, poses.position_only, given)
    model = CalibrationModel(robot, ps, args.length or DEFAULT_LENGTH)
    if base == "auto":
        ps = ps.with_nominal(register(model, poses), recenter_bounds=True)
        model = CalibrationModel(robot, ps, model.length)
        log.info(
            "nominal base and tool registered onto the data (%s)",
            ", ".join(f"{n}={ps[n].nominal:.4g}" for n in ("X", "Y", "Z", "Rx", "Ry", "Rz") if n in ps.names),
        )
    elif given is not None and preset != "paper":
        ps = ps.with_nominal(given, recenter_bounds=True)
        model = CalibrationModel(robot, ps, model.length)
    log.info(
        "calibrating %s (%s preset, %d free parameters) on %d poses",
        robot.name,
        ps.name,
        len(ps.free_names),
        len(poses),
    )
    t_cal = time.perf_counter()
    with warnings.catch_warnings(), _heartbeat("calibrating"):
        warnings.simplefilter("ignore")
        result = calibrate(
            model,
            poses,
            verify,
            method=args.method,
            loss=args.loss,
            f_scale=args.f_scale,
            strict=args.strict,
            regularize=args.regularize,
            workspace=workspace,
        )
    log.info("      calibrated in %.1f s (solver %.1f s)", time.perf_counter() - t_cal, result.solver.seconds)
    for note in result.warnings:
        log.warning("warning: %s", note)
    paper = robot.name == "linkage" and ps.name == "paper"
    print(all_tables(result, paper=paper))
    if result.workspace_prior is not None:
        print(result.workspace_prior.summary())
    inputs = tuple(p for p in (args.poses, args.verify, robot.urdf_path) if p)
    if args.json:
        doc = result_to_dict(result, args.robot, preset, poses.position_only)
        write_text(args.json, json.dumps(doc, indent=2) + "\n", inputs)
        log.info("wrote %s", args.json)
    if args.csv:
        from pincal.report import parameters_csv  # noqa: PLC0415

        write_text(args.csv, parameters_csv(result), inputs)
        log.info("wrote %s", args.csv)
    if args.urdf:
        from pincal.urdf_export import export_urdf  # noqa: PLC0415

        export_urdf(result, args.urdf)
        log.info("wrote %s", args.urdf)
    if args.report:
        from pincal.report import write_report  # noqa: PLC0415

        paths = write_report(result, args.report, paper=paper)
        log.info("wrote %s", paths["html"])
    return 0


def cmd_view(args: argparse.Namespace) -> int:
    """``pincal view``."""
    import numpy as np  # noqa: PLC0415
    import pinocchio as pin  # noqa: PLC0415

    from pincal.poses import read_pose_set  # noqa: PLC0415
    from pincal.result_io import load_result  # noqa: PLC0415
    from pincal.viewer import build_scene, linkage_view, meshcat_visualizer, write_static_html  # noqa: PLC0415

    loaded = load_result(args.result)
    model = loaded.model
    robot = model.robot
    measured = None
    if args.poses:
        poses = read_pose_set(args.poses, robot.joint_names)
        q = poses.q
        if not poses.position_only:
            B = model.base_pose(loaded.values)
            R = poses.rotation
            measured = [B * pin.SE3(R[i], poses.position[i]) for i in range(len(poses))]
    else:
        q = np.array([robot.random_configuration(np.random.default_rng(k), 0.1) for k in range(8)])
    scene = dict(
        robot=robot,
        nominal=model.apply(loaded.nominal),
        calibrated=model.apply(loaded.values),
        T_base_ref=model.base_pose(loaded.values),
        q=q,
        measured=measured,
        view=linkage_view() if robot.name == "linkage" else None,
    )
    if args.html:
        write_static_html(args.html, **scene)
        print(f"wrote {args.html} (offline page, {len(q)} poses)")
        return 0
    import time  # noqa: PLC0415

    with meshcat_visualizer() as vis:
        build_scene(vis, **scene)
        print(f"viewer at {vis.url()} (loopback only); Ctrl-C to stop")
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    """``pincal demo``."""
    from pincal.demo import run_demo  # noqa: PLC0415

    return run_demo(args.out, seed=args.seed, n_poses=args.poses, n_verify=args.verify)


COMMANDS = {
    "calibrate": cmd_calibrate,
    "demo": cmd_demo,
    "simulate": cmd_simulate,
    "prepare": cmd_prepare,
    "base-frame": cmd_base_frame,
    "view": cmd_view,
    "import-mocap": cmd_import_mocap,
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``pincal`` command."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return 2
        _setup_logging(args)
        return COMMANDS[args.command](args)
    except UsageError as exc:
        if debug:
            traceback.print_exc()
        print(f"pincal: error: {exc}", file=sys.stderr)
        return 2
    except PincalError as exc:
        if debug:
            traceback.print_exc()
        print(f"pincal: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("pincal: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 -- a bug, still one line unless --debug
        if debug:
            traceback.print_exc()
        print(
            f"pincal: internal error: {type(exc).__name__}: {exc} (rerun with --debug for the traceback)",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
