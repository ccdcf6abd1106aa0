"""Outputs of a command: never over an input, checked before the work, written all or none."""

from __future__ import annotations

import os
import stat
import threading

import pytest

from pincal.exceptions import UsageError
from pincal.io.transaction import Outputs


def _files(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def test_an_output_is_never_an_input_by_path_link_or_inode(tmp_path):
    """The same file, a symbolic link to it, a hard link to it and a path through '..' are refused."""
    data = tmp_path / "poses.csv"
    data.write_text("input")
    (tmp_path / "sub").mkdir()
    (tmp_path / "link.csv").symlink_to(data)
    os.link(data, tmp_path / "hard.csv")
    for candidate in (data, tmp_path / "link.csv", tmp_path / "hard.csv", tmp_path / "sub" / ".." / "poses.csv"):
        with pytest.raises(UsageError, match=f"refusing to overwrite input {data}"):
            Outputs([data]).file(candidate)
    with pytest.raises(UsageError, match="refusing to overwrite input"):
        Outputs([data]).folder(tmp_path, files=["poses.csv"])
    assert data.read_text() == "input"


@pytest.mark.parametrize(
    "make,message",
    [
        (lambda d: d / "missing" / "out.json", "the folder .*missing does not exist"),
        (lambda d: d, "it is a folder; give a file name"),
    ],
)
def test_unwritable_outputs_are_one_line_before_any_work(tmp_path, make, message):
    """A file output in a missing folder, or onto a folder, is refused: 'cannot write PATH: reason'."""
    with pytest.raises(UsageError, match=f"cannot write .*: {message}"):
        Outputs().file(make(tmp_path))


def test_folder_outputs(tmp_path):
    """A folder output is created under an existing parent; a file in its place is refused."""
    (tmp_path / "f").write_text("x")
    with pytest.raises(UsageError, match="cannot write .*f: it is a file, not a folder"):
        Outputs().folder(tmp_path / "f")
    with pytest.raises(UsageError, match="does not exist"):
        Outputs().folder(tmp_path / "a" / "b")
    assert Outputs().folder(tmp_path / "new") == tmp_path / "new"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_folder_is_refused(tmp_path):
    """A folder without write permission is refused before the work."""
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(stat.S_IRUSR | stat.S_IXUSR)
    try:
        with pytest.raises(UsageError, match="is not writable"):
            Outputs().file(ro / "out.csv")
    finally:
        ro.chmod(stat.S_IRWXU)


def test_all_or_none(tmp_path):
    """An error after some outputs were staged leaves every target as it was and no temporary file."""
    a, b = tmp_path / "a.json", tmp_path / "b.csv"
    a.write_text("old a")
    outputs = Outputs()
    outputs.file(a)
    outputs.file(b)
    with pytest.raises(RuntimeError), outputs.transaction():
        outputs.write_text(a, "new a")
        raise RuntimeError("the URDF export failed")
    assert a.read_text() == "old a" and not b.exists()
    assert _files(tmp_path) == ["a.json"]
    with outputs.transaction():
        outputs.write_text(a, "new a")
        outputs.write_text(b, "new b")
    assert a.read_text() == "new a" and b.read_text() == "new b" and _files(tmp_path) == ["a.json", "b.csv"]
    assert stat.S_IMODE(b.stat().st_mode) & 0o644 == 0o644


def test_staging_folder_moves_everything_or_nothing(tmp_path):
    """Files written into a staging folder land in the output folder only at the commit."""
    out = tmp_path / "demo"
    outputs = Outputs()
    outputs.folder(out)
    with pytest.raises(KeyboardInterrupt), outputs.transaction():
        stage = outputs.staging_folder(out)
        (stage / "raw").mkdir()
        (stage / "raw" / "log.csv").write_text("x")
        raise KeyboardInterrupt
    assert _files(tmp_path) == []
    with outputs.transaction():
        stage = outputs.staging_folder(out)
        (stage / "raw").mkdir()
        (stage / "raw" / "log.csv").write_text("x")
        (stage / "report.html").write_text("y")
    assert _files(tmp_path) == ["demo", "demo/raw", "demo/raw/log.csv", "demo/report.html"]


def test_fifo_and_stdout_are_written_directly(tmp_path, capfdbinary):
    """A FIFO is written into (never replaced by a rename); '-' goes to standard output, only once."""
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_bytes()))
    reader.start()
    outputs = Outputs()
    outputs.file(fifo)
    out = outputs.file("-")
    assert outputs.stdout_taken
    with outputs.transaction():
        outputs.write_text(fifo, "through the pipe")
        outputs.write_text(out, '{"ok": true}\n')
    reader.join(timeout=10)
    assert got == [b"through the pipe"] and stat.S_ISFIFO(fifo.stat().st_mode)
    assert capfdbinary.readouterr().out == b'{"ok": true}\n'
    with pytest.raises(UsageError, match="only one output can go to standard output"):
        outputs.file("-")


def test_the_same_output_twice_is_refused(tmp_path):
    """Two outputs of one command on one path would overwrite each other: refused."""
    outputs = Outputs()
    outputs.file(tmp_path / "r.json")
    with pytest.raises(UsageError, match="is given for two outputs"):
        outputs.file(tmp_path / "." / "r.json")


def test_short_writes_are_continued(tmp_path):
    """A pipe takes a large output in pieces: every byte arrives (the commit does not drop the rest)."""
    from pincal.io.transaction import _write_all

    r, w = os.pipe()
    data = os.urandom(1 << 20)  # 16x a Linux pipe buffer: os.write returns short counts
    got = bytearray()

    def read():
        while chunk := os.read(r, 4096):
            got.extend(chunk)

    reader = threading.Thread(target=read)
    reader.start()
    _write_all(w, data)
    os.close(w)
    reader.join()
    os.close(r)
    assert bytes(got) == data


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="no /dev/full")
def test_a_full_disk_is_an_error_line_not_a_bug(pose_file, tmp_path, capsys):
    """--json onto a full device: exit 1, one line naming it, no other output file landed."""
    from pincal.cli import main

    csv = tmp_path / "params.csv"
    status = main(["calibrate", str(pose_file), "-q", "--json", "/dev/full", "--csv", str(csv)])
    err = capsys.readouterr().err
    assert status == 1
    assert "pincal: error: cannot write /dev/full: No space left on device" in err
    assert "internal error" not in err and "Traceback" not in err
    assert not csv.exists() and _files(tmp_path) == ["poses.csv"]


def test_a_closed_pipe_is_an_error_and_a_failure(pose_file):
    """--json - into a pipe whose reader has gone: exit 1 and the reason, never a silent exit 0."""
    import subprocess
    import sys

    proc = subprocess.Popen(
        [sys.executable, "-m", "pincal.cli", "calibrate", str(pose_file), "-q", "--json", "-"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    proc.stdout.close()  # the reader goes away before anything is written
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 1, err
    assert "cannot write standard output: Broken pipe" in err and "Traceback" not in err
