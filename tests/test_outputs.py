"""Outputs of a command: never over an input, checked before the work, written all or none."""

from __future__ import annotations

import errno
import os
import re
import select
import shutil
import signal
import stat
import threading
import time

import pytest

import pincal.io.transaction
from pincal.exceptions import UsageError
from pincal.io.transaction import Outputs, WriteError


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
    reader = threading.Thread(target=lambda: got.append(fifo.read_bytes()), daemon=True)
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


# -- issue 25: links and special files ---------------------------------------------------------


def test_a_link_is_written_through_and_stays_a_link(tmp_path):
    """A link to a file gets the new content in the file it points at; the link itself is never replaced."""
    from pincal.io.transaction import write_file

    (tmp_path / "data").mkdir()
    real = tmp_path / "data" / "r.json"
    real.write_text("old")
    link = tmp_path / "r.json"
    link.symlink_to("data/r.json")
    write_file(link, "new")
    assert link.is_symlink() and os.readlink(link) == "data/r.json" and real.read_text() == "new"
    dangling = tmp_path / "d.json"  # points at a file not made yet, in a folder that exists
    dangling.symlink_to("data/d.json")
    write_file(dangling, "made")
    assert dangling.is_symlink() and (tmp_path / "data" / "d.json").read_text() == "made"
    assert _files(tmp_path) == ["d.json", "data", "data/d.json", "data/r.json", "r.json"]
    bad = tmp_path / "bad.json"
    bad.symlink_to("nowhere/x.json")
    with pytest.raises(
        UsageError, match="bad.json: it is a link to .*nowhere/x.json, and the folder .*nowhere does not"
    ):
        Outputs().file(bad)
    assert bad.is_symlink() and not (tmp_path / "nowhere").exists()


def test_a_link_to_a_descriptor_writes_onto_it(tmp_path):
    """A link into /proc/self/fd (what /dev/stdout is) writes onto that descriptor, at its offset.

    The reported case: ``--json /dev/stdout > o.json`` as root replaced the system's link by a
    file. Here the link is in a temporary folder and the descriptor a file opened like a shell's
    ``> o.json``: the file keeps what was printed before, gets the JSON after it, and is the same
    file; the link stays a link.
    """
    o_json = tmp_path / "o.json"
    fd = os.open(o_json, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        os.write(fd, b"tables\n")
        inode = os.fstat(fd).st_ino
        link = tmp_path / "stdout"
        link.symlink_to(f"/proc/self/fd/{fd}")
        outputs = Outputs()
        outputs.file(link)
        with outputs.transaction():
            outputs.write_text(link, '{"ok": true}\n')
    finally:
        os.close(fd)
    assert o_json.read_text() == 'tables\n{"ok": true}\n' and o_json.stat().st_ino == inode
    assert link.is_symlink() and os.readlink(link) == f"/proc/self/fd/{fd}"
    assert _files(tmp_path) == ["o.json", "stdout"]


def test_dev_stdout_is_standard_output(tmp_path, capfd):
    """A link to standard output's descriptor counts as '-': the tables then go to stderr, once only."""
    link = tmp_path / "out"
    link.symlink_to("/proc/self/fd/1")
    outputs = Outputs()
    outputs.file(link)
    assert outputs.stdout_taken
    with pytest.raises(UsageError, match="only one output can go to standard output"):
        outputs.file("-")
    with outputs.transaction():
        outputs.write_text(link, "json\n")
    assert capfd.readouterr().out == "json\n" and link.is_symlink()


def test_a_link_to_a_fifo_is_written_into(tmp_path):
    """A FIFO reached through a link is written directly: neither the link nor the FIFO is replaced."""
    from pincal.io.transaction import write_file

    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    link = tmp_path / "link"
    link.symlink_to(fifo)
    got = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_bytes()), daemon=True)
    reader.start()
    write_file(link, "through the link")
    reader.join(timeout=10)
    assert got == [b"through the link"]
    assert link.is_symlink() and stat.S_ISFIFO(fifo.stat().st_mode) and _files(tmp_path) == ["link", "pipe"]


