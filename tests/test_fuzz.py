"""Fuzzing every reader: a mutated valid file either parses or raises a PincalError naming the file.

Mutations (hypothesis): bytes flipped, inserted or deleted; truncation; other encodings (UTF-16,
Latin-1), a byte-order mark, CRLF line ends; a CSV cell replaced by a hostile value; a column
dropped or duplicated; a header renamed. No reader may leak a ``UnicodeDecodeError``,
``ValueError``, ``IndexError`` or ``KeyError``, nor forget to say which file it was reading.
"""

from __future__ import annotations

import csv
import io
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from kinds_support import observations

from pincal.calibration.result_file import load_result
from pincal.calibration.workspace_prior import read_configurations as read_workspace
from pincal.compensation.targets import read_targets
from pincal.exceptions import DataError, PincalError
from pincal.kinds import registry
from pincal.kinds.pose_set import read_pose_set
from pincal.measurement.config import load_config
from pincal.measurement.encoders import read_encoder_csv
from pincal.measurement.mocap import read_mocap_csv
from pincal.measurement.tracker import read_tracker_csv
from pincal.model.configurations import read_configurations
from pincal.model.presets import load_toml
from pincal.model.robot import load_linkage, load_robot

HOSTILE = ["", " ", "nan", "inf", "-inf", "1e309", "-", "0x10", "１", "\x00", "é", "1,2", '"', "x" * 20000, "1e300"]

LINKAGE = load_linkage()
JOINTS = LINKAGE.joint_names
UR5 = load_robot("ur5")
#: The table kinds fuzzed through the registry (pincal.kinds.validation's checks included).
KIND_FILES = ("points", "plane", "sphere", "pixels", "distance")


def _readers(demo: Path) -> dict[str, tuple[Path, Callable[[Path], object]]]:
    """Reader name -> (a valid file, the function that reads it)."""
    return {
        "pose set": (demo / "poses" / "identification.csv", lambda p: read_pose_set(p, JOINTS)),
        "encoder log": (demo / "raw" / "identification" / "encoders.csv", lambda p: read_encoder_csv(p, JOINTS)),
        "tracker file": (demo / "raw" / "identification" / "tracker.csv", read_tracker_csv),
        "config TOML": (demo / "raw" / "config.toml", load_config),
        "result JSON": (demo / "result.json", load_result),
        "workspace CSV": (demo / "poses" / "verification.csv", lambda p: read_workspace(p, JOINTS)),
        "configurations CSV": (demo / "poses" / "base.csv", lambda p: read_configurations(p, JOINTS)),
        "targets CSV": (demo / "poses" / "verification.csv", read_targets),
    }


@pytest.fixture(scope="module")
def samples(demo, tmp_path_factory):
    """Small valid files of every kind (long ones cut to their first rows, which stay valid)."""
    folder = tmp_path_factory.mktemp("fuzz")
    out = {}
    for name, (path, reader) in _readers(demo).items():
        lines = path.read_text().splitlines(keepends=True)
        keep = lines if path.suffix != ".csv" else lines[:1] + lines[1:40]
        target = folder / f"{name.replace(' ', '_')}{path.suffix}"
        target.write_text("".join(keep))
        out[name] = (target.read_bytes(), reader, path.suffix)
    preset = b'preset = "paper"\nfixed = ["X"]\n[nominal]\na2 = 0.6\n[bounds]\na4 = [0.47, 0.49]\n'
    preset += b"[priors]\nd3 = { mean = -0.10485, std = 0.001 }\n"
    out["preset TOML"] = (preset, lambda p: load_toml(p, LINKAGE), ".toml")
    mocap = "x1,y1,z1,x2,y2,z2,x3,y3,z3,j1,j2,j4,j5\n" + "".join(
        f"0.{i},0.2,0.3,0.{i},0.3,0.3,0.{i},0.2,0.4,0,0.{i},0,0\n" for i in range(1, 9)
    )
    out["mocap file"] = (mocap.encode(), read_mocap_csv, ".csv")
    for kind in KIND_FILES:  # every measurement kind's table, its TOML written beside the mutated CSV
        obs = observations(UR5, kind, n=12, seed=2)[2]
        files = registry.kind(kind).files(obs)
        lines = files[".csv"].splitlines(keepends=True)
        out[f"{kind} file"] = (("".join(lines[:1] + lines[1:40])).encode(), _kind_reader(files[".toml"]), ".csv")
    return out


