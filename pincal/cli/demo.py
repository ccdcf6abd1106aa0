"""``pincal demo``: the paper's experiment end to end on the virtual testbed."""

from __future__ import annotations

import argparse
from pathlib import Path

from pincal.cli.common import add_common, formatter
from pincal.cli.measure import add_experiment


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the command."""
    p = sub.add_parser(
        "demo",
        help="the paper's experiment end to end on the virtual testbed",
        formatter_class=formatter,
        epilog="example:\n  pincal demo --out pincal-demo",
    )
    p.add_argument("--out", type=Path, default=Path("pincal-demo"), help="output folder (default: pincal-demo)")
    add_experiment(p, seed=2008, raw_logs=True)
    add_common(p)


def run(args: argparse.Namespace) -> int:
    """Run the command."""
    from pincal.demo import run_demo
    from pincal.io.transaction import Outputs

    outputs = Outputs()
    outputs.folder(args.out)
    with outputs.transaction():
        stage = outputs.staging_folder(args.out)
        return run_demo(stage, seed=args.seed, n_poses=args.poses, n_verify=args.verify, shown_as=args.out)
