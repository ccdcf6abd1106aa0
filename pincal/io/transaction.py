"""The outputs of one command: checked before any work, never over an input, written all or none.

A command declares the files it reads and the outputs it will write before it computes
anything; :class:`Outputs` refuses, in one line, an output that is one of the inputs (same
resolved path or same inode, symbolic and hard links included), an existing folder where a
file is expected, a file where a folder is expected, a folder that does not exist and a
place where no file can be created (a probe file is created and removed there, so that a
read-only mount or ``/sys`` is refused before the work, even for root).

The work then writes its outputs into a transaction (:meth:`Outputs.transaction`), pincal's
only writer of files:

1. *Lock.* Each output gets a lock file beside it (``.NAME.pincal-lock``, held with
   ``flock``, which the kernel drops when its process dies), so that two runs on the same
   outputs never mix them: the second says so in one line and writes nothing.
2. *Recover.* A lock file names the journal of the run that held it last. If that run died
   in its commit (``kill -9``, a power cut), its journal is finished first: rolled forward,
   or back when that is no longer possible; then every scratch file such a run left beside
   the outputs is removed (as ``git`` does with its lock files).
3. *Stage.* Every file is written into a scratch file beside its target
   (``.NAME.ID.pincal-tmp``; the files of an output folder into one scratch folder) and
   fsynced. An error, Ctrl-C or SIGTERM here discards them: no target has changed.
4. *Commit.* Each target that exists gets a backup (a hard link, ``.NAME.ID.pincal-old``;
   the old file is renamed aside instead where hard links are not supported), then the
   journal (``.NAME.ID.pincal-journal``: target, staged file, backup and their inodes) is
   written, fsynced and renamed into place: that is the commit point. Only then are the
   staged files renamed onto their targets. An error during the renames (a folder removed,
   a full disk) rolls every target back from its backup. Ctrl-C and SIGTERM are held until
   the commit is done, then delivered; :func:`landed` lets the command line tell the user
   that the outputs are complete.

So after an error, a signal or ``kill -9`` every target is entirely old or entirely new, all
of them together (after ``kill -9``: once the next run on them has recovered).

Links and special files: an output that is a symbolic link is written through to the file
it points at (the link stays a link); a device or FIFO, directly or through a link, is
written into, never replaced; ``-``, ``/dev/stdout`` and ``/dev/fd/N`` write to this
process's descriptor. Such direct writes cannot be undone, so they go first at the commit:
if one fails, no other output lands.

Like ``rsync`` and ``git``, pincal never creates a missing parent folder of a named output
file: a typo in a path is an error, not a new folder. Output *folders* (``--out``,
``--report``) are created when their parent exists; one that existed when the command was
planned and is removed during the run is an error naming it, not created again.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import re
import secrets
import shutil
import signal
import stat
import sys
import threading
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pincal.exceptions import OutputError, PincalError, UsageError

#: The path that means standard output.
STDOUT = "-"

#: Called with the name of each step of a transaction ("created PATH", "journal", "renamed
#: PATH", ...). Tests stop, interrupt or kill the process there; None in normal runs.
_HOOK: Callable[[str], None] | None = None

#: Errors of a file system that has no hard links (the old file is then renamed aside).
_NO_LINKS = {errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EMLINK, errno.EXDEV, errno.ENOSYS, errno.EACCES}

#: Errors of a file system that has no ``flock`` (the journal still keeps every target whole).
_NO_LOCKS = {errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOTSUP, errno.ENOSYS, errno.EINVAL}

_landed = 0  # outermost transactions committed in this process (see landed())
_depth = 0  # transactions open in this process: a transaction inside another one is not an output
_holding = False  # signals are being held (_held blocks do not nest)


def landed() -> int:
    """How many outermost transactions have committed in this process.

    The command line compares it before and after a command: a Ctrl-C or SIGTERM that
    arrives once the outputs have landed (held during the commit, or just after it) exits
    with status 0 and says that the outputs are complete, instead of claiming an interruption
    that lost them. A transaction opened inside another one (a one-file write into a staging
    folder) does not count: the outer one decides what lands.
    """
    return _landed


def _step(name: str) -> None:
    if _HOOK is not None:
        _HOOK(name)


def _new_id() -> str:
    return secrets.token_hex(6)  # 12 hex digits: the scratch-name pattern of _Area.leftovers


class CannotWrite(UsageError):
    """An output refused when it is planned, before any work: ``cannot write PATH: reason``.

    Attributes:
        path: The output as the user named it.
        reason: Why, and what would be valid.
    """

    def __init__(self, path: str | Path, reason: str):
        self.path = str(path)
        self.reason = reason
        super().__init__(f"cannot write {path}: {reason}")


def cannot(path: str | Path, reason: str) -> CannotWrite:
    """The one-line refusal ``cannot write PATH: reason`` (before any work: a usage error)."""
    return CannotWrite(path, reason)


class WriteError(OutputError):
    """An output could not be written after the work (full disk, removed folder, closed pipe...).

    Attributes:
        path: The output as the user named it (never a scratch file).
        reason: Why, e.g. ``No space left on device``.
    """

    def __init__(self, path: str | Path, reason: str):
        self.path = str(path)
        self.reason = reason
        super().__init__(f"cannot write {path}: {reason}")


def _reason(exc: OSError, folder: Path | None = None) -> str:
    """Why ``exc`` happened, in words; a folder that vanished is named as such."""
    if folder is not None and exc.errno == errno.ENOENT and not folder.is_dir():
        return f"the folder {folder} was removed during the run (pincal does not create it again)"
    return exc.strerror or str(exc)


def check_writable_folder(folder: Path, create: bool = False) -> None:
    """Raise :func:`cannot` unless ``folder`` is (or, with ``create``, can be made) a writable folder."""
    if folder.exists():
        if not folder.is_dir():
            raise cannot(folder, "it is a file, not a folder")
        if not os.access(folder, os.W_OK | os.X_OK):
            raise cannot(folder, "the folder is not writable")
        return
    parent = folder.parent
    if not create or not parent.is_dir():
        raise cannot(folder, f"the folder {parent if create else folder} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise cannot(folder, f"the folder {parent} is not writable")


# -- names of the scratch files --------------------------------------------------------------


@dataclass(frozen=True)
class _Area:
    """A folder and a stem: the names of one output's lock and scratch files in that folder."""

    folder: Path
    stem: str

    @property
    def lock(self) -> Path:
        return self.folder / f".{self.stem}.pincal-lock"

    def scratch(self, tid: str, kind: str) -> Path:
        return self.folder / f".{self.stem}.{tid}.pincal-{kind}"

    def leftovers(self) -> list[Path]:
        """Scratch files of this output left by any earlier run (exactly its stem, any id)."""
        pattern = re.compile(rf"\.{re.escape(self.stem)}\.[0-9a-f]{{12}}\.pincal-(?:tmp|old|journal)")
        try:
            names = os.listdir(self.folder)
        except OSError:
            return []
        return sorted(self.folder / n for n in names if pattern.fullmatch(n))


