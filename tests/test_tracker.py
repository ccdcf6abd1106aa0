"""Tracker exports (NDI Combined API layout) and relative tool poses."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest
from conftest import assert_close

from pincal.exceptions import DataError
from pincal.geometry.rigid import matrix_to_quat
from pincal.measurement.tools import PLATFORM_TOOL, REFERENCE_TOOL
from pincal.measurement.tracker import (
    ToolTrack,
    read_tracker_csv,
    recompute_from_markers,
    relative_poses,
    write_tracker_csv,
)


def _tracks(n=30, seed=0, tripod=None):
    rng = np.random.default_rng(seed)
    tripod = tripod or pin.SE3(pin.exp3(rng.normal(size=3)), np.array([0.1, 0.2, -1.5]))
    t = 100.0 + np.arange(n) / 20.0
    out = []
    for tool, T_ref_tool in (
        (PLATFORM_TOOL, pin.SE3(pin.exp3(np.array([0.1, 0.2, 0.3])), np.array([0.9, 0.1, 0.2]))),
        (REFERENCE_TOOL, pin.SE3.Identity()),
    ):
        T = tripod * T_ref_tool
        markers = np.array([tool.markers @ T.rotation.T + T.translation] * n)
        q = np.tile(matrix_to_quat(T.rotation[None])[0], (n, 1))
        out.append(
            ToolTrack(
                tool.name, np.arange(n), t, np.ones(n, bool), q, np.tile(T.translation, (n, 1)), np.zeros(n), markers
            )
        )
    return out


def test_tracker_round_trip_and_tripod_invariance(tmp_path):
    """Written and re-read tracks give the platform pose in the reference tool, whatever the tripod."""
    poses = []
    for seed in (1, 2):
        path = tmp_path / f"t{seed}.csv"
        write_tracker_csv(path, _tracks(seed=seed))
        rel = relative_poses(read_tracker_csv(path))
        poses.append((rel.rotation[0], rel.position[0]))
        assert rel.counts["both"] == 30
    assert_close(poses[0][1], [0.9, 0.1, 0.2], atol=1e-6)  # mm with 4 decimals in the file
    assert_close(poses[0][0], poses[1][0], atol=1e-5)
    assert_close(poses[0][1], poses[1][1], atol=1e-6)


def test_tracker_missing_and_quaternions(tmp_path):
    """Missing blocks and off-norm quaternions are counted, never used as numbers."""
    tracks = _tracks()
    valid = tracks[0].valid.copy()
    valid[3] = False
    tracks[0] = replace(tracks[0], valid=valid)
    path = tmp_path / "t.csv"
    write_tracker_csv(path, tracks)
    lines = path.read_text().splitlines()
    f = lines[6].split(",")  # frame 5: scale the platform quaternion slightly, frame 6: a lot
    f[8:12] = [f"{float(v) * 1.01:.6f}" for v in f[8:12]]
    lines[6] = ",".join(f)
    g = lines[7].split(",")
    g[8:12] = [f"{float(v) * 1.5:.6f}" for v in g[8:12]]
    lines[7] = ",".join(g)
    path.write_text("\n".join(lines) + "\n")
    log = read_tracker_csv(path)
    plat = log.track("platform")
    assert plat.missing == 2 and plat.renormalised == 1 and plat.rejected == 1
    assert np.isnan(plat.position[3]).all()
    assert_close(np.linalg.norm(plat.quaternion[5]), 1.0, atol=1e-12)
    rel = relative_poses(log)
    assert rel.counts["both"] == 28


def test_recompute_from_markers(tmp_path):
    """A tool's pose recomputed from its marker positions equals the reported one."""
    path = tmp_path / "t.csv"
    write_tracker_csv(path, _tracks())
    track = read_tracker_csv(path).track("platform")
    again = recompute_from_markers(track, PLATFORM_TOOL)
    assert_close(again.position[track.valid], track.position[track.valid], atol=2e-7)
    assert np.all(again.error[again.valid] < 1e-6)


def test_tracker_bad_input(tmp_path):
    """Bad tracker files: clear errors naming file, row and column."""
    p = tmp_path / "t.csv"
    p.write_text("")
    with pytest.raises(DataError, match="t.csv: empty file"):
        read_tracker_csv(p)
    p.write_text("Tools,ToolInfo\n")
    with pytest.raises(DataError, match="first column must be '#Tools'"):
        read_tracker_csv(p)
    write_tracker_csv(p, _tracks())
    lines = p.read_text().splitlines()
    lines[3], lines[4] = lines[4], lines[3]
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match="row 5: unsorted timestamp for tool platform"):
        read_tracker_csv(p)
    write_tracker_csv(p, _tracks())
    text = p.read_text().replace("Enabled", "Missing")
    p.write_text(text)
    with pytest.raises(DataError, match="tool platform is missing in all 30 frames"):
        relative_poses(read_tracker_csv(p))
    write_tracker_csv(p, _tracks())
    lines = p.read_text().splitlines()
    f = lines[2].split(",")
    f[12] = "nan"
    lines[2] = ",".join(f)
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match="row 3, column Tx: value nan is not finite"):
        read_tracker_csv(p)


@pytest.mark.parametrize(
    "frames,match",
    [
        (lambda n: np.zeros(n, int), r"every frame number of tool platform is 0: the logger does not number"),
        (
            lambda n: np.arange(n) % 10,
            r"row 12, column Frame#: tool platform's frame number 0 follows 9 \(row 11\): "
            r"the frame counter wrapped",
        ),
        (
            lambda n: np.r_[np.arange(5), 4, np.arange(6, n)],
            r"row 7, column Frame#: tool platform's frame number 4 "
            r"repeats row 6's",
        ),
    ],
)
def test_frame_numbers_must_increase(tmp_path, frames, match):
    """Frame numbers pair the tools' blocks: all 0 (was a ZeroDivisionError), wrapping or repeated are refused."""
    p = tmp_path / "t.csv"
    tracks = _tracks()
    write_tracker_csv(p, [replace(t, frame=frames(len(t.time))) for t in tracks])
    with pytest.raises(DataError, match=match) as err:
        read_tracker_csv(p)
    assert "t.csv" in str(err.value) and "must increase" in str(err.value)
    write_tracker_csv(p, tracks)
    assert len(read_tracker_csv(p).track("platform").frame) == 30  # increasing: read