# -- issue 25: the transaction -----------------------------------------------------------------

FILES = ["a/x.json", "a/y.csv", "b/z.txt", "b/new.txt"]  # b/new.txt does not exist before
FOLDERS = {"rep": ["report.md", "plots/p.png"], "fresh": ["one.txt", "sub/two.txt"]}  # rep exists, fresh not
OLD_FILES = ["a/x.json", "a/y.csv", "b/z.txt", "rep/report.md"]
TARGETS = FILES + [f"{d}/{rel}" for d, files in FOLDERS.items() for rel in files]


def _content(rel: str, gen: str) -> str:
    return f"{gen} {rel}\n" * 200


def _old_state(root):
    shutil.rmtree(root, ignore_errors=True)
    for d in ("", "a", "b", "rep"):
        (root / d).mkdir(exist_ok=True)
    for rel in OLD_FILES:
        (root / rel).write_text(_content(rel, "old"))
    return _files(root)


def _plan(root) -> Outputs:
    outputs = Outputs()
    for rel in FILES:
        outputs.file(root / rel)
    for d, files in FOLDERS.items():
        outputs.folder(root / d, files)
    return outputs


def _commit(root, gen: str) -> None:
    outputs = _plan(root)
    with outputs.transaction():
        for rel in FILES:
            outputs.write_text(root / rel, _content(rel, gen))
        for d, files in FOLDERS.items():
            for rel in files:
                outputs.write_text(root / d / rel, _content(f"{d}/{rel}", gen))


def _recover(root) -> None:
    """The next run on the same outputs (it writes nothing: its start recovers)."""
    with _plan(root).transaction():
        pass


def _generation(root, old_listing) -> str:
    """The one generation every target is entirely of ('old': as before, folders included)."""
    listing = _files(root)
    assert not [name for name in listing if "pincal-" in name], listing  # no scratch, lock or journal left
    gens = set()
    for rel in TARGETS:
        path = root / rel
        if not path.exists():
            assert rel not in OLD_FILES, f"{rel} is gone"
            gens.add("old")
            continue
        text = path.read_text()
        gen = text.split(" ", 1)[0]
        assert text == _content(rel, gen), f"{rel} is partly written"
        gens.add(gen)
    assert len(gens) == 1, f"a mixed set: {gens}"
    gen = gens.pop()
    if gen == "old":
        assert listing == old_listing  # the folders a rolled-back commit had made are gone too
    return gen


def _in_child(work) -> int:
    """Run ``work()`` in a forked process; its wait status (killed by a signal, or its exit code)."""
    pid = os.fork()
    if pid == 0:  # the child: never back into pytest
        code = 1
        try:
            work()
            code = 0
        except BaseException:
            import traceback

            traceback.print_exc()
        finally:
            os._exit(code)
    return os.waitpid(pid, 0)[1]


def _no_links(*_a, **_k):
    raise OSError(errno.EPERM, "Operation not permitted")


@pytest.mark.slow
@pytest.mark.parametrize("links", [True, False], ids=["hard-link-backups", "no-hard-links"])
def test_kill_9_at_every_step_of_a_commit(tmp_path, monkeypatch, links):
    """SIGKILL at each step of an 8-file commit over 2 folders and 2 output folders (one new).

    After the next run's recovery every target is entirely old (killed before the journal was
    written: the folders the commit made are gone too) or entirely new (killed after), all
    together, and no scratch, backup, lock or journal file is left.
    """
    root = tmp_path / "out"
    steps: list[str] = []
    old = _old_state(root)
    with monkeypatch.context() as m:
        m.setattr(pincal.io.transaction, "_HOOK", steps.append)
        if not links:
            m.setattr(os, "link", _no_links)
        _commit(root, "new")
    assert _generation(root, old) == "new"
    point = steps.index("journal")
    assert any(s.startswith("backup ") for s in steps) and any(s.startswith("renamed ") for s in steps)
    assert links or any(s.startswith("moved aside ") for s in steps)

    for k in range(1, len(steps) + 1):
        _old_state(root)

        def killed_at_step_k(k=k):
            seen = []

            def hook(name):
                seen.append(name)
                if len(seen) == k:
                    os.kill(os.getpid(), signal.SIGKILL)

            pincal.io.transaction._HOOK = hook
            if not links:
                os.link = _no_links
            _commit(root, "new")

        status = _in_child(killed_at_step_k)
        assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL, (k, steps[k - 1])
        _recover(root)
        assert _generation(root, old) == ("old" if k <= point else "new"), (k, steps[k - 1])


