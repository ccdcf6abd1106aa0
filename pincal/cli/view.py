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
    p.add_argument("--poses", type=Path, help="pose set to show (measured frames and errors)")
    p.add_argument("--html", type=Path, help="write an offline page instead of serving")
    add_common(p)


def run(args: argparse.Namespace) -> int:
    """Run the command."""
    import time  # noqa: PLC0415

    import numpy as np  # noqa: PLC0415
    import pinocchio as pin  # noqa: PLC0415

    from pincal.poses import read_pose_set  # noqa: PLC0415
    from pincal.result_io import load_result  # noqa: PLC0415
    from pincal.viewer import build_scene, linkage_view, meshcat_visualizer, write_static_html  # noqa: PLC0415

    loaded = load_result(args.result)
    model = loaded.model
    robot = model.robot
    measured = None
    T_base_ref = model.base_pose(loaded.values)
    if args.poses:
        poses = read_pose_set(args.poses, robot.joint_names)
        q = poses.q
        if not poses.position_only:
            R = poses.rotation
            measured = [T_base_ref * pin.SE3(R[i], poses.position[i]) for i in range(len(poses))]
    else:
        q = np.array([robot.random_configuration(np.random.default_rng(k), 0.1) for k in range(8)])
    scene = dict(
        robot=robot,
        nominal=model.apply(loaded.nominal),
        calibrated=model.apply(loaded.values),
        q=q,
        measured=measured,
        view=linkage_view() if robot.name == "linkage" else None,
    )
    if args.html:
        write_static_html(args.html, **scene)
        print(f"wrote {args.html} (offline page, {len(q)} poses)")
        return 0
    with meshcat_visualizer() as vis:
        build_scene(vis, **scene)
        print(f"viewer at {vis.url()} (loopback only); Ctrl-C to stop", flush=True)
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
    return 0
