"""``pincal calibrate``: identify kinematic parameters from a pose set."""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

from pincal.cli.common import add_common, add_robot, formatter, load_cli_robot, positive
from pincal.exceptions import UsageError

if TYPE_CHECKING:
    from pincal.calibration.pipeline import Calibration
    from pincal.estimation.options import AnalysisOptions, SolverOptions, WorkspaceOptions
    from pincal.io.transaction import Outputs
    from pincal.measurement.config import MeasurementConfig

log = logging.getLogger("pincal")

EPILOG = """units: SI in every file (m, rad; pixels in px), quaternions scalar-last (qx,qy,qz,qw);
  tables in mm and mrad.

exit statuses: 0 success; 1 bad data (file, row, column named); 2 usage error;
  3 only with --check: the solver did not converge or the calibrated model is worse than
  the nominal one on the verification poses; 130 interrupted; 143 terminated (SIGTERM).

examples:
  pincal calibrate poses.csv --verify verify.csv --json result.json
  pincal calibrate planes.csv camera.csv --robot ur5 --preset placements --verify check.csv
  pincal calibrate ur5.csv --verify ur5_check.csv --robot ur5 --urdf ur5_cal.urdf --delta ur5_cal.yaml --check
  pincal calibrate train.csv --verify valid.csv --robot tiago.urdf --frame arm_7_link \\
      --preset placements --regularize workspace"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the command."""
    p = sub.add_parser(
        "calibrate",
        help="identify kinematic parameters from measurements of any kind",
        formatter_class=formatter,
        epilog=EPILOG,
    )
    p.add_argument(
        "files",
        type=Path,
        nargs="*",
        metavar="FILE",
        help="measurement CSVs: pose sets (pose,<joints>,x,y,z[,qx,qy,qz,qw]) or any kind's file "
        "(config,<joints>,...: points, plane, sphere, pixels, distance; docs/formats.md), each with its "
        "TOML beside it, calibrated together",
    )
    p.add_argument(
        "--measurements",
        type=Path,
        nargs="+",
        default=[],
        metavar="FILE",
        help="more measurement CSVs of any kind (the same as giving them as FILE)",
    )
    p.add_argument(
        "--verify",
        type=Path,
        nargs="+",
        default=[],
        metavar="FILE",
        help="verification CSVs (scored, not fitted): pose sets, or files of the identification's kinds "
        "seeing the same objects",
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
        "identification poses), offsets, placements, registration, compliance (placements plus each joint's sag "
        "under gravity, 1 / stiffness) or a .toml file",
    )
    p.add_argument(
        "--base",
        default=None,
        help="nominal base frame: 'paper' (eq. 13; linkage default), 'auto' (registered "
        "from the data; default elsewhere) or X,Y,Z,Rx,Ry,Rz in m and rad",
    )
    p.add_argument(
        "--method",
        default="auto",
        choices=("auto", "lm", "trf"),
        help="solver: lm (Levenberg-Marquardt), trf (scipy's trust region, any loss); auto: lm for the "
        "linear loss, trf for a robust one",
    )
    p.add_argument(
        "--loss",
        default="auto",
        choices=("auto", "linear", "huber", "soft_l1", "cauchy"),
        help="auto (default): least squares, solved again with the Cauchy loss when outliers are found; "
        "linear: plain least squares; huber, soft_l1, cauchy: that robust loss (trf) at --f-scale",
    )
    p.add_argument("--f-scale", type=positive, default=1e-3, help="robust loss scale [m], > 0")
    p.add_argument(
        "--payload",
        type=_payload,
        default=None,
        metavar="MASS[,X,Y,Z]",
        help="a point mass the URDF does not describe [kg], at x, y, z [m] in the measured frame (default: none; "
        "centre 0,0,0): its weight joins the gravity torques that --preset compliance multiplies",
    )
    p.add_argument(
        "--noise",
        default="auto",
        metavar="auto|uniform|CONFIG.toml",
        help="the pose sets' noise model. auto (default): their covariance columns (pincal prepare writes "
        "them); without them, for the linkage, its tracker's marker noise through both tools (robot/linkage.toml "
        "[noise]); elsewhere every pose alike. uniform: every pose alike (positions and rotations times "
        "--length), covariance columns ignored. CONFIG.toml: a measurement config whose [noise] marker_rms and "
        "tools 'reference' and 'platform' give each pose's covariance",
    )
    p.add_argument(
        "--length",
        type=positive,
        default=None,
        help="characteristic length weighting rotation errors [m/rad], > 0 (default: 0.1)",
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
    """What the command writes (one option per exporter), and --check."""
    from pincal.outputs.exporters import EXPORTERS

    for e in EXPORTERS:
        p.add_argument(f"--{e.name}", type=Path, metavar=e.metavar, help=f"write {e.help}")
    p.add_argument(
        "--show-fixed",
        action="store_true",
        help="list fixed and not-identifiable parameters as rows of the parameter table (default: one line each joint)",
    )
    p.add_argument(
        "--check",
        action="store_true",
        help="exit with status 3 when the solver did not converge or the calibrated model is worse "
        "than the nominal one on the verification data (for scripts and CI)",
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


def _payload(text: str) -> tuple[float, tuple[float, float, float]]:
    """``--payload MASS[,X,Y,Z]``: kilograms, then metres in the measured frame."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected MASS or MASS,X,Y,Z (kg, m)") from None
    if len(values) not in (1, 4) or not all(math.isfinite(v) for v in values) or not 0 <= values[0] < 1000:
        raise argparse.ArgumentTypeError(f"{text!r}: expected MASS in [0, 1000) kg, optionally ,X,Y,Z in m")
    centre = (values[1], values[2], values[3]) if len(values) == 4 else (0.0, 0.0, 0.0)
    return values[0], centre


def _noise(value: str) -> str | MeasurementConfig:
    """``--noise``: a mode, or the noise model of a measurement config."""
    from pincal.calibration.pipeline import NOISE_MODES
    from pincal.measurement.config import load_config

    if value in NOISE_MODES:
        return value
    if not value.endswith(".toml"):
        raise UsageError(f"--noise {value!r}: expected auto, uniform or a measurement config (.toml)")
    config = load_config(value)
    if config.noise is None:
        raise UsageError(
            f"--noise {value}: the config has no [noise] marker_rms, or no tools 'reference' and 'platform'"
        )
    return config


def _options(
    args: argparse.Namespace, joint_names: tuple[str, ...]
) -> tuple[SolverOptions, AnalysisOptions, WorkspaceOptions | None]:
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


def plan_outputs(args: argparse.Namespace, extra_inputs: tuple | list = ()) -> Outputs:
    """Every input and output of the command, checked before any work (``extra_inputs``: more files read)."""
    from pincal.io.transaction import Outputs
    from pincal.model.robot import robot_file
    from pincal.outputs.exporters import EXPORTERS, report_files

    preset = Path(args.preset) if args.preset and Path(args.preset).is_file() else None
    outputs = Outputs((*_files(args), *args.verify, args.workspace, preset, robot_file(args.robot), *extra_inputs))
    for e in EXPORTERS:
        target = getattr(args, e.name)
        if target is None:
            continue
        if e.folder:
            outputs.folder(target, report_files())
        else:
            outputs.file(target)
            for sibling in e.siblings(target):  # written only when needed, checked now
                outputs.file(sibling)
    return outputs


def _files(args: argparse.Namespace) -> list[Path]:
    """The identification files: the positional ones, then ``--measurements``."""
    return [*args.files, *args.measurements]


def _settings_files(files: list[Path]) -> list[Path]:
    """The TOML beside each CSV that has one (an input too: never overwritten, hashed)."""
    return [t for t in (f.with_suffix(".toml") for f in files) if t.is_file()]


def _inputs(args: argparse.Namespace, robot_path: Path) -> list[dict]:
    from pincal.calibration.result_file import file_inputs

    files = _files(args)
    roles: dict[str, Path | None] = {}
    for k, f in enumerate(files):
        roles["poses" if len(files) == 1 else f"measurements {k + 1}"] = f
    for k, f in enumerate(args.verify):
        roles["verify" if len(args.verify) == 1 else f"verify {k + 1}"] = f
    for k, f in enumerate(_settings_files([*files, *args.verify])):
        roles[f"settings {k + 1}"] = f
    preset = Path(args.preset) if args.preset and Path(args.preset).is_file() else None
    roles.update(robot=robot_path, preset=preset, workspace=args.workspace)
    return file_inputs(roles)


def run(args: argparse.Namespace) -> int:
    """Run the command: read, one library call (:func:`pincal.run_calibration`), print, one output transaction."""
    from pincal.calibration.pipeline import robot_for_joints, run_calibration
    from pincal.kinds.registry import read_measurements
    from pincal.model.calibration_model import DEFAULT_LENGTH

    files = _files(args)
    if not files:
        raise UsageError("give the measurement files (a pose set, or any kind's CSV; docs/formats.md)")
    base = parse_base(args.base)
    noise_config = [Path(args.noise)] if args.noise not in ("auto", "uniform") else []
    outputs = plan_outputs(args, extra_inputs=_settings_files([*files, *args.verify]) + noise_config)
    measurements, verify = read_measurements(files, args.verify)
    robot = load_cli_robot(args, measurements[0].joint_names)
    robot = robot_for_joints(robot, measurements[0].joint_names, measurements[0].source, logging.DEBUG)
    solver, analysis, workspace = _options(args, robot.joint_names)
    inputs = _inputs(args, robot.urdf_path) if _writes_files(args) else []
    t0 = time.perf_counter()
    run = run_calibration(
        measurements,
        verify,
        robot=robot,
        preset=args.preset,
        base=base,
        length=args.length or DEFAULT_LENGTH,
        solver=solver,
        analysis=analysis,
        workspace=workspace,
        allow_outside_limits=args.allow_outside_limits,
        noise=_noise(args.noise),
        payload=args.payload,
        geometry_only=bool(args.urdf or args.delta),
    )
    result = run.result
    log.info("      calibrated in %.1f s (solver %.1f s)", time.perf_counter() - t0, result.solver.seconds)
    # the paper's table numbering and values for the paper's protocol only (its preset and base frame)
    paper = robot.name == "linkage" and result.parameters.name == "paper" and run.setup.base == "paper"
    console = sys.stderr if outputs.stdout_taken else sys.stdout
    if not args.quiet:
        _print_tables(run, paper, args, console)
    _write_outputs(args, run, paper, outputs, inputs)
    concerns = result.concerns()
    undetermined = result.excitation is not None and result.excitation.undetermined
    for k, text in enumerate(concerns):  # (the undetermined data come first; shown with --quiet too)
        headline = "CALIBRATION UNDETERMINED" if undetermined and k == 0 else "CALIBRATION DID NOT HELP"
        log.warning("%s: %s", headline, text, extra={"always": True})
    if args.quiet:
        print(run.verdict().summary(), file=console)
    else:  # (after the tables: the answer, its flagged poses and what next)
        print("\n" + run.verdict().summary(), file=console)
    return 3 if concerns and args.check else 0


def _print_tables(run: Calibration, paper: bool, args: argparse.Namespace, console: TextIO) -> None:
    from pincal.outputs.tables import all_tables, block_table

    result = run.result
    if run.choice is not None:
        print(run.choice.summary() + "\n", file=console)
    print(all_tables(result, paper=paper, show_fixed=args.show_fixed, detail=args.verbose), file=console)
    if result.blocks:
        print(block_table(result), file=console)
    if result.workspace_prior is not None:
        print(result.workspace_prior.summary(), file=console)


def _writes_files(args: argparse.Namespace) -> bool:
    """Whether any output file is asked."""
    from pincal.outputs.exporters import EXPORTERS

    return any(getattr(args, e.name) is not None for e in EXPORTERS)


def _write_outputs(
    args: argparse.Namespace, run: Calibration, paper: bool, outputs: Outputs, inputs: list[dict]
) -> None:
    """Render every output asked first, then write them all in one transaction."""
    if not _writes_files(args):
        return  # tables only: no document, and none of the output modules imported
    from pincal.io.progress import stage
    from pincal.outputs.exporters import EXPORTERS, Context

    ctx = Context(run, inputs, paper)
    files: dict[Path, bytes] = {}
    for e in EXPORTERS:
        target = getattr(args, e.name)
        if target is not None:
            with stage(f"writing --{e.name} {target}"):
                rendered = e.render(ctx, target)
            for rel, data in rendered.items():
                files[(target / rel if e.folder else target.with_name(rel)) if rel else target] = data
    with outputs.transaction():
        for path, data in files.items():
            outputs.write_bytes(path, data)
    for e in EXPORTERS:
        target = getattr(args, e.name)
        if target is not None and str(target) != "-":
            log.info("wrote %s", target / "report.html" if e.folder else target)