@pytest.mark.slow
def test_kill_9_at_random_moments(tmp_path):
    """A process committing generation after generation, killed at random: always one whole generation.

    At least 40 kills, and more (up to 400) until they have landed in more than 10 generations: on
    a loaded machine a child may not commit at all within the first kills' delays.
    """
    import random

    root = tmp_path / "out"
    old = _old_state(root)
    rng = random.Random(25)
    seen: set[str] = set()
    for i in range(400):
        if i >= 40 and len(seen) > 10:
            break

        def commit_forever(i=i):
            for g in range(10**6):
                _commit(root, f"g{i}.{g}")

        pid = os.fork()
        if pid == 0:
            try:
                commit_forever()
            finally:
                os._exit(1)
        time.sleep(rng.uniform(0.0, 0.08))
        os.kill(pid, signal.SIGKILL)
        status = os.waitpid(pid, 0)[1]
        assert os.WIFSIGNALED(status), "the committing process failed"
        _recover(root)
        seen.add(_generation(root, old))
    assert len(seen) > 10  # the kills landed in many different generations


def test_recovery_rolls_back_when_the_commit_cannot_be_finished(tmp_path):
    """Killed after the first rename; a staged file is then lost: the next run puts every target back."""
    root = tmp_path / "out"
    old = _old_state(root)
    first = {}

    def killed_after_the_first_rename():
        def hook(name):
            if name.startswith("renamed "):
                os.kill(os.getpid(), signal.SIGKILL)

        pincal.io.transaction._HOOK = hook
        _commit(root, "new")

    status = _in_child(killed_after_the_first_rename)
    assert os.WIFSIGNALED(status)
    replaced = [rel for rel in TARGETS if (root / rel).exists() and (root / rel).read_text().startswith("new")]
    assert len(replaced) == 1  # the mixed set a plain rename loop would leave
    staged = sorted(root.rglob("*.pincal-tmp"))
    first["lost"] = next(p for p in staged if p.is_file() and "b" in p.parent.name)
    first["lost"].unlink()
    _recover(root)
    assert _generation(root, old) == "old"


def test_a_run_killed_while_it_recovers(tmp_path):
    """A killed commit, then a run on one of its outputs killed while finishing it: the third run finishes it."""
    root = tmp_path / "out"
    old = _old_state(root)

    def killed_at_the_first_rename(plan):
        def work():
            def hook(name):
                if name.startswith("renamed "):
                    os.kill(os.getpid(), signal.SIGKILL)

            pincal.io.transaction._HOOK = hook
            plan()

        assert os.WIFSIGNALED(_in_child(work))

    killed_at_the_first_rename(lambda: _commit(root, "new"))
    one = Outputs()
    one.file(root / "b" / "z.txt")  # not the output whose folder holds the journal: found through its lock
    killed_at_the_first_rename(one.transaction().__enter__)
    with one.transaction():
        pass
    assert _generation(root, old) == "new"


