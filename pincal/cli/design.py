"""``pincal design``: choose the configurations to measure (experiment design, :mod:`pincal.design`)."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from pincal.cli.common import add_common, add_robot, at_least, formatter, load_cli_robot, positive
from pincal.io.text import json_text

log = logging.getLogger("pincal")

#: Bounds of the size options (docs/benchmarks.md, section 11; the time and memory of a design are estimated and
#: said before the work by pincal.design.plan.design_cost, and refused beyond the free memory).
MAX_CANDIDATES = 1_000_000
MAX_SAMPLES = 1_000_000
MAX_SELECT = 10_000
MAX_RANDOM = 10_000
_AT_MAX = "on the linkage about 6 min and 3.8 GB"  # (design_cost at the maximum: tests/test_budget.py)

EPILOG = """examples:
  pincal design --select 20 -o plan.csv
  pincal design --robot ur5 --preset placements --kind point --candidates 2000 --select 30 -o ur5.csv
  pincal design --robot tiago.urdf --frame arm_7_link --preset placements --kind point \\
      --from reachable.csv --keep train.csv --select 10 --criterion I -o add.csv

The candidates are drawn uniformly inside the joint limits (or read with --from), free of
self-collisions and of the floor where the URDF has collision geometry, and, for a robot whose
measurement configuration (--config; the linkage's by default) has a [tracker] section, with
every marker inside the tracker's measurement volume. The output is a configurations CSV
(config,<joints>) in the order to measure them; the summary compares the chosen set with
uniform random sets of the same size."""


#: Parameters a design names where it says which it leaves out (--verbose: all of them).
UNSEEN_SHOWN = 4


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the command."""
    p = sub.add_parser(
        "design", help="choose which configurations to measure", formatter_class=formatter, epilog=EPILOG
    )
    add_robot(p)
    p.add_argument(
        "--preset",
        default=None,
        help="paper (linkage default), placements (default elsewhere: the richest model --preset auto may "
        "choose), offsets, registration or a .toml",
    )
    p.add_argument(
        "--kind",
        default="pose",
        help="measurement kind whose rows are designed for (default pose; point: a tool point); kinds "
        "whose rows need their objects (planes, cameras) cannot be designed before measuring",
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--candidates",
        type=at_least(1, MAX_CANDIDATES, _AT_MAX),
        default=None,
        help=f"candidates drawn inside the joint limits (default 1000, at most {MAX_CANDIDATES:,}: {_AT_MAX}; a design "
        "longer than 10 s says its time and memory first)",
    )
    g.add_argument("--from", dest="from_file", type=Path, help="configurations CSV of the candidates")
    p.add_argument(
        "--select",
        type=at_least(1, MAX_SELECT),
        required=True,
        help=f"how many configurations to choose (at most {MAX_SELECT:,} and the valid candidates)",
    )
    p.add_argument(
        "--criterion",
        default="D",
        choices=("D", "A", "E", "I", "G"),
        help="optimality criterion: D the information's determinant (every direction), A the mean parameter "
        "variance, E the worst-determined direction, I the mean and G the worst prediction variance over "
        "--workspace (default: D)",
    )
    p.add_argument("--workspace", type=Path, help="configurations CSV of where the robot will work (I, G and the RMS)")
    p.add_argument("--keep", type=Path, help="configurations (or pose set) already measured: choose additional ones")
    p.add_argument("--config", type=Path, help="measurement configuration TOML with a [tracker] section")
    p.add_argument("--floor", default="0", help="floor height in the robot's root frame [m], or 'none'")
    p.add_argument("--noise", type=positive, default=None, help="noise of one residual row [m] (default 0.0002)")
    p.add_argument(
        "--samples",
        type=at_least(1, MAX_SAMPLES),
        default=1000,
        help=f"workspace samples drawn without --workspace (default 1000, at most {MAX_SAMPLES:,})",
    )
    p.add_argument(
        "--random",
        type=at_least(1, MAX_RANDOM),
        default=20,
        help=f"random sets compared (default 20, at most {MAX_RANDOM:,})",
    )
    p.add_argument("--seed", type=at_least(0), default=0, help="seed of the draws")
    p.add_argument("--json", type=Path, help="write the summary as JSON here")
    p.add_argument("-o", "--output", type=Path, required=True, help="configurations CSV to write ('-': stdout)")
    add_common(p)


def _floor(text: str) -> float | None:
    from pincal.exceptions import UsageError

    if text.lower() == "none":
        return None
    try:
        return float(text)
    except ValueError:
        raise UsageError(f"--floor {text!r}: expected a height in m or 'none'") from None


def _joints(args: argparse.Namespace) -> tuple[str, ...] | None:
    """The joint columns of the first file given (--from, --keep, --workspace), or None."""
    from pincal.model.configurations import read_configurations

    for path in (args.from_file, args.keep, args.workspace):
        if path is not None:
            return read_configurations(path).joint_names
    return None


def plan_outputs(args: argparse.Namespace):
    """Every input and output of the command, checked before any work."""
    from pincal.io.transaction import Outputs
    from pincal.model.robot import robot_file

    preset = Path(args.preset) if args.preset and Path(args.preset).is_file() else None
    inputs = (args.from_file, args.keep, args.workspace, args.config, preset, robot_file(args.robot))
    outputs = Outputs(inputs)
    outputs.file(args.output)
    outputs.file(args.json)
    return outputs


def run(args: argparse.Namespace) -> int:
    """Run the command."""
    import numpy as np

    from pincal.design import DEFAULT_NOISE, design_problem, measurement_kind, plan
    from pincal.exceptions import UsageError

    outputs = plan_outputs(args)
    floor = _floor(args.floor)
    kind = measurement_kind(args.kind)
    if args.candidates is None and args.from_file is None:
        args.candidates = 1000
    joints = _joints(args)
    problem = design_problem(
        robot=load_cli_robot(args, joints),
        frame=None,
        preset=args.preset,
        kind=kind,
        joints=joints,
        candidates=args.candidates,
        candidates_file=args.from_file,
        keep_file=args.keep,
        workspace_file=args.workspace,
        config_file=args.config,
        floor=floor,
        samples=args.samples,
        noise=args.noise or DEFAULT_NOISE,
        rng=np.random.default_rng(args.seed),
        select=args.select,
    )
    if args.select > len(problem.space.candidates):
        raise UsageError(
            f"--select {args.select}: only {len(problem.space.candidates)} valid candidates; draw or give more"
        )
    space = problem.space
    if space.unseen:
        verbose = bool(getattr(args, "verbose", False))  # (--verbose: the whole list in the line)
        more = 0 if verbose else len(space.unseen) - UNSEEN_SHOWN
        log.info(
            "design on the %d identifiable of %d free parameters (%d not identifiable from these candidates: %s%s)",
            len(space.names),
            space.free,
            len(space.unseen),
            ", ".join(space.unseen if verbose else space.unseen[:UNSEEN_SHOWN]),
            f" and {more} more; --verbose lists them" if more > 0 else "",
        )
    log.info("choosing %d of %d candidates (criterion %s)", args.select, len(space.candidates), args.criterion)
    design = plan(
        problem.space,
        args.select,
        args.criterion,
        np.random.default_rng(args.seed + 1),
        args.random,
        problem.start,
        (problem.robot, problem.preset),
    )
    console = sys.stderr if outputs.stdout_taken else sys.stdout
    print(design.summary(), file=console)
    _write(args, design, outputs)
    return 0


def _write(args: argparse.Namespace, design, outputs) -> None:
    from pincal.model.configurations import configurations_csv

    with outputs.transaction():
        outputs.write_text(args.output, configurations_csv(design.configurations))
        if args.json is not None:
            outputs.write_text(args.json, json_text(design.to_dict()))
    for path in (args.output, args.json):
        if path is not None and str(path) != "-":
            log.info("wrote %s", path)
