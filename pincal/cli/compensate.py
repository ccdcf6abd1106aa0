"""``pincal compensate``: corrected commands for a controller that keeps its nominal kinematics."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from pincal.cli.common import add_common, add_result_robot, at_least, formatter, heartbeat, positive
from pincal.exceptions import UsageError

#: The library's defaults (``pincal.compensation.compensate``), written here so that ``pincal --help`` does
#: not import the kinematics; ``tests/test_compensate.py`` checks they agree.
POSITION_TOLERANCE = 1e-4
ROTATION_TOLERANCE = 1e-3
MAX_ITERATIONS = 500
#: Bound of --max-iterations (each target may take that many solver iterations).
MOST_ITERATIONS = 100_000

log = logging.getLogger("pincal")

HELP = "corrected commands for a controller with the nominal kinematics"
DESCRIPTION = """Corrected commands for a controller that keeps its nominal kinematics (docs/compensation.md).
--joints: each configuration is corrected so that the calibrated robot puts the measured frame
where the nominal model put it. --poses: each target is solved on the calibrated model, and the
filtered target (the pose the nominal model maps to the corrected configuration) is written too."""

EPILOG = """Each target's status: ok (reached within the tolerances), not_reached (the closest pose the
robot can take is farther), at_limit (farther, with a joint on its limit), outside_limits (the
given configuration is outside the joint limits). Targets not reached are named on stderr and
stay in the output with their status; --check makes them exit with status 3.

examples:
  pincal compensate result.json --joints program.csv -o corrected.csv
  pincal compensate result.json --poses targets.csv -o filtered.csv --check
  pincal compensate result.json --joints program.csv --position-only -o corrected.csv
  pincal compensate result.json --joints program.csv -o corrected.script   # URScript movej program
  pincal compensate result.json --joints program.csv -o corrected.yaml     # JointTrajectory YAML"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the command."""
    p = sub.add_parser("compensate", help=HELP, description=DESCRIPTION, formatter_class=formatter, epilog=EPILOG)
    p.add_argument("result", type=Path, help="result JSON of pincal calibrate (--json)")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument(
        "--joints",
        type=Path,
        metavar="CONFIGURATIONS.csv",
        help="configurations commanded with the nominal model (config,<joints>): each is corrected so that "
        "the calibrated robot puts the measured frame where the nominal model said",
    )
    g.add_argument(
        "--poses",
        type=Path,
        metavar="TARGETS.csv",
        help="Cartesian targets of the measured frame in the measurement frame (config,x,y,z[,qx,qy,qz,qw] "
        "in m, scalar-last; optional joint columns: where to look for each)",
    )
    p.add_argument(
        "-o",
        "--output",
        type=Path,
        required=True,
        metavar="OUT.csv",
        help="output configurations CSV with errors and status ('-': stdout); .script/.urscript: a URScript "
        "movej program, .yaml/.yml: a trajectory_msgs/JointTrajectory (targets not reached are left out)",
    )
    p.add_argument(
        "--format",
        choices=("csv", "urscript", "trajectory"),
        default=None,
        help="output format (default: by the extension of -o; CSV for any other)",
    )
    p.add_argument("--position-only", action="store_true", help="match the position only (ignore orientations)")
    p.add_argument(
        "--position-tolerance",
        type=positive,
        metavar="M",
        default=POSITION_TOLERANCE,
        help="reached within this position error [m]",
    )
    p.add_argument(
        "--rotation-tolerance",
        type=positive,
        metavar="RAD",
        default=ROTATION_TOLERANCE,
        help="... and this rotation error [rad]",
    )
    p.add_argument(
        "--max-iterations",
        type=at_least(1, MOST_ITERATIONS),
        metavar="N",
        default=MAX_ITERATIONS,
        help=f"solver iterations per target (at most {MOST_ITERATIONS:,})",
    )
    p.add_argument("--check", action="store_true", help="exit with status 3 if any target is not reached")
    add_result_robot(p)
    add_common(p)


def run(args: argparse.Namespace) -> int:
    """Run the command."""
    from pincal.calibration.result_file import load_result
    from pincal.compensation.compensate import compensate
    from pincal.compensation.robot_programs import output_format, program_text, urscript_refusal
    from pincal.io.transaction import Outputs

    fmt = output_format(args.output, args.format)

    inputs = (args.result, args.joints, args.poses, args.robot if args.robot and Path(args.robot).is_file() else None)
    Outputs(inputs).file(args.output)  # refused before any work
    loaded = load_result(args.result, args.robot)
    refused = urscript_refusal(loaded.model.robot.joint_names) if fmt == "urscript" else None
    if refused:  # said before the solve, not after it
        raise UsageError(f"-o {args.output}: {refused}")
    outputs = Outputs((*inputs, loaded.model.robot.urdf_path))
    outputs.file(args.output)
    with heartbeat("compensating"):
        comp = compensate(
            loaded,
            configurations=args.joints,
            poses=args.poses,
            position_only=args.position_only,
            position_tolerance=args.position_tolerance,
            rotation_tolerance=args.rotation_tolerance,
            max_iterations=args.max_iterations,
        )
    print(comp.summary(), file=sys.stderr if outputs.stdout_taken else sys.stdout)
    with outputs.transaction():
        outputs.write_text(args.output, program_text(comp, fmt, f"pincal compensate {args.result.name}"))
    if str(args.output) != "-":
        log.info("wrote %s", args.output)
    return 3 if args.check and comp.failed else 0