def test_two_runs_on_the_same_outputs(tmp_path):
    """The second run, while the first one commits, says so in one line; the first wins entirely."""
    root = tmp_path / "out"
    old = _old_state(root)
    ready_r, ready_w = os.pipe()
    go_r, go_w = os.pipe()

    def first_run():
        def hook(name):
            if name.startswith("renamed "):  # halfway: some targets replaced, others not yet
                os.write(ready_w, b"x")
                os.read(go_r, 1)

        pincal.io.transaction._HOOK = hook
        _commit(root, "first")

    pid = os.fork()
    if pid == 0:
        os._exit(_in_child(first_run) and 1)
    try:
        assert select.select([ready_r], [], [], 60)[0], "the first run did not start its commit"
        with pytest.raises(WriteError, match=r"cannot write .*: another pincal run \(pid \d+\) is writing it"):
            _commit(root, "second")
    finally:
        os.write(go_w, b"x" * 100)
        assert os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1]) == 0
    assert _generation(root, old) == "first"


def test_a_stale_lock_and_leftovers_of_a_killed_run(tmp_path):
    """The next run removes exactly its outputs' leftovers (any id), never another output's."""
    from pincal.io.transaction import write_file

    ident = "0123456789ab"
    own = [f".r.json.{ident}.pincal-tmp", f".r.json.{ident}.pincal-old", ".r.json.pincal-lock"]
    foreign = [f".r.json.bak.{ident}.pincal-tmp", ".r.json.x.pincal-tmp", "notes.txt"]
    for name in own + foreign:
        (tmp_path / name).write_text("left behind")
    write_file(tmp_path / "r.json", "new")
    assert _files(tmp_path) == sorted([*foreign, "r.json"])


def test_ctrl_c_right_after_a_scratch_file_is_created(tmp_path, monkeypatch):
    """An interrupt between the creation of a scratch file and its first byte leaves nothing."""
    root = tmp_path / "out"
    old = _old_state(root)

    def interrupt(name):
        if name.startswith("created "):
            raise KeyboardInterrupt

    monkeypatch.setattr(pincal.io.transaction, "_HOOK", interrupt)
    with pytest.raises(KeyboardInterrupt):
        _commit(root, "new")
    assert _generation(root, old) == "old"


def test_a_signal_during_the_commit_is_held_until_it_is_done(tmp_path, monkeypatch, python_sigint):
    """Ctrl-C after the first rename: every output lands, then the interrupt is delivered."""
    from pincal.io.transaction import landed

    root = tmp_path / "out"
    old = _old_state(root)
    sent = []

    def interrupt(name):
        if name.startswith("renamed ") and not sent:
            sent.append(name)
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(pincal.io.transaction, "_HOOK", interrupt)
    before = landed()
    with pytest.raises(KeyboardInterrupt):
        _commit(root, "new")
    assert sent and landed() == before + 1
    assert _generation(root, old) == "new"


def test_an_error_between_the_renames_puts_every_target_back(tmp_path, monkeypatch):
    """A folder removed between two renames: the first target is restored, the error names the second."""
    root = tmp_path / "out"
    old = _old_state(root)

    def remove_b(name):
        if name == f"renamed {root / 'a' / 'x.json'}":
            shutil.rmtree(root / "b")

    monkeypatch.setattr(pincal.io.transaction, "_HOOK", remove_b)
    with pytest.raises(WriteError) as info:
        _commit(root, "new")
    message = str(info.value)
    assert message.startswith(f"cannot write {root / 'b'}") and "pincal-" not in message
    assert f"the folder {root / 'b'} was removed during the run" in message
    assert "every output was left as it was" in message
    assert (root / "a" / "x.json").read_text() == _content("a/x.json", "old")
    old.remove("b/z.txt")
    old.remove("b")
    assert _files(root) == old  # nothing else changed, no scratch file left, b not created again


def test_a_permission_error_in_the_commit_names_the_output(tmp_path, monkeypatch):
    """A rename refused (permission): the target is named, not the scratch file; nothing changes."""
    root = tmp_path / "out"
    old = _old_state(root)
    real_rename = os.rename

    def refuse(src, dst):
        if str(dst).endswith("y.csv"):
            raise PermissionError(errno.EACCES, "Permission denied", str(src))
        real_rename(src, dst)

    monkeypatch.setattr(os, "rename", refuse)
    with pytest.raises(WriteError, match=f"cannot write {root / 'a' / 'y.csv'}: Permission denied"):
        _commit(root, "new")
    monkeypatch.undo()
    assert _generation(root, old) == "old"


