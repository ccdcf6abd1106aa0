"""``pincal calibrate`` with measurement kinds: ``--measurements FILE ...`` or kind files by their header.

What :func:`run` adds to :mod:`pincal.cli.calibrate`: reading pose sets and kind CSVs (with the
TOML beside each), the kinds' setup (nuisance parameters), verification by pose set or by
observations of the same objects, and a table of each block's RMS in its own unit.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections.abc import Callable
from pathlib import Path

from pincal.cli.common import heartbeat
from pincal.exceptions import UsageError

log = logging.getLogger("pincal")


def is_kind_file(path: Path | None) -> bool:
    """True for a CSV whose header is a measurement kind's (not a pose set)."""
    from pincal.io.text import read_csv_rows

    if path is None or not Path(path).is_file():
        return False
    try:
        header = read_csv_rows(path, "measurement file", "a header")[0][1]
    except Exception:
        return False
    if header and header[0].strip() == "pose":
        return False  # a pose set (detect_kind's first test), without importing the kinds
    from pincal.kinds.observations import KINDS, detect_kind

    return detect_kind(header) in KINDS


def wanted(args: argparse.Namespace) -> bool:
    """Whether the command runs with measurement kinds."""
    return bool(getattr(args, "measurements", None)) or is_kind_file(args.poses) or is_kind_file(args.verify)


def _inputs(files: list[Path]) -> list[Path]:
    from pincal.kinds.observations import settings_path

    return files + [settings_path(f) for f in files if settings_path(f).is_file()]


def block_table(result) -> str:
    """Each measurement block's RMS before and after, in its own unit (mm or px)."""
    lines = ["Measurement blocks (RMS of each observation's residual norm)", ""]
    lines.append(f"  {'block':24s} {'kind':7s} {'obs':>6s} {'sigma':>10s} {'before':>10s} {'after':>10s}")
    for b in result.blocks:
        k = 1e3 if b.unit == "m" else 1.0
        unit = "mm" if b.unit == "m" else "px"
        sigma = "-" if b.sigma is None else f"{b.sigma * k:.4g}"
        lines.append(
            f"  {b.name:24s} {b.kind:7s} {b.observations:6d} {sigma:>10s} "
            f"{b.before * k:10.4f} {b.after * k:10.4f} {unit}"
        )
    return "\n".join(lines)


def run(args: argparse.Namespace, plan: Callable, options: Callable, write: Callable) -> int:
    """``pincal calibrate`` on measurement kinds.

    Args:
        args: The command's arguments.
        plan: :func:`pincal.cli.calibrate.plan_outputs`.
        options: :func:`pincal.cli.calibrate._options` (solver, analysis, workspace).
        write: :func:`pincal.cli.calibrate._write_outputs`.
    """
    from pincal.calibration.pipeline import Calibration, Setup, default_preset, robot_for_joints, robot_source
    from pincal.calibration.setup import FRAMES, calibrate_measurements, kind_of
    from pincal.kinds.observations import read_measurement
    from pincal.model.calibration_model import DEFAULT_LENGTH
    from pincal.model.presets import make_preset
    from pincal.model.robot import load_robot
    from pincal.outputs.tables import all_tables

    if args.base not in (None, "auto"):
        raise UsageError(
            "--base with measurement kinds: the base frame is registered from the data (or has no meaning)"
        )
    files = [f for f in [args.poses, *(args.measurements or [])] if f is not None]
    if not files:
        raise UsageError("give a measurement file (POSES.csv or --measurements FILE ...)")
    outputs = plan(args, extra_inputs=_inputs(files + ([args.verify] if args.verify else [])))
    robot = load_robot(args.robot, args.frame)
    measurements = [read_measurement(f) for f in files]
    robot = robot_for_joints(robot, measurements[0].joint_names, str(files[0]))
    verify = [read_measurement(args.verify, robot.joint_names, minimum=False)] if args.verify else []
    kinds = [kind_of(m) for m in measurements]
    preset = args.preset or default_preset(robot)
    if preset == "auto":
        if args.preset == "auto":
            raise UsageError(
                "--preset auto compares models on a pose set; with measurement kinds give a preset "
                "(offsets, placements, registration or a .toml file)"
            )
        preset = "offsets"  # the default for kinds: every device sees the joint offsets
    tool = max(FRAMES[k][1] for k in kinds)
    ps = make_preset(preset, robot, position_only=tool < 6)
    solver, analysis, workspace = options(args, robot.joint_names)
    if workspace is not None:
        raise UsageError("--regularize workspace needs a single pose set, not measurement kinds")
    t0 = time.perf_counter()
    with heartbeat("calibrating"):
        setup, result = calibrate_measurements(
            robot, ps, measurements, verify, args.length or DEFAULT_LENGTH, solver=solver, analysis=analysis
        )
    log.info("      calibrated in %.1f s (solver %.1f s)", time.perf_counter() - t0, result.solver.seconds)
    console = sys.stderr if outputs.stdout_taken else sys.stdout
    print(all_tables(result, paper=False), file=console)
    print(block_table(result), file=console)
    source = robot_source(args.robot)
    pipeline_setup = Setup(source, robot.frame, robot.locked, preset, tool < 6, setup.model.length, "auto", {})
    run = Calibration(pipeline_setup, setup.model, result, measurements[0] if kinds[0] in ("pose", "point") else None)  # type: ignore[arg-type]
    from pincal.calibration.result_file import file_inputs

    roles = {f"measurements {k + 1}": f for k, f in enumerate(files)}
    inputs = file_inputs({**roles, "verify": args.verify, "robot": robot.urdf_path})
    write(args, run, False, outputs, inputs)
    concerns = result.concerns()
    for text in concerns:
        log.warning("CALIBRATION DID NOT HELP: %s", text)
    return 3 if concerns and args.check else 0
