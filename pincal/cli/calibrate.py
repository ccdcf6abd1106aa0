"""``pincal calibrate``: identify kinematic parameters from a pose set."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from pincal.cli.common import add_common, add_robot, formatter, heartbeat, positive
from pincal.exceptions import DataError, UsageError

log = logging.getLogger("pincal")

EPILOG = """units: pose sets in m and rad, quaternions scalar-last (qx,qy,qz,qw); tables in mm and mrad.

exit statuses: 0 success; 1 bad data (file, row, column named); 2 usage error;
  3 only with --check: the solver did not converge or the calibrated model is worse than
  the nominal one on the verification poses; 130 interrupted; 143 terminated (SIGTERM).

examples:
  pincal calibrate poses.csv --verify verify.csv --json result.json
  pincal calibrate ur5.csv --verify ur5_check.csv --robot ur5 --urdf ur5_cal.urdf --delta ur5_cal.yaml --check
  pincal calibrate train.csv --verify valid.csv --robot tiago.urdf --frame arm_7_link \\
      --preset placements --regularize workspace"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the command."""
    p = sub.add_parser(
        "calibrate", help="identify kinematic parameters from a pose set", formatter_class=formatter, epilog=EPILOG
    )
    p.add_argument(
        "poses", type=Path, nargs="?", help="pose-set CSV (pose,<joints>,x,y,z[,qx,qy,qz,qw]) or a measurement-kind CSV"
    )
    p.add_argument(
        "--verify", type=Path, help="verification pose-set CSV (scored, not fitted), or a measurement-kind CSV"
    )
    p.add_argument(
        "--measurements",
        type=Path,
        nargs="+",
        default=None,
        metavar="FILE",
        help="measurement CSVs of any kind (pose, point, points, plane, sphere, pixels; docs/formats.md), "
        "each with its TOML beside it, calibrated together",
    )
    add_robot(p)
    _add_model_arguments(p)
    _add_output_arguments(p)
    add_common(p)


