"""The kinds' CSV and TOML: round trips, header detection, and one-line errors naming file, row and column."""

from __future__ import annotations

import numpy as np
import pytest
from kinds_support import observations

from pincal.exceptions import DataError
from pincal.kinds import registry
from pincal.kinds.pose_set import PoseSet
from pincal.kinds.registry import read_measurement


def detect_kind(header):
    found = registry.detect(header)
    return None if found is None else found.name


read_observations = read_measurement


@pytest.mark.parametrize("kind", ["points", "plane", "sphere", "pixels"])
def test_round_trip(tmp_path, ur5, kind):
    """Observations written and read back (CSV + TOML beside it) are the same, to the bit."""
    _, _, obs, _ = observations(ur5, kind, n=12, sigma=1e-4 if kind != "pixels" else 0.3)
    path = tmp_path / f"{kind}.csv"
    for suffix, text in registry.kind(kind).files(obs).items():
        path.with_suffix(suffix).write_text(text)
    back = read_measurement(path)
    assert back.kind == kind and back.labels == obs.labels and back.ids == obs.ids
    assert np.array_equal(back.q, obs.q) and np.array_equal(back.values, obs.values)
    assert np.array_equal(back.config, obs.config)
    assert back.settings.sigma == obs.settings.sigma
    if kind == "pixels":
        assert back.settings.cameras == obs.settings.cameras
        assert np.array_equal(back.settings.target.points, obs.settings.target.points)


def test_header_detection():
    """Headers tell pose sets, point sets and each kind apart."""
    assert detect_kind(["pose", "j1", "x", "y", "z", "qx", "qy", "qz", "qw"]) == "pose"
    assert detect_kind(["pose", "j1", "x", "y", "z"]) == "point"
    assert detect_kind(["config", "j1", "marker", "x", "y", "z"]) == "points"
    assert detect_kind(["config", "j1", "plane"]) == "plane"
    assert detect_kind(["config", "j1", "sphere"]) == "sphere"
    assert detect_kind(["config", "j1", "camera", "target", "u", "v"]) == "pixels"
    assert detect_kind(["config", "j1"]) is None


def test_a_pose_set_reads_as_a_pose_set(tmp_path):
    """read_measurement gives a PoseSet for a pose-set CSV."""
    path = tmp_path / "p.csv"
    path.write_text("pose,j1,x,y,z\np1,0.1,1,2,3\n")
    assert isinstance(read_measurement(path), PoseSet)


PIXELS_TOML = """kind = "pixels"
sigma = 0.3
[camera.cam0]
fx = 1000.0
fy = 1000.0
cx = 640.0
cy = 512.0
width = 1280
height = 1024
mount = "fixed"
[target]
mount = "flange"
points = { "0" = [0.0, 0.0, 0.0], "1" = [0.025, 0.0, 0.0] }
"""


def _write(tmp_path, name, text, toml=None):
    path = tmp_path / name
    path.write_text(text)
    if toml is not None:
        path.with_suffix(".toml").write_text(toml)
    return path