#: The stem of the scratch files kept inside an existing output folder.
_FOLDER_STEM = "pincal-folder"


def _probe(area: _Area) -> str | None:
    """None if a file can be created in ``area.folder``, else why not (created and removed at once)."""
    path = area.scratch(_new_id(), "tmp")  # a leftover name: cleaned by the next run if killed here
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError as exc:
        return exc.strerror or str(exc)
    os.close(fd)
    with contextlib.suppress(FileNotFoundError):
        os.unlink(path)
    return None


def _ident(path: str | Path) -> list[int] | None:
    """``[device, inode]`` of ``path`` itself (not of a link's target), None if it does not exist."""
    try:
        st = os.lstat(path)
    except (FileNotFoundError, NotADirectoryError):
        return None
    return [st.st_dev, st.st_ino]


def _remove(path: str | Path) -> None:
    """Remove a scratch file or folder if it is there."""
    path = Path(path)
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
        return
    with contextlib.suppress(FileNotFoundError, NotADirectoryError):
        os.unlink(path)


def _fsync_folder(folder: Path) -> None:
    """Make the renames and creations in ``folder`` durable (best effort: not every file system can)."""
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _fsync_file(path: Path) -> None:
    """Make the content of the file ``path`` durable (a link is left alone)."""
    if path.is_symlink():
        return
    fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _descriptor(path: Path) -> int | None:
    """The descriptor of this process that ``path`` names (``/dev/stdout``, ``/dev/fd/3``...), or None.

    Such a path is a link into ``/proc/self/fd``: opening it would reopen the file behind the
    descriptor (and truncate it), renaming over it would replace ``/dev/stdout`` itself.
    """
    fd_folder = re.compile(rf"/proc/{os.getpid()}(?:/task/\d+)?/fd")
    p = os.path.abspath(path)
    for _ in range(40):  # the kernel's own limit on nested links
        head, name = os.path.split(p)
        head = os.path.realpath(head)
        if name.isdigit() and fd_folder.fullmatch(head):
            return int(name)
        p = os.path.join(head, name)
        if not os.path.islink(p):
            return None
        p = os.path.normpath(os.path.join(head, os.readlink(p)))
    return None


def regular_output(path: str | Path) -> bool:
    """Whether an output path names a regular file, existing or not (not ``-``, a descriptor, a device or FIFO).

    Only such an output can have files written beside it (the residuals side file of a result JSON).
    """
    if str(path) == STDOUT or _descriptor(Path(path)) is not None:
        return False
    try:
        return stat.S_ISREG(os.stat(path).st_mode)
    except (FileNotFoundError, NotADirectoryError):
        return True
    except OSError:
        return False


# -- locks -----------------------------------------------------------------------------------


class _Busy(Exception):
    """The lock is held by another live process."""

    def __init__(self, pid: int | None):
        self.pid = pid


def _read_lock(fd: int) -> dict:
    try:
        data = json.loads(os.pread(fd, 65536, 0).decode("utf-8") or "{}")
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


