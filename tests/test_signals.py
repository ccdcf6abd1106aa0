"""Ctrl-C and SIGTERM: at any moment, one line, the documented status, no traceback, nothing left."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

COMMAND = [sys.executable, "-c", "from pincal._command import run; raise SystemExit(run())"]


def _wait_for_pincal(pid: int, timeout: float = 60.0) -> None:
    """Wait until the process runs pincal's code: its SIGTERM handler shows in /proc.

    The interpreter's own start-up, before any line of pincal, is outside any program's reach.
    """
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        status = Path(f"/proc/{pid}/status").read_text()
        caught = int(next(line.split()[1] for line in status.splitlines() if line.startswith("SigCgt")), 16)
        if caught & (1 << (signal.SIGTERM - 1)):
            return
        time.sleep(0.001)
    raise AssertionError("pincal did not start")


def _interrupt(args: list[str], after: float, folder: Path, sig: int = signal.SIGINT) -> tuple[int, str]:
    proc = subprocess.Popen([*COMMAND, *args], cwd=folder, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    _wait_for_pincal(proc.pid)
    time.sleep(after)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    return proc.returncode, err


@pytest.mark.slow
@pytest.mark.parametrize("after", [0.0, 0.01, 0.05, 0.2, 0.5, 1.0, 2.0, 3.5])
def test_ctrl_c_at_any_moment_of_the_demo(tmp_path, after):
    """Ctrl-C during start-up, imports or the work: 'pincal: interrupted', status 130, no output left.

    The delays count from the moment pincal's first line runs, so that imports are covered.
    """
    code, err = _interrupt(["demo", "--out", "out"], after, tmp_path)
    if code == 0:  # the demo can finish before a late signal; then its outputs are complete
        assert (tmp_path / "out" / "report.html").is_file()
        return
    assert code == 130, err
    assert err.strip().splitlines()[-1] == "pincal: interrupted" and "Traceback" not in err
    assert not (tmp_path / "out").exists()
    assert not list(tmp_path.glob(".*pincal-tmp*"))


@pytest.mark.slow
def test_sigterm_discards_the_outputs(tmp_path):
    """SIGTERM during a command ends it with 'pincal: terminated' (143) and leaves no file behind."""
    code, err = _interrupt(["demo", "--out", "out"], 1.5, tmp_path, signal.SIGTERM)
    assert code == 143, err
    assert err.strip().splitlines()[-1] == "pincal: terminated" and "Traceback" not in err
    assert os.listdir(tmp_path) == []


@pytest.mark.slow
def test_view_leaves_no_server_process(demo, tmp_path):
    """The viewer, serving or writing a page, starts no server process that could outlive it."""
    proc = subprocess.Popen([*COMMAND, "view", str(demo / "result.json")], stdout=subprocess.PIPE, text=True)
    try:
        assert "viewer at http://127.0.0.1:" in proc.stdout.readline()
        children = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True).stdout.split()
        assert children == []
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=20)
    assert proc.returncode == 0


#: pincal with a hook that sends itself SIGNAL at the first step of its outputs' transaction
#: whose name starts with STEP: ``[*HOOKED, STEP, SIGNAL, command...]``.
HOOKED = [
    sys.executable,
    "-c",
    "import os, sys\n"
    "import pincal.io.transaction as outputs\n"
    "step, signum = sys.argv.pop(1), int(sys.argv.pop(1))\n"
    "def hook(name):\n"
    "    if name.startswith(step):\n"
    "        outputs._HOOK = None\n"
    "        os.kill(os.getpid(), signum)\n"
    "outputs._HOOK = hook\n"
    "from pincal._command import run\n"
    "raise SystemExit(run())\n",
]
SIMULATE = ["simulate", "--robot", "linkage", "--kind", "pose", "--out", "sim", "--poses", "4", "--verify", "1", "-q"]
SIMULATED = ["identification.csv", "truth.json", "verification.csv", "verification_poses.csv"]


@pytest.mark.parametrize(
    "sig,what", [(signal.SIGINT, "interrupted"), (signal.SIGTERM, "terminated")], ids=["ctrl-c", "sigterm"]
)
def test_a_signal_during_the_commit_lets_it_finish_and_says_so(tmp_path, sig, what):
    """Ctrl-C or SIGTERM between two renames: every output lands, exit 0, and stderr says why."""
    proc = subprocess.run(
        [*HOOKED, "renamed ", str(int(sig)), *SIMULATE], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == f"pincal: {what} after writing every output (they are complete)"
    assert sorted(os.listdir(tmp_path)) == ["sim"] and sorted(os.listdir(tmp_path / "sim")) == SIMULATED


def test_ctrl_c_right_after_a_scratch_file_is_created_leaves_nothing(tmp_path):
    """Ctrl-C between the creation of the first scratch file and its first byte: 130, no file at all."""
    proc = subprocess.run(
        [*HOOKED, "created ", str(int(signal.SIGINT)), *SIMULATE],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 130, proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == "pincal: interrupted" and "Traceback" not in proc.stderr
    assert os.listdir(tmp_path) == []


#: Runs pincal with an import hook that signals the process itself when ``MODULE`` is first imported.
SIGNAL_ON_IMPORT = """
import os, signal, sys

class _SignalOnImport:
    def find_spec(self, name, path=None, target=None):
        if name == {module!r}:
            sys.meta_path.remove(self)
            os.kill(os.getpid(), signal.{sig})
        return None

sys.meta_path.insert(0, _SignalOnImport())
from pincal._command import run
raise SystemExit(run())
"""


@pytest.mark.parametrize(
    "module,sig,status,word",
    [
        ("trimesh.path", "SIGINT", 130, "interrupted"),  # inside trimesh's own except BaseException
        ("trimesh.path", "SIGTERM", 143, "terminated"),
        ("networkx", "SIGINT", 130, "interrupted"),  # an optional dependency trimesh guards the same way
    ],
)
def test_a_signal_inside_trimesh_imports_is_not_lost(demo, tmp_path, module, sig, status, word):
    """Ctrl-C or SIGTERM while trimesh imports (which catches BaseException) stops ``view --html``: no page."""
    code = SIGNAL_ON_IMPORT.format(module=module, sig=sig)
    args = ["view", str(demo / "result.json"), "--html", "v.html"]
    proc = subprocess.run(
        [sys.executable, "-c", code, *args], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == status, proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == f"pincal: {word}" and "Traceback" not in proc.stderr
    assert not (tmp_path / "v.html").exists()


def test_kept_signals_delivers_a_swallowed_signal_after_the_block(python_sigint):
    """A Ctrl-C caught by ``except BaseException`` inside kept_signals() is raised again when the block ends."""
    from pincal.io.interrupts import kept_signals

    before = signal.getsignal(signal.SIGINT)
    went_on = []
    with pytest.raises(KeyboardInterrupt):
        with kept_signals():
            try:
                signal.raise_signal(signal.SIGINT)
            except BaseException:  # what trimesh does around its optional imports
                pass
            went_on.append(True)
    assert went_on == [True] and signal.getsignal(signal.SIGINT) is before
    with kept_signals():  # no signal: nothing raised
        pass
