"""``pincal view``: the calibrated robot beside the nominal ghost, in meshcat."""

from __future__ import annotations

import argparse
from pathlib import Path

from pincal.cli.common import add_common, formatter

EPILOG = """examples:
  pincal view result.json --poses verify.csv --html view.html
  pincal view result.json            # serves on 127.0.0.1 and prints the URL"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the command."""
    p = sub.add_parser(
        "view",
        help="meshcat view: calibrated robot beside the nominal ghost, measured frames",
        formatter_class=formatter,
        epilog=EPILOG,
    )
    p.add_argument("result", type=Path, help="result JSON of pincal calibrate")
    p.add_argument("--poses", type=Path, nargs="+", action="extend", help="pose sets to show (measured frames, errors)")
    p.add_argument("--html", type=Path, help="write an offline page instead of serving")
    add_common(p)


def run(args: argparse.Namespace) -> int:
    """Run the command."""
    from pincal.poses import read_pose_set  # noqa: PLC0415
    from pincal.result_io import load_result  # noqa: PLC0415
    from pincal.viewer import ViewerScene  # noqa: PLC0415
    from pincal.viewer_page import serve, write_viewer_page  # noqa: PLC0415

    loaded = load_result(args.result)
    sets = {p.stem: read_pose_set(p) for p in args.poses or ()}
    scene = ViewerScene.from_model(loaded.model, loaded.nominal, loaded.values, sets)
    if args.html:
        write_viewer_page(args.html, scene)
        print(f"wrote {args.html} (offline page, {scene.n_poses} poses)")
        return 0
    return serve(scene)