@dataclass
class _Lock:
    """A lock file beside an output: ``flock`` held while a run writes it, content naming its journal."""

    path: Path
    fd: int | None = None

    def acquire(self) -> Path | None:
        """Take the lock (without waiting); the journal it names stays until :meth:`mark`.

        Until this run has finished that journal (if any), the file must keep naming it: if this
        run is killed too, the next one must still find it.

        Returns:
            The journal named by the previous holder (a run that died), or None.

        Raises:
            _Busy: Another live process holds it.
            OSError: The lock file cannot be created (folder removed, not writable).
        """
        for _ in range(100):
            fd: int | None = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
            assert fd is not None
            try:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    pid = _read_lock(fd).get("pid")
                    raise _Busy(pid if isinstance(pid, int) else None) from None
                except OSError as exc:
                    if exc.errno not in _NO_LOCKS:
                        raise
                # The previous holder removes the file before it lets go: if it did so between
                # our open and our flock, we hold a lock on a name that no longer exists.
                try:
                    same = os.path.samestat(os.fstat(fd), os.stat(self.path))
                except FileNotFoundError:
                    same = False
                if not same:
                    continue
                previous = _read_lock(fd).get("journal")
                previous = previous if isinstance(previous, str) and previous else None
                self.fd, fd = fd, None
                self._write(previous, durable=False)  # this run's pid, for a second run's message
                _step(f"locked {self.path}")
                return Path(previous) if previous else None
            finally:
                if fd is not None:
                    os.close(fd)
        raise OSError(errno.EAGAIN, f"the lock file {self.path} keeps being replaced")

    def mark(self, journal: Path) -> None:
        """Name this run's journal in the lock file, durably (before that journal is written)."""
        self._write(str(journal), durable=True)

    def _write(self, journal: str | None, durable: bool) -> None:
        assert self.fd is not None
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, json.dumps({"pid": os.getpid(), "journal": journal}).encode(), 0)
        if durable:
            os.fsync(self.fd)

    def release(self, keep: bool = False) -> None:
        """Let go; the file is removed first (unless ``keep``: it then still names the journal)."""
        if self.fd is None:
            return
        if not keep:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)
        os.close(self.fd)
        self.fd = None
        _step(f"unlocked {self.path}")


# -- signals ---------------------------------------------------------------------------------


@contextlib.contextmanager
def _held() -> Iterator[None]:
    """Hold Ctrl-C and SIGTERM inside the block; deliver the first one after it, if it ends normally.

    If the block raises, its error is what the user sees (the held signal is dropped: the
    command is ending anyway). Off the main thread no handler can be installed: nothing is held.
    """
    global _holding
    if _holding or threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[int] = []
    previous: dict[signal.Signals, Any] = {}
    _holding = True
    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            if signal.getsignal(sig) in (signal.SIG_IGN, None):
                continue  # ignored (or not set from Python): leave it so
            previous[sig] = signal.signal(sig, lambda signum, _frame: held.append(signum))
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        _holding = False
    if held:
        signal.raise_signal(held[0])


# -- journal ---------------------------------------------------------------------------------


class _Unrecovered(OutputError):
    """The journal of a dead run cannot be finished now (damaged, busy, a target not restorable)."""


class _StepFailed(Exception):
    def __init__(self, entry: dict, exc: OSError):
        self.entry = entry
        self.exc = exc


def _forward(entries: list[dict], mkdirs: list[str]) -> None:
    """Rename every staged file onto its target (those already renamed are skipped).

    Raises:
        _StepFailed: A step failed (its folder was removed, its staged file is gone...).
    """
    for d in mkdirs:
        if not os.path.isdir(d):
            try:
                os.mkdir(d)  # not parents=True: a parent that vanished is an error
            except OSError as exc:
                raise _StepFailed({"shown": d, "target": d}, exc) from exc
            _step(f"mkdir {d}")
    for e in entries:
        target, staged, backup = e["target"], e["staged"], e["backup"]
        if _ident(target) == e["new"]:
            continue
        try:
            if not os.path.lexists(staged):
                raise FileNotFoundError(errno.ENOENT, "its staged file is gone", staged)
            if backup and e["mode"] == "rename" and not os.path.lexists(backup) and _ident(target) == e["old"]:
                os.rename(target, backup)
                _step(f"moved aside {target}")
            os.rename(staged, target)
        except OSError as exc:
            raise _StepFailed(e, exc) from exc
        _step(f"renamed {target}")


def _backward(entries: list[dict], mkdirs: list[str]) -> list[str]:
    """Put every target back as it was (from its backup); returns the targets that could not be."""
    problems = []
    for e in reversed(entries):
        target, staged, backup = e["target"], e["staged"], e["backup"]
        try:
            if e["old"] is not None:
                if _ident(target) != e["old"]:
                    if backup and os.path.lexists(backup):
                        os.rename(backup, target)
                    elif os.path.isdir(os.path.dirname(target)):  # a removed folder has nothing to restore
                        problems.append(e["shown"])
                if backup and os.path.lexists(backup) and _ident(target) == e["old"]:
                    os.unlink(backup)  # the hard link of a target that is (again) the old file
            elif _ident(target) == e["new"]:
                os.unlink(target)
        except OSError:
            if os.path.isdir(os.path.dirname(target)):
                problems.append(e["shown"])
        with contextlib.suppress(OSError):
            if os.path.lexists(staged):
                os.unlink(staged)
    for d in reversed(mkdirs):
        with contextlib.suppress(OSError):
            os.rmdir(d)  # only if empty: a folder of ours that holds nothing
    return problems


def _clean(journal: dict) -> None:
    """Remove what a finished (forward or back) transaction no longer needs: backups, scratch folders."""
    for e in journal["entries"]:
        for path in (e["staged"], e["backup"]):
            if path:
                with contextlib.suppress(FileNotFoundError, NotADirectoryError):
                    os.unlink(path)
    for path in journal["scratch"]:
        _remove(path)