@pytest.mark.parametrize("which", ["a staged file", "the journal"])
def test_a_full_disk_names_the_output_and_changes_nothing(tmp_path, monkeypatch, which):
    """ENOSPC while staging or writing the journal: 'cannot write TARGET: No space...', every target old."""
    root = tmp_path / "out"
    old = _old_state(root)
    real_write_all = pincal.io.transaction._write_all
    written = []

    def full(fd, data):
        is_journal = data.startswith(b'{\n "pincal_journal"')
        if (which == "the journal" and is_journal) or (which == "a staged file" and len(written) == 2):
            real_write_all(fd, data[: len(data) // 2])
            raise OSError(errno.ENOSPC, "No space left on device")
        written.append(fd)
        real_write_all(fd, data)

    monkeypatch.setattr(pincal.io.transaction, "_write_all", full)
    with pytest.raises(WriteError) as info:
        _commit(root, "new")
    assert re.fullmatch(rf"cannot write {re.escape(str(root))}/\S+: No space left on device", str(info.value))
    assert "pincal-" not in str(info.value)
    assert _generation(root, old) == "old"


def test_an_output_folder_removed_during_the_run_is_not_made_again(tmp_path):
    """The folder of a file output, or an output folder, removed while the work ran: an error naming it."""
    (tmp_path / "d").mkdir()
    outputs = Outputs()
    outputs.file(tmp_path / "d" / "r.json")
    shutil.rmtree(tmp_path / "d")
    with pytest.raises(WriteError, match=f"cannot write .*r.json: the folder {tmp_path / 'd'} was removed"):
        with outputs.transaction():
            outputs.write_text(tmp_path / "d" / "r.json", "x")
    assert _files(tmp_path) == []

    out = tmp_path / "demo"
    out.mkdir()
    outputs = Outputs()
    outputs.folder(out)
    with pytest.raises(WriteError, match=f"cannot write {out}: the folder {out} was removed during the run"):
        with outputs.transaction():
            stage = outputs.staging_folder(out)
            (stage / "a.csv").write_text("x")
            shutil.rmtree(out)
            (stage / "b.csv").write_text("y")  # the work goes on writing: the error names the folder
    assert _files(tmp_path) == []


def test_an_unwritable_place_is_refused_before_any_work(tmp_path, monkeypatch):
    """A folder where no file can be created (a read-only mount, /sys) is refused when planned."""
    real_open = os.open

    def read_only(path, flags, mode=0o777, **kw):
        if str(path).startswith(str(tmp_path)) and flags & os.O_CREAT:
            raise OSError(errno.EROFS, "Read-only file system")
        return real_open(path, flags, mode, **kw)

    monkeypatch.setattr(os, "open", read_only)
    with pytest.raises(UsageError, match="cannot write .*r.json: the folder .* is not writable \\(Read-only file"):
        Outputs().file(tmp_path / "r.json")
    with pytest.raises(UsageError, match="cannot write .*rep: the folder .* is not writable \\(Read-only file"):
        Outputs().folder(tmp_path / "rep")
    monkeypatch.undo()
    if os.path.isdir("/sys/kernel"):  # sysfs: even root cannot create a file there
        with pytest.raises(UsageError, match="cannot write /sys/out.json: the folder /sys is not writable"):
            Outputs().file("/sys/out.json")


# -- issue 25: the command line ----------------------------------------------------------------


def test_cli_json_through_a_link_to_standard_output(pose_file, tmp_path, capfd):
    """``--json LINK`` with LINK -> /proc/self/fd/1 (what /dev/stdout is): the JSON on stdout, the link kept."""
    import json

    from pincal.cli import main

    link = tmp_path / "stdout"
    link.symlink_to("/proc/self/fd/1")
    assert main(["calibrate", str(pose_file), "-q", "--json", str(link)]) == 0
    out, err = capfd.readouterr()
    assert json.loads(out)["robot"] == "linkage"  # only the JSON: the tables went to stderr
    assert " -> " in err and " mm" in err  # -q's summary
    assert link.is_symlink() and os.readlink(link) == "/proc/self/fd/1"


def _one_line(capsys) -> str:
    """The one error line on stderr (the calibration's warnings aside), naming no scratch file."""
    err = capsys.readouterr().err
    lines = [line for line in err.strip().splitlines() if not line.startswith("warning: ")]
    assert len(lines) == 1 and "Traceback" not in err and "pincal-" not in err, err
    return lines[0]


def test_cli_full_disk_names_the_output_and_leaves_no_empty_report_folder(pose_file, tmp_path, monkeypatch, capsys):
    """ENOSPC on the second of many staged files: exit 1, its path named, the JSON old, no report folder."""
    from pincal.cli import main

    old = tmp_path / "r.json"
    old.write_text("old json")
    real_write_all = pincal.io.transaction._write_all
    calls = []

    def full(fd, data):
        calls.append(fd)
        if len(calls) == 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        real_write_all(fd, data)

    monkeypatch.setattr(pincal.io.transaction, "_write_all", full)
    csv, rep = tmp_path / "p.csv", tmp_path / "rep"
    args = ["calibrate", str(pose_file), "-q", "--json", str(old), "--csv", str(csv), "--report", str(rep)]
    assert main(args) == 1
    assert _one_line(capsys) == f"pincal: error: cannot write {csv}: No space left on device"
    assert old.read_text() == "old json" and _files(tmp_path) == ["poses.csv", "r.json"]


def test_cli_output_folder_removed_during_the_run(pose_file, tmp_path, monkeypatch, capsys):
    """--report DIR removed while the calibration runs: exit 1, 'DIR was removed', DIR not made again."""
    import pincal.calibration.pipeline
    from pincal.cli import main

    rep = tmp_path / "rep"
    rep.mkdir()
    real = pincal.calibration.pipeline.run_calibration

    def calibrate_and_remove(*a, **k):
        shutil.rmtree(rep)
        return real(*a, **k)

    monkeypatch.setattr(pincal.calibration.pipeline, "run_calibration", calibrate_and_remove)
    json_ = tmp_path / "r.json"
    assert main(["calibrate", str(pose_file), "-q", "--report", str(rep), "--json", str(json_)]) == 1
    line = _one_line(capsys)
    assert line.startswith(f"pincal: error: cannot write {rep}: the folder {rep} was removed during the run"), line
    assert _files(tmp_path) == ["poses.csv"]


def test_cli_second_run_on_the_same_outputs(pose_file, tmp_path, capsys):
    """While another run commits r.json, ``calibrate --json r.json`` says so in one line, exit 1."""
    from pincal.cli import main

    target = tmp_path / "r.json"
    target.write_text("the first run's")
    ready_r, ready_w = os.pipe()
    go_r, go_w = os.pipe()

    def hold():
        def hook(name):
            if name.startswith("created "):
                os.write(ready_w, b"x")
                os.read(go_r, 1)

        pincal.io.transaction._HOOK = hook
        pincal.io.transaction.write_file(target, "the first run's, new")

    pid = os.fork()
    if pid == 0:
        os._exit(_in_child(hold) and 1)
    try:
        assert select.select([ready_r], [], [], 60)[0], "the first run did not start"
        assert main(["calibrate", str(pose_file), "-q", "--json", str(target)]) == 1
        line = _one_line(capsys)
    finally:
        os.write(go_w, b"x")
        assert os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1]) == 0
    assert re.fullmatch(
        rf"pincal: error: cannot write {re.escape(str(target))}: another pincal run \(pid \d+\) is writing it; "
        "run again when it has finished",
        line,
    )
    assert target.read_text() == "the first run's, new" and _files(tmp_path) == ["poses.csv", "r.json"]
