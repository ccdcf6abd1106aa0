"""``pincal view``: the calibrated robot beside the nominal ghost, in meshcat."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from pincal.cli.common import add_common, add_package_path, add_result_robot, formatter

log = logging.getLogger("pincal")

EPILOG = """The robot is the URDF the result stores: no xacro is run and no robot file is read for it.
Meshes are read from beside the robot description the result was calibrated with (when that file is
still there, unchanged), its ROS package, or the folders named with --package-path (or
ROS_PACKAGE_PATH); a mesh reference pointing anywhere else (file:///..., ../../..) is left out of the page.

examples:
  pincal view result.json --poses verify.csv --html view.html
  pincal view result.json --package-path ~/ws/src --html view.html   # meshes of package://PKG/...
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
    p.add_argument("--html", type=Path, help="write an offline page instead of serving (default: serve on 127.0.0.1)")
    add_package_path(p)
    p.add_argument(  # the name of an earlier version: the same folders
        "--mesh-path", dest="package_path", type=Path, action="append", metavar="DIR", help=argparse.SUPPRESS
    )
    add_result_robot(p)
    add_common(p)


def run(args: argparse.Namespace) -> int:
    """Run the command."""
    from pincal.calibration.result_file import load_result
    from pincal.io.transaction import Outputs
    from pincal.kinds.pose_set import read_pose_set
    from pincal.outputs.viewer import ViewerScene
    from pincal.outputs.viewer_page import serve, viewer_html

    named = Path(args.robot) if args.robot and Path(args.robot).is_file() else None
    outputs = Outputs((args.result, *(args.poses or ()), named))
    outputs.file(args.html)
    _check_folders(args.package_path)
    loaded = load_result(args.result, args.robot, tuple(args.package_path))
    outputs = Outputs((args.result, *(args.poses or ()), named, loaded.model.robot.urdf_path))
    outputs.file(args.html)
    sets = {p.stem: read_pose_set(p) for p in args.poses or ()}
    scene = ViewerScene.from_model(loaded.model, loaded.nominal, loaded.values, sets)
    if args.html:
        with outputs.transaction():
            outputs.write_text(args.html, viewer_html(scene))
        log.info("wrote %s (offline page, %d poses)", args.html, scene.n_poses)
        return 0
    return serve(scene)


def _check_folders(folders: list[Path]) -> None:
    from pincal.exceptions import UsageError

    for f in folders:
        if not f.is_dir():
            raise UsageError(f"--package-path {f}: {'not a folder' if f.exists() else 'no such folder'}")