def _recover(path: Path, held: set[Path]) -> set[str]:
    """Finish the transaction of a run that died in its commit: forward if possible, else back.

    Returns:
        The folders that transaction makes (made now, or removed again by the roll back).

    Raises:
        OutputError: The journal is damaged, another live run holds one of its outputs, or a
            target could not be restored.
    """
    try:
        journal = json.loads(path.read_text(encoding="utf-8"))
        entries = journal["entries"]
    except FileNotFoundError:
        return set()  # finished by someone else meanwhile
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise _Unrecovered(
            f"cannot recover the outputs of an interrupted run: its journal {path} is damaged ({exc}); "
            "check the files it names, then remove it"
        ) from None
    extra = []
    try:
        for lock_path in map(Path, journal.get("locks", [])):
            if lock_path in held:
                continue
            lock = _Lock(lock_path)
            try:
                lock.acquire()
            except _Busy as busy:
                pid = f" (pid {busy.pid})" if busy.pid else ""
                raise _Unrecovered(
                    f"cannot recover the outputs of an interrupted run ({path}): another pincal run{pid} is "
                    "writing one of them; run again when it has finished"
                ) from None
            except OSError:
                continue  # its folder is gone: nothing to protect there
            extra.append(lock)
        try:
            _forward(entries, journal.get("mkdirs", []))
            problems = []
        except _StepFailed:
            problems = _backward(entries, journal.get("mkdirs", []))
        if problems:
            raise _Unrecovered(f"cannot restore {', '.join(problems)} after an interrupted run: see its journal {path}")
        _clean(journal)
        os.unlink(path)
        _fsync_folder(path.parent)
        _step(f"recovered {path}")
        return set(journal.get("mkdirs", []))
    finally:
        for lock in extra:
            lock.release()


def _write_journal(path: Path, tmp: Path, journal: dict) -> None:
    """Write ``journal`` durably and atomically at ``path`` (through the scratch file ``tmp``)."""
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o600)
    try:
        _write_all(fd, json.dumps(journal, indent=1).encode("utf-8"))
        os.fsync(fd)
    finally:
        os.close(fd)
    os.rename(tmp, path)
    _fsync_folder(path.parent)


# -- planned outputs -------------------------------------------------------------------------


@dataclass(eq=False)
class _Slot:
    """One planned output and what the current transaction staged for it."""

    given: Path  # as the caller named it: messages, and the key callers write to
    kind: str  # "file", "folder" or "direct" (standard output, a device, a FIFO)
    real: Path = Path()  # file, folder: the target with every link resolved
    fd: int | None = None  # direct: a descriptor of this process (None: open ``given``)
    existed: bool = False  # folder: it existed when planned
    # the current transaction's
    staged: Path | None = None
    work: Path | None = None
    data: bytes | None = None

    def areas(self) -> list[_Area]:
        """Where its lock and scratch files go (a folder that exists: beside it and inside it)."""
        if self.kind == "file":
            return [_Area(self.real.parent, self.real.name)]
        if self.kind == "folder":
            areas = [_Area(self.real.parent, self.real.name)] if self.real.name else []
            return areas + ([_Area(self.real, _FOLDER_STEM)] if self.existed else [])
        return []

    def work_area(self) -> _Area:
        """Where a folder's scratch folder goes: inside it if it exists (same file system), else beside."""
        return _Area(self.real, _FOLDER_STEM) if self.existed else _Area(self.real.parent, self.real.name)


@dataclass
class _Txn:
    tid: str
    journal: Path | None = None
    journal_stem: str = ""
    locks: list[_Lock] = field(default_factory=list)
    scratch: list[Path] = field(default_factory=list)  # registered before they exist
    keep: bool = False  # a rollback failed: its journal, scratch and lock files stay for the next run
    keep_locks: bool = False  # a dead run's journal could not be finished: the lock files still name it


@dataclass
class _Direct:
    shown: str
    data: bytes
    fd: int | None = None
    path: Path | None = None