def _kind_reader(toml: str) -> Callable[[Path], object]:
    def read(path: Path) -> object:
        path.with_suffix(".toml").write_text(toml)
        return registry.read_measurement(path)

    return read


def _mutate_bytes(data: bytes, draw) -> bytes:
    kind = draw(st.sampled_from(["flip", "insert", "delete", "truncate", "utf16", "latin1", "bom", "crlf"]))
    if not data:
        return data
    i = draw(st.integers(0, len(data) - 1))
    if kind == "flip":
        return data[:i] + bytes([data[i] ^ draw(st.integers(1, 255))]) + data[i + 1 :]
    if kind == "insert":
        return data[:i] + draw(st.binary(min_size=1, max_size=8)) + data[i:]
    if kind == "delete":
        return data[:i] + data[i + draw(st.integers(1, 16)) :]
    if kind == "truncate":
        return data[:i]
    text = data.decode("utf-8", "replace")
    if kind == "utf16":
        return text.encode("utf-16")
    if kind == "latin1":
        return (text[:i] + "é" + text[i:]).encode("latin-1", "replace")
    if kind == "bom":
        return b"\xef\xbb\xbf" + data
    return data.replace(b"\n", b"\r\n")


def _mutate_cells(data: bytes, draw) -> bytes:
    rows = list(csv.reader(io.StringIO(data.decode("utf-8"))))
    rows = [r for r in rows if r]
    if not rows:
        return data
    kind = draw(st.sampled_from(["cell", "cell", "drop column", "duplicate column", "rename header"]))
    r = draw(st.integers(0, len(rows) - 1))
    c = draw(st.integers(0, max(0, len(rows[r]) - 1)))
    if kind == "cell" and rows[r]:
        rows[r][c] = draw(st.sampled_from(HOSTILE))
    elif kind == "drop column":
        rows = [row[:c] + row[c + 1 :] for row in rows]
    elif kind == "duplicate column":
        rows = [row[: c + 1] + row[c:] for row in rows]
    elif rows[0]:
        rows[0][c] = draw(st.sampled_from(["", "pose", "x", "j9", "time_s", "#Tools", "é"]))
    out = io.StringIO()
    csv.writer(out, lineterminator="\n").writerows(rows)
    return out.getvalue().encode("utf-8")


def _check(name: str, samples, draw) -> None:
    data, reader, suffix = samples[name]
    mutated = _mutate_cells(data, draw) if suffix == ".csv" and draw(st.booleans()) else _mutate_bytes(data, draw)
    folder = Path(tempfile.mkdtemp(prefix="pincal-fuzz-"))
    try:
        path = folder / f"mutated{suffix}"
        path.write_bytes(mutated)
        try:
            reader(path)
        except PincalError as exc:
            assert str(path) in str(exc) or path.name in str(exc), f"{name}: message lacks the file: {exc}"
    finally:
        shutil.rmtree(folder, ignore_errors=True)


READERS = [
    "pose set",
    "encoder log",
    "tracker file",
    "config TOML",
    "result JSON",
    "workspace CSV",
    "configurations CSV",
    "targets CSV",
    "preset TOML",
    "mocap file",
    *(f"{kind} file" for kind in KIND_FILES),
]


@pytest.mark.parametrize("name", READERS)
def test_mutated_files_parse_or_name_the_file(name, samples):
    """Every reader either parses a mutated file or raises a PincalError that names it."""

    @settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(st.data())
    def run(data):
        _check(name, samples, data.draw)

    run()


def test_the_unmutated_samples_parse(samples):
    """The fuzz starts from valid files (otherwise it would only test the first error)."""
    folder = Path(tempfile.mkdtemp(prefix="pincal-fuzz-"))
    try:
        for data, reader, suffix in samples.values():
            path = folder / f"ok{suffix}"
            path.write_bytes(data)
            reader(path)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def test_a_result_naming_no_frame_of_its_robot_names_the_file(demo, tmp_path):
    """A result JSON whose ``frame`` is not a frame of its robot: a DataError naming the file and the field.

    (Found by the mutation fuzz above: the robot's own FrameNotFound came out without the file.)
    """
    import json

    data = json.loads((demo / "result.json").read_text())
    data["frame"] = "de"
    bad = tmp_path / "result.json"
    bad.write_text(json.dumps(data))
    with pytest.raises(DataError, match="'frame': frame 'de' does not exist") as err:
        load_result(bad)
    assert str(bad) in str(err.value)