def _add_model_arguments(p: argparse.ArgumentParser) -> None:
    """The model and the solve: preset, base, solver, loss, weighting, regularisation."""
    p.add_argument(
        "--preset",
        default=None,
        help="paper (linkage default), auto (default elsewhere: chosen by cross-validation on the "
        "identification poses), offsets, placements, registration or a .toml file",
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
    p.add_argument("--f-scale", type=positive, default=1e-3, help="robust loss scale [m], > 0")
    p.add_argument(
        "--length",
        type=positive,
        default=None,
        help="characteristic length weighting rotation errors [m/rad], > 0 (default 0.1)",
    )
    p.add_argument(
        "--strict", action="store_true", help="refuse rank-deficient parameter sets instead of fixing a minimal subset"
    )
    p.add_argument(
        "--regularize",
        default="none",
        choices=("none", "workspace"),
        help="'workspace': shrink the directions the poses barely excite but the workspace does "
        "(empirical-Bayes prior, strength from the data; see pincal.calibration.workspace_prior)",
    )
    p.add_argument(
        "--workspace",
        type=Path,
        default=None,
        help="with --regularize workspace: CSV of the configurations where the robot will work "
        "(one column per joint, e.g. a pose set; default: 1000 samples in the joint limits)",
    )
    p.add_argument(
        "--allow-outside-limits",
        action="store_true",
        help="accept joint readings outside the URDF's joint limits (refused by default)",
    )


def _add_output_arguments(p: argparse.ArgumentParser) -> None:
    """What the command writes, and --check."""
    p.add_argument("--json", type=Path, help="write the result JSON here ('-': standard output)")
    p.add_argument(
        "--urdf",
        type=Path,
        help="write the calibrated URDF here (source kept as it was; the measured frame pincal_tool, "
        "the measurement frame pincal_reference)",
    )
    p.add_argument("--delta", type=Path, help="write the calibration as a YAML delta on the source (docs/ros.md) here")
    p.add_argument("--csv", type=Path, help="write the parameters as CSV here")
    p.add_argument("--report", type=Path, help="write report.md, report.html and plots/ into this folder")
    p.add_argument("--show-fixed", action="store_true", help="list fixed parameters in the parameter table")
    p.add_argument(
        "--check",
        action="store_true",
        help="exit with status 3 when the solver did not converge or the calibrated model is worse "
        "than the nominal one on the verification poses (for scripts and CI)",
    )


def parse_base(text: str | None) -> str | dict[str, float] | None:
    """``--base``: None (the preset's default), ``paper``, ``auto`` or six numbers.

    Raises:
        UsageError: Anything else.
    """
    from pincal.model.parameters import BASE_NAMES

    if text is None or text in ("paper", "auto"):
        return text
    try:
        values = [float(x) for x in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 6 or not all(v == v and abs(v) != float("inf") for v in values):
        raise UsageError(f"--base {text!r}: expected paper, auto or six finite numbers X,Y,Z,Rx,Ry,Rz")
    return dict(zip(BASE_NAMES, values, strict=True))


def _options(args: argparse.Namespace, joint_names: tuple[str, ...]):
    from pincal.estimation.options import AnalysisOptions, SolverOptions, WorkspaceOptions

    workspace = None
    if args.workspace is not None and args.regularize != "workspace":
        raise UsageError("--workspace needs --regularize workspace")
    if args.regularize == "workspace":
        q = None
        if args.workspace is not None:
            from pincal.calibration.workspace_prior import read_configurations

            q = read_configurations(args.workspace, joint_names)
        workspace = WorkspaceOptions(configurations=q)
    solver = SolverOptions(method=args.method, loss=args.loss, f_scale=args.f_scale)
    return solver, AnalysisOptions(strict=args.strict), workspace


def plan_outputs(args: argparse.Namespace, extra_inputs: tuple | list = ()):
    """Every input and output of the command, checked before any work (``extra_inputs``: more files read)."""
    from pincal.io.transaction import Outputs
    from pincal.model.robot import robot_file

    preset = Path(args.preset) if args.preset and Path(args.preset).is_file() else None
    outputs = Outputs((args.poses, args.verify, args.workspace, preset, robot_file(args.robot), *extra_inputs))
    outputs.file(args.json)
    outputs.file(args.urdf)
    outputs.file(args.delta)
    outputs.file(args.csv)
    if args.report:
        from pincal.outputs.report import REPORT_FILES

        outputs.folder(args.report, REPORT_FILES)
    return outputs


def _inputs(args: argparse.Namespace, robot_path: Path) -> list[dict]:
    from pincal.calibration.result_file import file_inputs

    preset = Path(args.preset) if args.preset and Path(args.preset).is_file() else None
    return file_inputs(
        {
            "poses": args.poses,
            "verify": args.verify,
            "robot": robot_path,
            "preset": preset,
            "workspace": args.workspace,
        }
    )


def run(args: argparse.Namespace) -> int:
    """Run the command."""
    from pincal.calibration.pipeline import robot_for_joints, run_calibration
    from pincal.cli import kinds
    from pincal.kinds.pose_set import read_pose_set
    from pincal.model.calibration_model import DEFAULT_LENGTH
    from pincal.model.robot import load_robot
    from pincal.outputs.tables import all_tables

    if kinds.wanted(args):
        return kinds.run(args, plan_outputs, _options, _write_outputs)
    if args.poses is None:
        raise UsageError("give the pose-set CSV (or --measurements FILE ...)")
    base = parse_base(args.base)
    outputs = plan_outputs(args)
    robot = load_robot(args.robot, args.frame)
    poses = read_pose_set(args.poses)
    verify = read_pose_set(args.verify) if args.verify else None
    if verify is not None and sorted(verify.joint_names) != sorted(poses.joint_names):
        raise DataError(
            f"joint columns {', '.join(verify.joint_names)} differ from {args.poses}'s {', '.join(poses.joint_names)}",
            verify.source,
        )
    robot = robot_for_joints(robot, poses.joint_names, poses.source)
    solver, analysis, workspace = _options(args, robot.joint_names)
    # the inputs' checksums (provenance of the written files), taken before the work
    inputs = _inputs(args, robot.urdf_path) if _writes_files(args) else []
    t0 = time.perf_counter()
    with heartbeat("calibrating"):
        run = run_calibration(
            poses,
            verify,
            robot=robot,
            preset=args.preset,
            base=base,
            length=args.length or DEFAULT_LENGTH,
            solver=solver,
            analysis=analysis,
            workspace=workspace,
            allow_outside_limits=args.allow_outside_limits,
        )
    result = run.result
    log.info("      calibrated in %.1f s (solver %.1f s)", time.perf_counter() - t0, result.solver.seconds)
    paper = robot.name == "linkage" and result.parameters.name == "paper"
    console = sys.stderr if outputs.stdout_taken else sys.stdout
    if run.choice is not None:
        print(run.choice.summary() + "\n", file=console)
    print(all_tables(result, paper=paper, show_fixed=args.show_fixed), file=console)
    if result.workspace_prior is not None:
        print(result.workspace_prior.summary(), file=console)
    _write_outputs(args, run, paper, outputs, inputs)
    concerns = result.concerns()
    for text in concerns:
        log.warning("CALIBRATION DID NOT HELP: %s", text)
    return 3 if concerns and args.check else 0


def _writes_files(args: argparse.Namespace) -> bool:
    """Whether any output file (JSON, CSV, URDF, delta, report) is asked."""
    return bool(args.json or args.csv or args.urdf or args.delta or args.report)


def _write_outputs(args: argparse.Namespace, run, paper: bool, outputs, inputs: list[dict]) -> None:
    """Compute every output first, then write them all in one transaction."""
    if not _writes_files(args):
        return  # tables only: no document, and none of the output modules imported
    from pincal.calibration.result_file import pincal_version, result_json
    from pincal.outputs.report import parameters_csv, render_report
    from pincal.outputs.urdf import calibrated_urdf, note_meshes

    result = run.result
    document = result_json(result, calibration=run, inputs=inputs) if args.json or args.report else ""
    files: dict[Path, bytes] = {}
    if args.json:
        files[args.json] = document.encode("utf-8")
    if args.csv:
        files[args.csv] = parameters_csv(result).encode("utf-8")
    if args.urdf or args.delta:
        exported = calibrated_urdf(result)
        if args.urdf:
            note_meshes(exported, args.urdf)
            files[args.urdf] = exported.text.encode("utf-8")
        if args.delta:
            files[args.delta] = exported.delta_yaml(run.setup.robot, pincal_version()).encode("utf-8")
    if args.report:
        import json

        for rel, data in render_report(result, paper=paper, document=json.loads(document), choice=run.choice).items():
            files[args.report / rel] = data
    with outputs.transaction():
        for path, data in files.items():
            outputs.write_bytes(path, data)
    for path in (args.json, args.csv, args.urdf, args.delta):
        if path is not None and str(path) != "-":
            log.info("wrote %s", path)
    if args.report:
        log.info("wrote %s", args.report / "report.html")
