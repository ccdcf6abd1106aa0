"""Write the simulated bags of docs/ros-bags.md: a UR5 holding static poses, or robot_calibration's capture.

The bag is written by ``rosbags`` in the real formats (ROS 1 ``.bag``, ROS 2 sqlite3 or MCAP);
beside it the truth (``--truth``: the noise-free pose set at the dwell configurations) and a
verification pose set (``--verify``: 30 other configurations of the same robot, 0.1 mm /
1 mrad noise) to check a calibration with. ``pincal.simulation.bag`` says what is simulated.

Examples::

    python scripts/make_bag.py --out ur5.bag --truth truth.csv --verify verify.csv
    python scripts/make_bag.py --out ur5_ros2 --ros 2 --storage mcap --as tf
    python scripts/make_bag.py --out calibration_data.bag --robot-calibration
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def main() -> int:
    """Write the bag (and the truth and verification sets when asked)."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="the bag: a .bag file (ROS 1) or a folder (ROS 2)")
    p.add_argument("--ros", type=int, choices=(1, 2), default=1, help="ROS 1 or ROS 2 (default 1)")
    p.add_argument("--storage", choices=("sqlite3", "mcap"), default="sqlite3", help="ROS 2 storage plugin")
    p.add_argument(
        "--as",
        dest="as_",
        choices=("pose", "point", "transform", "tf"),
        default="pose",
        help="the tracker as PoseStamped, PointStamped, TransformStamped or a /tf child frame (default pose)",
    )
    p.add_argument("--poses", type=int, default=20, help="static poses (default 20)")
    p.add_argument("--lag", type=float, default=0.37, help="tracker clock minus robot clock [s] (default 0.37)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--truth", type=Path, help="write the true pose set here")
    p.add_argument("--verify", type=Path, help="write 30 verification poses here")
    p.add_argument("--robot-calibration", action="store_true", help="robot_calibration's CalibrationData capture")
    args = p.parse_args()
    for path in (args.out, args.truth, args.verify):
        if path is not None and path.exists():
            p.error(f"{path} exists already: not overwriting it")

    from pincal.kinds.pose_set import simulate_pose_set, write_pose_set
    from pincal.simulation.bag import simulate_bag_experiment, write_bag, write_calibration_data_bag
    from pincal.simulation.synthetic import sample_configurations

    rng = np.random.default_rng(args.seed)
    if args.robot_calibration:
        cap = write_calibration_data_bag(args.out, "ur5", args.poses, rng, args.ros, args.storage)
        model, theta = cap.model, cap.theta
        print(f"wrote {args.out}: {args.poses} CalibrationData messages, sensors camera and arm")
    else:
        exp = simulate_bag_experiment("ur5", args.poses, rng, lag=args.lag)
        write_bag(args.out, exp, args.ros, args.storage, as_=args.as_)
        model, theta = exp.model, exp.theta
        print(f"wrote {args.out}: {len(exp.joint_time)} joint states, {len(exp.meas_time)} tracker messages")
        if args.truth:
            write_pose_set(args.truth, exp.truth)
            print(f"wrote {args.truth}: {len(exp.truth)} true poses")
    if args.verify:
        q = sample_configurations(model, 30, rng)
        verify = simulate_pose_set(model, theta, q, rng, 1e-4, 1e-3, position_only=args.as_ == "point")
        write_pose_set(args.verify, verify)
        print(f"wrote {args.verify}: 30 verification poses")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