@dataclass
class Outputs:
    """The inputs and planned outputs of one command, and the transaction that writes them.

    Args:
        inputs: Every file the command reads (None entries are ignored).

    Raises:
        UsageError: From :meth:`file`, :meth:`folder`: an output that would overwrite an input
            (``refusing to overwrite input FILE``) or that cannot be written (``cannot write
            PATH: reason``).
    """

    inputs: Iterable[str | Path | None] = ()
    _inputs: list[Path] = field(init=False, default_factory=list)
    _slots: list[_Slot] = field(init=False, default_factory=list)
    _txn: _Txn | None = field(init=False, default=None)
    stdout_taken: bool = field(init=False, default=False)

    def __post_init__(self) -> None:
        self._inputs = [Path(p) for p in self.inputs if p is not None and str(p) != STDOUT]

    # -- planning (before any work) -----------------------------------------------------------

    def _not_an_input(self, path: Path) -> None:
        for src in self._inputs:
            if src.exists() and path.exists() and _same(src, path):
                raise UsageError(f"refusing to overwrite input {src}")
            if src.resolve() == path.resolve():
                raise UsageError(f"refusing to overwrite input {src}")

    def _take_stdout(self) -> None:
        if self.stdout_taken:
            raise UsageError("only one output can go to standard output ('-')")
        self.stdout_taken = True

    def _descriptor_file(self, path: Path, fd: int) -> Path:
        """Plan ``-`` or a path such as ``/dev/stdout``: written onto this process's descriptor ``fd``."""
        if str(path) != STDOUT:
            try:
                os.fstat(fd)
            except OSError:
                raise cannot(path, f"it names descriptor {fd}, which is not open") from None
        if fd == 1:
            self._take_stdout()
        self._slots.append(_Slot(path, "direct", fd=fd))
        return path

    def file(self, path: str | Path | None) -> Path | None:
        """Plan an output file; ``-`` is standard output. Returns the path (None passes through).

        A link is written through to its target; a device or FIFO is written into.
        """
        if path is None:
            return None
        fd = 1 if str(path) == STDOUT else _descriptor(Path(path))
        if fd is not None:
            return self._descriptor_file(Path(path), fd)
        path = Path(path)
        self._not_an_input(path)
        real = Path(os.path.realpath(path))
        for other in self._slots:
            if (other.kind == "file" and other.real == real) or other.given == path:
                raise UsageError(f"{path} is given for two outputs")
        try:
            st: os.stat_result | None = os.stat(path)
        except (FileNotFoundError, NotADirectoryError):
            st = None
        except OSError as exc:
            raise cannot(path, exc.strerror or str(exc)) from None
        if st is not None and stat.S_ISDIR(st.st_mode):
            raise cannot(path, "it is a folder; give a file name")
        if st is not None and not stat.S_ISREG(st.st_mode):  # a device, FIFO or socket: written into
            self._slots.append(_Slot(path, "direct"))
            return path
        # messages name the folder as the user wrote it, or the link's target when it is a link
        link = f"it is a link to {real}, and " if os.path.islink(path) else ""
        shown = real.parent if link else path.parent
        if not real.parent.is_dir():
            raise cannot(path, f"{link}the folder {shown} does not exist")
        if not os.access(real.parent, os.W_OK | os.X_OK):
            raise cannot(path, f"{link}the folder {shown} is not writable")
        slot = _Slot(path, "file", real=real)
        why = _probe(slot.areas()[0])
        if why is not None:
            raise cannot(path, f"{link}the folder {shown} is not writable ({why})")
        if st is not None and not os.access(real, os.W_OK):
            raise cannot(path, "the file is read-only")
        self._slots.append(slot)
        return path

    def folder(self, path: str | Path, files: Iterable[str] = ()) -> Path:
        """Plan an output folder (created if its parent exists) and the files it will hold.

        Args:
            path: The folder.
            files: Relative paths of the files the command writes into it (checked like
                :meth:`file`, so that e.g. ``--report DIR`` never replaces an input in DIR).
        """
        path = Path(path)
        check_writable_folder(path, create=True)
        real = Path(os.path.realpath(path))
        slot = _Slot(path, "folder", real=real, existed=real.is_dir())
        why = _probe(slot.work_area())
        if why is not None:
            raise cannot(path, f"the folder {path if slot.existed else path.parent} is not writable ({why})")
        for src in self._inputs:
            if src.exists() and path.exists() and _same(src, path):
                raise UsageError(f"refusing to overwrite input {src}")
        for rel in files:
            target = path / rel
            self._not_an_input(target)
            if target.is_dir():
                raise cannot(target, "it is a folder; pincal writes a file there")
        for other in self._slots:
            if other.kind == "folder" and other.real == real:
                raise UsageError(f"{path} is given for two outputs")
        self._slots.append(slot)
        return path

    # -- writing (the work, then the commit) ---------------------------------------------------

    def _slot_for(self, path: str | Path) -> tuple[_Slot, Path]:
        """The planned output that ``path`` belongs to, and its path inside it (planned now if none)."""
        if str(path) == STDOUT:
            for slot in self._slots:
                if str(slot.given) == STDOUT:
                    return slot, Path()
        else:
            a = Path(os.path.abspath(path))
            inside: tuple[_Slot, Path] | None = None
            for slot in self._slots:
                given = Path(os.path.abspath(slot.given))
                if slot.kind != "folder" and given == a:
                    return slot, Path()
                if slot.kind == "folder" and (given == a or given in a.parents):
                    if inside is None or len(given.parts) > len(Path(os.path.abspath(inside[0].given)).parts):
                        inside = (slot, a.relative_to(given))
            if inside is not None:
                return inside
            real = Path(os.path.realpath(path))
            for slot in self._slots:
                if slot.kind == "file" and slot.real == real:
                    return slot, Path()
        # written without being planned (a library call): planned and locked now
        self.file(path)
        slot = self._slots[-1]
        if self._txn is not None and slot.kind != "direct":
            self._begin(self._txn, [slot])
        return slot, Path()

    def _transaction(self) -> _Txn:
        if self._txn is None:
            raise RuntimeError("pincal.outputs: write inside `with outputs.transaction():`")
        return self._txn

    def write_text(self, path: Path, text: str) -> None:
        """Stage ``text`` for ``path`` (a planned file, or one inside a planned folder)."""
        self.write_bytes(path, text.encode("utf-8"))

    def write_bytes(self, path: Path, data: bytes) -> None:
        """Stage ``data`` for ``path`` (inside :meth:`transaction`).

        Raises:
            WriteError: The staged file cannot be written (full disk, folder removed...), naming
                ``path``.
        """
        txn = self._transaction()
        slot, rel = self._slot_for(path)
        if slot.kind == "direct":
            slot.data = bytes(data)
            return
        if slot.kind == "file":
            previous = slot.staged
            staged = slot.areas()[0].scratch(_new_id(), "tmp")
            self._create(txn, staged, data, slot.given, slot.real.parent)
            slot.staged = staged
            if previous is not None:
                _remove(previous)
            return
        if rel == Path():
            raise cannot(path, "it is an output folder; give a file inside it")
        staged = self._work(txn, slot) / "new" / rel
        try:
            staged.parent.mkdir(parents=True, exist_ok=True)  # inside the scratch folder
        except OSError as exc:
            raise WriteError(path, _reason(exc, slot.real if slot.existed else slot.real.parent)) from exc
        _remove(staged)
        self._create(txn, staged, data, Path(path), slot.real if slot.existed else slot.real.parent)

    @staticmethod
    def _create(txn: _Txn, staged: Path, data: bytes, shown: Path, folder: Path) -> None:
        """Write ``data`` into the new scratch file ``staged`` and fsync it."""
        txn.scratch.append(staged)  # registered before it exists: an interrupt at any instant leaves nothing
        try:
            fd = os.open(staged, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666)
            try:
                _step(f"created {shown}")
                _write_all(fd, data)
                os.fsync(fd)
            finally:
                os.close(fd)
        except OSError as exc:
            _remove(staged)
            raise WriteError(shown, _reason(exc, folder)) from exc
        _step(f"staged {shown}")

    def _work(self, txn: _Txn, slot: _Slot) -> Path:
        """The scratch folder of an output folder (``new/``: its files; ``old/``: backups)."""
        if slot.work is None:
            work = slot.work_area().scratch(txn.tid, "tmp")
            txn.scratch.append(work)
            try:
                os.mkdir(work)
                os.mkdir(work / "new")
            except OSError as exc:
                raise WriteError(slot.given, _reason(exc, slot.work_area().folder)) from exc
            slot.work = work
        return slot.work

    def staging_folder(self, folder: Path) -> Path:
        """A scratch folder whose files move into ``folder`` at the commit (inside :meth:`transaction`).

        For commands that write many files and read some of them back (``demo``, ``simulate``).
        """
        txn = self._transaction()
        wanted = Path(os.path.abspath(folder))
        for slot in self._slots:
            if slot.kind == "folder" and Path(os.path.abspath(slot.given)) == wanted:
                return self._work(txn, slot) / "new"
        self.folder(folder)  # not planned: planned and locked now
        slot = self._slots[-1]
        self._begin(txn, [slot])
        return self._work(txn, slot) / "new"

    # -- the transaction -----------------------------------------------------------------------

    def _begin(self, txn: _Txn, slots: list[_Slot]) -> None:
        """Lock ``slots``, finish any transaction a dead run left on them, remove its scratch files.

        An output folder's lock beside it comes first; the one inside it (kept for a parent that
        is not writable, and against a run that planned the folder before it existed) only after
        the recovery, which may have to remove a folder that a rolled-back commit had made.
        """
        with _held():  # a lock file half made by an interrupted run would be a leftover
            journals: set[Path] = set()
            inside = []
            for slot in sorted(slots, key=lambda s: str(s.real)):
                areas = slot.areas()
                if len(areas) > 1 and self._lock(txn, slot, areas[0], optional=True, found=journals):
                    inside.append(slot)
                else:
                    self._lock(txn, slot, areas[-1], found=journals)
            try:
                touched = self._recover(txn, journals)
                for slot in inside:
                    if not slot.real.is_dir() and str(slot.real) in touched:
                        slot.existed = False  # made by the rolled-back commit, and removed with it
                    if slot.existed:
                        more: set[Path] = set()
                        self._lock(txn, slot, _Area(slot.real, _FOLDER_STEM), found=more)
                        touched |= self._recover(txn, more - journals)
            except _Unrecovered:
                txn.keep_locks = True  # the lock files keep naming the journal that could not be finished
                raise
            for lock in txn.locks:
                assert txn.journal is not None  # named when the first lock was taken
                lock.mark(txn.journal)
            _step("locked")
            for slot in slots:
                for area in slot.areas():
                    for path in area.leftovers():
                        if path != txn.journal:
                            _remove(path)

    @staticmethod
    def _recover(txn: _Txn, journals: set[Path]) -> set[str]:
        """Finish the ``journals`` of dead runs; returns the folders their commits make."""
        touched: set[str] = set()
        held = {lock.path for lock in txn.locks}
        for journal in sorted(journals):
            if journal != txn.journal:
                touched |= _recover(journal, held)
        return touched

    def _lock(self, txn: _Txn, slot: _Slot, area: _Area, found: set[Path], optional: bool = False) -> bool:
        """Take the lock of ``slot`` in ``area``; add to ``found`` the journals runs that died on it left.

        Returns:
            Whether it is taken (False only with ``optional``, for a folder that is not writable).
        """
        lock = _Lock(area.lock)
        txn.locks.append(lock)  # registered before the file exists
        journal = txn.journal or area.scratch(txn.tid, "journal")
        try:
            previous = lock.acquire()
        except _Busy as busy:
            pid = f" (pid {busy.pid})" if busy.pid else ""
            raise WriteError(
                slot.given, f"another pincal run{pid} is writing it; run again when it has finished"
            ) from None
        except OSError as exc:
            txn.locks.pop()
            if optional and exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
                return False  # the folder's parent is not ours to write: its lock inside it will do
            raise WriteError(slot.given, _reason(exc, area.folder)) from exc
        if txn.journal is None:
            txn.journal, txn.journal_stem = journal, area.stem
        if previous is not None:
            found.add(previous)
        found.update(p for p in area.leftovers() if p.suffix == ".pincal-journal")
        return True

    def _discard(self, txn: _Txn) -> None:
        """Remove every scratch file of ``txn`` (idempotent; none of them is a target)."""
        for slot in self._slots:
            slot.staged = slot.work = slot.data = None
        if not txn.keep:
            for path in reversed(txn.scratch):
                _remove(path)
        txn.scratch.clear()

    def _release(self, txn: _Txn) -> None:
        for lock in reversed(txn.locks):
            lock.release(keep=txn.keep or txn.keep_locks)
        txn.locks.clear()

    def _folder_entries(self, slot: _Slot, mkdirs: list[Path], direct: list[_Direct]) -> list[dict]:
        """The journal entries of an output folder's staged files (checked, nothing changed)."""
        assert slot.work is not None
        new, root = slot.work / "new", slot.real
        if (slot.existed and not root.is_dir()) or not new.is_dir():
            raise WriteError(
                slot.given, f"the folder {slot.given} was removed during the run (pincal does not create it again)"
            )
        if not root.is_dir():
            if not root.parent.is_dir():
                raise WriteError(slot.given, _reason(FileNotFoundError(errno.ENOENT, ""), root.parent))
            mkdirs.append(root)
        entries = []
        for src in sorted(new.rglob("*")):
            if src.is_dir() and not src.is_symlink():
                continue
            rel = src.relative_to(new)
            shown = slot.given / rel
            for sub in reversed(rel.parents[:-1]):  # its folders inside the output are part of it
                folder = root / sub
                if folder not in mkdirs and not folder.is_dir():
                    if os.path.lexists(folder):
                        raise WriteError(shown, f"{slot.given / sub} is a file, not a folder")
                    mkdirs.append(folder)
            target = Path(os.path.realpath(root / rel))  # a link inside the folder is written through
            self._not_an_input(target)
            try:
                st: os.stat_result | None = os.stat(target)
            except (FileNotFoundError, NotADirectoryError):
                st = None
            if st is not None and stat.S_ISDIR(st.st_mode):
                raise WriteError(shown, "it is a folder; pincal writes a file there")
            if st is not None and not stat.S_ISREG(st.st_mode):
                direct.append(_Direct(str(shown), src.read_bytes(), path=target))
                continue
            if target.parent != root / rel.parent:  # a link on the way: renames need one file system
                try:
                    other = os.stat(target.parent).st_dev != os.stat(src).st_dev
                except OSError:
                    raise WriteError(shown, f"it is a link to {target}, whose folder does not exist") from None
                if other:
                    raise WriteError(shown, f"it is a link to {target}, on another file system than {slot.given}")
            _fsync_file(src)  # the work may have written it without fsync (a power cut would empty it)
            entries.append(_entry(shown, target, src, slot.work / "old" / rel))
        return entries

    def _plan_commit(self, txn: _Txn) -> tuple[list[dict], list[Path], list[_Direct]]:
        """Every rename of the commit, checked against the file system as it is now; nothing changes."""
        entries: list[dict] = []
        mkdirs: list[Path] = []
        direct: list[_Direct] = []
        for slot in self._slots:
            if slot.kind == "direct":
                if slot.data is not None:
                    direct.append(_Direct(str(slot.given), slot.data, fd=slot.fd, path=slot.given))
            elif slot.kind == "file" and slot.staged is not None:
                if not slot.real.parent.is_dir():
                    raise WriteError(slot.given, _reason(FileNotFoundError(errno.ENOENT, ""), slot.real.parent))
                if slot.real.is_dir():
                    raise WriteError(slot.given, "it is a folder now; pincal writes a file there")
                entries.append(_entry(slot.given, slot.real, slot.staged, slot.areas()[0].scratch(txn.tid, "old")))
            elif slot.kind == "folder" and slot.work is not None:
                entries += self._folder_entries(slot, mkdirs, direct)
        return entries, mkdirs, direct

    def _backups(self, txn: _Txn, entries: list[dict]) -> None:
        """A backup of every target that exists: a hard link (nothing moves), else renamed aside later."""
        works = [s.work for s in self._slots if s.work is not None]
        for e in entries:
            if e["old"] is None:
                e["backup"] = None
                continue
            backup = Path(e["backup"])
            txn.scratch.append(backup)
            if any(work in backup.parents for work in works):  # never a folder of the user's
                backup.parent.mkdir(parents=True, exist_ok=True)
            try:
                os.link(e["target"], backup)
            except OSError as exc:
                if exc.errno not in _NO_LINKS:
                    raise WriteError(e["shown"], _reason(exc)) from exc
                e["mode"] = "rename"
            _step(f"backup {e['target']}")

    def _commit(self, txn: _Txn) -> None:
        entries, mkdirs, direct = self._plan_commit(txn)
        # Direct writes (standard output, devices, FIFOs) cannot be undone: they go first, so
        # that if one fails every staged file is still discarded and no target has changed. A
        # FIFO may block until its reader comes: Ctrl-C is not held here.
        for d in direct:
            _write_direct(d)
        if not entries:
            self._count(bool(direct))
            return
        with _held():
            self._backups(txn, entries)
            for folder in {Path(e["staged"]).parent for e in entries} | {
                Path(e["backup"]).parent for e in entries if e["backup"]
            }:
                _fsync_folder(folder)
            assert txn.journal is not None
            journal: dict[str, Any] = {
                "pincal_journal": 1,
                "pid": os.getpid(),
                "entries": entries,
                "mkdirs": [str(d) for d in mkdirs],
                "scratch": [str(s.work) for s in self._slots if s.work is not None],
                "locks": [str(lock.path) for lock in txn.locks],
            }
            tmp = _Area(txn.journal.parent, txn.journal_stem).scratch(_new_id(), "tmp")
            txn.scratch += [txn.journal, tmp]  # registered before they exist
            try:
                _write_journal(txn.journal, tmp, journal)
            except OSError as exc:
                raise WriteError(entries[0]["shown"], _reason(exc, txn.journal.parent)) from exc
            _step("journal")  # the commit point: from here on the outputs land, or all go back
            try:
                _forward(entries, journal["mkdirs"])
            except _StepFailed as failed:
                problems = _backward(entries, journal["mkdirs"])
                shown, target = failed.entry["shown"], Path(failed.entry["target"])
                reason = _reason(failed.exc, target.parent)
                if problems:
                    txn.keep = True  # the journal and backups stay: the next run restores them
                    raise WriteError(
                        shown,
                        f"{reason}; {', '.join(problems)} could not be restored yet: the next pincal "
                        f"run on these outputs restores them (journal {txn.journal})",
                    ) from failed.exc
                raise WriteError(shown, f"{reason} (every output was left as it was)") from failed.exc
            for folder in {Path(e["target"]).parent for e in entries}:
                _fsync_folder(folder)
            _clean(journal)
            _step("cleaned")
            os.unlink(txn.journal)
            _fsync_folder(txn.journal.parent)
            _step("journal removed")
            self._count(True)

    @staticmethod
    def _count(wrote: bool) -> None:
        global _landed
        if wrote and _depth == 1:
            _landed += 1

    def _explain(self, exc: BaseException) -> BaseException:
        """The error of the work, with a scratch path replaced by the output it stands for."""
        if not isinstance(exc, (OSError, PincalError)):
            return exc
        for slot in self._slots:
            if slot.kind == "folder" and slot.work is not None:
                if (slot.existed and not slot.real.is_dir()) or not slot.work.is_dir():
                    gone = slot.given if slot.existed or not slot.real.parent.is_dir() else slot.given.parent
                    return WriteError(
                        slot.given, f"the folder {gone} was removed during the run (pincal does not create it again)"
                    )
        name = exc.path if isinstance(exc, (WriteError, CannotWrite)) else getattr(exc, "filename", None)
        if name:
            for slot in self._slots:
                if slot.kind == "folder" and slot.work is not None:
                    new = slot.work / "new"
                    if new == Path(name) or new in Path(name).parents:
                        shown = slot.given / Path(name).relative_to(new)
                        if isinstance(exc, (WriteError, CannotWrite)):  # its reason may name the scratch too
                            return type(exc)(shown, exc.reason.replace(str(new), str(slot.given)))
                        return WriteError(shown, getattr(exc, "strerror", None) or str(exc))
        elif isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EFBIG):
            folders = [s for s in self._slots if s.kind == "folder" and s.work is not None]
            if folders:
                return WriteError(folders[0].given, exc.strerror or str(exc))
        return exc

    @contextlib.contextmanager
    def transaction(self) -> Iterator[Outputs]:
        """Write inside this block; everything lands at its end, or nothing does.

        Entering it locks every planned output (another run writing one of them: one line,
        nothing written) and finishes what a run killed on them left. An error or a signal in
        the block discards every staged file. Ctrl-C (SIGINT) and SIGTERM during the commit
        itself are held until it is done, then delivered to the handlers that were in place.

        Raises:
            WriteError: An output could not be written (another run holds it, full disk, folder
                removed...); none has changed.
        """
        global _depth
        if self._txn is not None:
            raise RuntimeError("pincal.outputs: the transactions of one Outputs do not nest")
        txn = self._txn = _Txn(_new_id())
        _depth += 1
        try:
            try:
                self._begin(txn, [s for s in self._slots if s.kind != "direct"])
                yield self
            except BaseException as exc:
                explained = self._explain(exc)
                self._discard(txn)
                if explained is exc:
                    raise
                raise explained from exc
            try:
                self._commit(txn)
            except BaseException:
                self._discard(txn)
                raise
        finally:
            self._release(txn)
            self._discard(txn)
            self._txn = None
            _depth -= 1


