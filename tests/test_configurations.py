"""Configurations: the CSV contract, joint limits, self-collision and floor checks, valid draws."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from pincal.exceptions import DataError, UsageError
from pincal.kinds.pose_set import write_pose_set
from pincal.model.configurations import (
    CollisionChecker,
    ConfigurationSet,
    configurations_csv,
    draw_configurations,
    read_configurations,
    within_limits,
)


@pytest.fixture(scope="module")
def ur5_checker(ur5):
    return CollisionChecker(ur5, floor=0.0)


def test_csv_round_trip_and_pose_sets_are_accepted(tmp_path, linkage, pose_file):
    """A written configurations CSV reads back exactly; a pose set reads as its configurations."""
    q = linkage.random_configuration(np.random.default_rng(0), size=7)
    cs = ConfigurationSet.of(linkage.joint_names, q)
    path = tmp_path / "c.csv"
    path.write_text(configurations_csv(cs))
    again = read_configurations(path, linkage.joint_names)
    assert again.labels == cs.labels and np.array_equal(again.q, q)
    assert path.read_text().splitlines()[0] == "config,j1,j2,j4,j5"
    from_poses = read_configurations(pose_file)
    assert from_poses.joint_names == ("j1", "j2", "j4", "j5") and len(from_poses) == 12
    reordered = read_configurations(path, ("j5", "j1"))
    assert np.array_equal(reordered.q, q[:, [3, 0]])


@pytest.mark.parametrize(
    "text,message",
    [
        ("q,j1\n", "first column must be 'config'"),
        ("config,j1,j2,j4\nc1,0,0,0\n", "missing joint columns j5; the file has config, j1, j2, j4"),
        ("config,j1,j2,j4,j5\n", "no configurations after the header"),
        ("config,j1,j2,j4,j5\n\nc1,0,0,x,0\n", "row 3, column j4: 'x' is not a number"),
        ("config,j1,j2,j4,j5\nc1,0,0,0\n", "row 2 has 4 fields, the header has 5"),
        ("config,j1,j2,j4,j5\nc1,0,0,0,0\nc1,1,0,0,0\n", "duplicated configuration label 'c1'"),
    ],
)
def test_bad_configuration_files(tmp_path, linkage, text, message):
    """Bad configuration files name the file, row and column."""
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(DataError, match=message) as exc:
        read_configurations(path, linkage.joint_names)
    assert "bad.csv" in str(exc.value)


def test_floor_collisions_agree_with_the_link_heights(ur5, ur5_checker):
    """A configuration whose wrist is 10 cm under the floor collides with it; high ones do not."""
    rng = np.random.default_rng(3)
    data = ur5.twin.createData()
    wrist = ur5.twin.getFrameId("wrist_2_link")
    low = high = 0
    for q in ur5.random_configuration(rng, size=300):
        pin.framesForwardKinematics(ur5.twin, data, ur5.expand(q))
        z = data.oMf[wrist].translation[2]
        what = ur5_checker.collision(q)
        if z < -0.1:
            low += 1
            assert what is not None
        if what is None:
            high += 1
    assert low > 10 and high > 10


def test_self_collision_of_a_folded_arm(ur5, ur5_checker):
    """The UR5 folded onto itself (elbow at pi) collides with itself, lifted clear of the floor."""
    q = np.array([0.0, -np.pi / 2, np.pi, 0.0, 0.0, 0.0])
    what = ur5_checker.collision(q)
    assert what is not None and "floor" not in what
    assert ur5_checker.collision(np.array([0.0, -np.pi / 2, 0.0, -np.pi / 2, 0.0, 0.0])) is None  # upright


def test_drawn_configurations_are_valid(ur5, panda, ur5_checker):
    """Drawn configurations are inside the joint limits and free of collisions; the draw is seeded."""
    for robot, checker in ((ur5, ur5_checker), (panda, CollisionChecker(panda))):
        q = draw_configurations(robot, 40, np.random.default_rng(1), margin=0.05, checker=checker)
        assert q.shape == (40, robot.nq) and within_limits(robot, q).all() and checker.valid(q).all()
        assert np.array_equal(q, draw_configurations(robot, 40, np.random.default_rng(1), margin=0.05, checker=checker))


def test_impossible_draws_and_robots_without_geometry(linkage, ur5):
    """A floor above the robot makes every draw collide: a clear error; no geometry: no checks."""
    with pytest.raises(UsageError, match="only 0 of 5 configurations free of collisions"):
        draw_configurations(ur5, 5, np.random.default_rng(0), checker=CollisionChecker(ur5, floor=2.0), max_draws=50)
    checker = CollisionChecker(linkage, floor=None)
    assert not checker.available and checker.collision(linkage.neutral()) is None


def test_pose_set_writer_and_reader_share_the_label_contract(tmp_path, pose_file, linkage):
    """A configurations file written from a pose set keeps its labels and order."""
    from pincal.kinds.pose_set import read_pose_set

    poses = read_pose_set(pose_file, linkage.joint_names)
    write_pose_set(tmp_path / "p.csv", poses)
    cs = read_configurations(tmp_path / "p.csv", linkage.joint_names)
    assert cs.labels == poses.labels and np.array_equal(cs.q, poses.q)


def test_collision_meshes_found_on_the_package_path(ur5, tmp_path, caplog):
    """A URDF copied out of its package reads its collision meshes from --package-path (as its visuals)."""
    from pincal.model.robot import load_robot

    copy = tmp_path / "my_robot.urdf"
    copy.write_text(ur5.urdf_path.read_text())
    lost = CollisionChecker(load_robot(copy, frame=ur5.frame), floor=None)
    assert not lost.available and "collision geometry cannot be read" in caplog.text
    package = ur5.urdf_path.parents[3]  # the package folder example-robot-data itself
    for folder in (package, package.parent):  # a package folder, or the folder holding it
        found = CollisionChecker(load_robot(copy, frame=ur5.frame, package_path=(folder,)), floor=None)
        assert found.available and found.geometry.ngeoms == CollisionChecker(ur5, floor=None).geometry.ngeoms


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_batch_collision_checks_equal_one_at_a_time(name, request):
    """CollisionChecker.valid (floor by hull vertices, far pairs culled, coal for the rest) = collision() is None.

    Over the whole joint range: a third to most of the draws collide, with the floor or themselves.
    """
    robot = request.getfixturevalue(name)
    checker = CollisionChecker(robot)
    q = robot.random_configuration(np.random.default_rng(11), 0.0, size=400)
    one_by_one = np.array([checker.collision(x) is None for x in q])
    assert 0.1 < one_by_one.mean() < 0.95
    assert np.array_equal(checker.valid(q), one_by_one)
    assert checker._screen.usable


def test_drawn_configurations_are_those_of_the_one_by_one_checks(ur5):
    """draw_configurations with the batch checks returns what checking each draw in turn returns, to the bit."""
    checker = CollisionChecker(ur5)
    drawn = draw_configurations(ur5, 50, np.random.default_rng(4), 0.05, checker)
    rng, expected = np.random.default_rng(4), []
    while len(expected) < 50:
        for x in ur5.random_configuration(rng, 0.05, size=max(8, 2 * (50 - len(expected)))):
            if checker.collision(x) is None:
                expected.append(x)
                if len(expected) == 50:
                    break
    assert np.array_equal(drawn, np.array(expected))


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_floor_bounds_give_the_verdicts_of_every_support_point(name, ur5, panda):
    """The screen's box and extreme-point bounds settle a floor pair only where the lowest support point agrees.

    The verdict of every support point (1 below, -1 above, 0 within the margin) on configurations
    spread over the joint limits and on ones whose lowest point sits on the floor (z shifted).
    """
    from pincal.model.collision_screen import AMBIGUOUS

    robot = ur5 if name == "ur5" else panda
    checker = CollisionChecker(robot, floor=0.0)
    checker.valid(robot.neutral()[None])
    screen = checker._screen
    q = robot.expand_many(robot.random_configuration(np.random.default_rng(4), 0.0, size=3000))
    H = screen._poses(q)
    settled = 0
    for body, points in screen.support.items():
        down, z = H[:, body, 2, :3], H[:, body, 2, 3]
        low = (points @ down.T).min(axis=0) + z
        for shift in (0.0, -low):  # as drawn, and each configuration's lowest point put on the floor
            gap = low + shift - screen.floor_height
            full = np.where(gap > AMBIGUOUS, -1, np.where(gap < -AMBIGUOUS, 1, 0))
            verdict = screen._floor_verdict(body, down, z + shift)
            assert np.array_equal(verdict, full)
            settled += int((verdict != 0).sum())
    assert settled > 3000