@pytest.mark.parametrize(
    "name,text,toml,match",
    [
        ("m.csv", "config,j1,marker,x,y,z\nc1,0.1,,1,2,3\n", None, r"m.csv: row 2, column marker: missing marker id"),
        (
            "p.csv",
            "config,j1,plane\nc1,0.1,p1\nc2,0.2,p1\nc3,0.3,p2\nc4,0.4,p2\nc5,0.5,p2\n",
            None,
            r"p.csv: rows 2, 3, column plane: plane p1 has 2 observation\(s\); a plane needs at least 3",
        ),
        (
            "u.csv",
            "config,j1,camera,target,u,v\nc1,0.1,cam0,0,1300.5,20\n",
            PIXELS_TOML,
            r"u.csv: row 2, column u: 1300.5 px is outside the image of camera cam0 \(0 <= u < 1280\)",
        ),
        (
            "c.csv",
            "config,j1,camera,target,u,v\nc1,0.1,cam0,0,10,20\nc1,0.1,cam9,1,10,20\n",
            PIXELS_TOML,
            r"c.csv: row 3, column camera: unknown camera 'cam9'; .*c.toml defines cam0",
        ),
        (
            "t.csv",
            "config,j1,camera,target,u,v\nc1,0.1,cam0,7,10,20\n",
            PIXELS_TOML,
            r"t.csv: row 2, column target: unknown target point '7'; the target has points 0, 1",
        ),
        (
            "j.csv",
            "config,j1,sphere\nc1,0.1,s1\nc1,0.2,s1\n",
            None,
            r"j.csv: row 3, column j1: configuration c1 has other joint values than at row 2",
        ),
        ("n.csv", "config,j1,plane\nc1,abc,p1\n", None, r"n.csv: row 2, column j1: 'abc' is not a number"),
        ("h.csv", "config,j1,foo\nc1,0.1,x\n", None, r"h.csv: header config,j1,foo is no measurement kind"),
        (
            "d.csv",
            "config,j1,marker,x,y,z\nc1,0.1,m1,1,2,3\nc1,0.1,m1,1,2,3\n",
            None,
            r"d.csv: row 3 repeats row 2 \(the same configuration, ids and values\)",
        ),
        (
            "mm.csv",
            "config,j1,marker,x,y,z\nc1,0.1,m1,1000,200,300\nc2,0.2,m1,1100,250,320\n",
            None,
            r"mm.csv: the positions look like millimetres: the median is 1117.8 m",
        ),
        ("big.csv", "config,j1,plane\nc1,1e9,p1\n", None, r"big.csv: row 2, column j1: 1e\+09 is beyond"),
        (
            "r.csv",
            "config,j1,sphere\n" + "".join(f"c{i},0.{i},s1\n" for i in range(4)),
            "[radius]\ns1 = -0.2\n",
            r"r.toml: radius of sphere s1 must be > 0 \[m\], got -0.2",
        ),
        (
            "pr.csv",
            "config,j1,plane\nc1,0,p\nc2,1,p\nc3,2,p\n",
            "probe_radius = -0.003\n",
            r"pr.toml: probe_radius must be >= 0 \[m\], got -0.003",
        ),
        ("dup.csv", "config,j1,j1,plane\nc1,0,0,p\n", None, r"dup.csv: columns j1 appear twice in the header"),
        ("x.csv", "config,j1,camera,target,u,v\nc1,0.1,cam0,0,10,20\n", None, r"pixels need their settings"),
    ],
)
def test_bad_inputs_name_file_row_and_column(tmp_path, name, text, toml, match):
    """Each bad input is one DataError line naming the file, the row and the column, and what would be valid."""
    path = _write(tmp_path, name, text, toml)
    with pytest.raises(DataError, match=match) as info:
        read_observations(path)
    assert "\n" not in str(info.value)


def test_bad_settings(tmp_path):
    """A camera and target on the same mount, an unknown key, a bad sigma: one line naming the TOML."""
    csv = "config,j1,camera,target,u,v\nc1,0.1,cam0,0,10,20\n"
    bad = PIXELS_TOML.replace('mount = "flange"', 'mount = "fixed"')
    with pytest.raises(DataError, match=r"s.toml: camera cam0 and the target are both fixed"):
        read_observations(_write(tmp_path, "s.csv", csv, bad))
    with pytest.raises(DataError, match=r"k.toml: unknown keys \['colour'\]"):
        read_observations(_write(tmp_path, "k.csv", "config,j1,plane\n" + "c1,0,p\nc2,1,p\nc3,2,p\n", "colour = 1\n"))
    with pytest.raises(DataError, match=r"g.toml: sigma must be > 0"):
        read_observations(_write(tmp_path, "g.csv", "config,j1,plane\n" + "c1,0,p\nc2,1,p\nc3,2,p\n", "sigma = 0\n"))