def _entry(shown: Path, target: Path, staged: Path, backup: Path) -> dict:
    """One line of the journal: the target, its staged file and backup, and the inodes that tell them apart."""
    return {
        "shown": str(shown),
        "target": str(target),
        "staged": str(staged),
        "backup": str(backup),
        "old": _ident(target),
        "new": _ident(staged),
        "mode": "link",
    }


def _same(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return a.resolve() == b.resolve()


def write_file(path: str | Path, data: str | bytes, inputs: Iterable[str | Path | None] = ()) -> Path:
    """Write one file as a one-file transaction (pincal's library writers all come here).

    Args:
        path: The file (``-``: standard output). Its folder must exist.
        data: Text (written as UTF-8) or bytes.
        inputs: Files it must not replace.

    Returns:
        ``path``.

    Raises:
        UsageError: ``path`` is one of ``inputs``, its folder does not exist or is not writable.
        WriteError: It could not be written (the old file, if any, is left as it was).
    """
    outputs = Outputs(inputs)
    planned = outputs.file(path)
    assert planned is not None
    with outputs.transaction():
        outputs.write_bytes(planned, data.encode("utf-8") if isinstance(data, str) else data)
    return planned


def _write_direct(d: _Direct) -> None:
    """``d.data`` onto a descriptor of this process, or into the device or FIFO at ``d.path``."""
    try:
        if d.fd == 1:
            _write_stdout(d.data)
        elif d.fd is not None:
            _write_all(d.fd, d.data)
        else:
            assert d.path is not None
            with open(d.path, "wb", buffering=0) as fh:
                _write_all(fh.fileno(), d.data)
    except OSError as exc:
        raise WriteError("standard output" if d.shown == STDOUT else d.shown, exc.strerror or str(exc)) from exc


def _write_all(fd: int, data: bytes) -> None:
    """All of ``data`` onto ``fd``: a short write (a pipe, a device) is continued, never dropped."""
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]


def _write_stdout(data: bytes) -> None:
    """``data`` on standard output: through its descriptor when it has one, all of it."""
    sys.stdout.flush()
    try:
        fd = sys.stdout.fileno()
    except (OSError, ValueError, AttributeError):  # a stream without a descriptor (captured)
        sys.stdout.buffer.write(data)
        sys.stdout.flush()
        return
    _write_all(fd, data)
