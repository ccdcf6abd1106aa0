"""The outputs of one command: checked before any work, never over an input, written all or none.

A command declares the files it reads and the outputs it will write before it computes
anything; :class:`Outputs` refuses, in one line, an output that is one of the inputs (same
resolved path or same inode, symbolic and hard links included), an existing folder where a
file is expected, a file where a folder is expected, and a folder that does not exist or is
not writable. The work then writes its outputs into a transaction: every file is staged in a
temporary file beside its target and only the commit moves them all into place, so an error
(or Ctrl-C) before the commit leaves every target as it was. Outputs that are not regular
files (``-`` for standard output, ``/dev/stdout``, a FIFO) are written directly at the commit,
never replaced by a rename.

Like ``rsync`` and ``git``, pincal never creates a missing parent folder of a named output
file: a typo in a path is an error, not a new folder. Output *folders* (``--out``,
``--report``) are created when their parent exists.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import stat
import sys
import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from pincal.exceptions import OutputError, UsageError

#: The path that means standard output.
STDOUT = "-"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _same(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return a.resolve() == b.resolve()


def _special(path: Path) -> bool:
    """True for an existing target that is not a regular file or folder (device, FIFO, socket)."""
    try:
        mode = path.stat().st_mode
    except OSError:
        return False
    return not (stat.S_ISREG(mode) or stat.S_ISDIR(mode))


def cannot(path: str | Path, reason: str) -> UsageError:
    """The one-line refusal ``cannot write PATH: reason``."""
    return UsageError(f"cannot write {path}: {reason}")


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


@dataclass
class _Staged:
    target: Path
    temp: Path | None  # None: written directly at the commit (stdout, devices, FIFOs)
    data: bytes | None = None


@dataclass
class Outputs:
    """The inputs and planned outputs of one command.

    Args:
        inputs: Every file the command reads (None entries are ignored).

    Raises:
        UsageError: From :meth:`file`, :meth:`folder`: an output that would overwrite an input
            (``refusing to overwrite input FILE``) or that cannot be written (``cannot write
            PATH: reason``).
    """

    inputs: Iterable[str | Path | None] = ()
    _inputs: list[Path] = field(init=False, default_factory=list)
    _planned: list[Path] = field(init=False, default_factory=list)
    _staged: list[_Staged] = field(init=False, default_factory=list)
    _folders: list[tuple[Path, Path]] = field(init=False, default_factory=list)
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

    def file(self, path: str | Path | None) -> Path | None:
        """Plan an output file; ``-`` is standard output. Returns the path (None passes through)."""
        if path is None:
            return None
        if str(path) == STDOUT:
            if self.stdout_taken:
                raise UsageError("only one output can go to standard output ('-')")
            self.stdout_taken = True
            return Path(STDOUT)
        path = Path(path)
        self._not_an_input(path)
        for other in self._planned:
            if other.resolve() == path.resolve():
                raise UsageError(f"{path} is given for two outputs")
        if path.is_dir():
            raise cannot(path, "it is a folder; give a file name")
        if not _special(path):
            parent = path.parent
            if not parent.is_dir():
                raise cannot(path, f"the folder {parent} does not exist")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise cannot(path, f"the folder {parent} is not writable")
            if path.exists() and not os.access(path, os.W_OK):
                raise cannot(path, "the file is read-only")
        self._planned.append(path)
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
        for src in self._inputs:
            if src.exists() and path.exists() and _same(src, path):
                raise UsageError(f"refusing to overwrite input {src}")
        for rel in files:
            target = path / rel
            self._not_an_input(target)
            if target.is_dir():
                raise cannot(target, "it is a folder; pincal writes a file there")
        return path

    # -- writing (the work, then the commit) ---------------------------------------------------

    def write_text(self, path: Path, text: str) -> None:
        """Stage ``text`` for ``path`` (a planned file, or one inside a planned folder)."""
        self.write_bytes(path, text.encode("utf-8"))

    def write_bytes(self, path: Path, data: bytes) -> None:
        """Stage ``data`` for ``path``."""
        path = Path(path)
        if str(path) == STDOUT or _special(path):
            self._staged.append(_Staged(path, None, data))
            return
        self._not_an_input(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".pincal-tmp", dir=path.parent)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp creates 0600; outputs get the usual permissions
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
        except BaseException:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            raise
        self._staged.append(_Staged(path, Path(tmp)))

    def staging_folder(self, folder: Path) -> Path:
        """A temporary folder beside ``folder`` whose files move into ``folder`` at the commit.

        For commands that write many files and read some of them back (``demo``, ``simulate``).
        """
        folder = Path(folder)
        tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".pincal-tmp", dir=folder.parent))
        self._folders.append((tmp, folder))
        return tmp

    def _discard(self) -> None:
        for s in self._staged:
            if s.temp is not None:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(s.temp)
        for tmp, _ in self._folders:
            shutil.rmtree(tmp, ignore_errors=True)
        self._staged.clear()
        self._folders.clear()

    def _commit(self) -> None:
        # Direct writes (standard output, devices, FIFOs) cannot be undone: they go first, so
        # that if one fails every staged file is still discarded and no target has changed.
        for s in self._staged:
            if s.temp is None and s.data is not None:
                try:
                    if str(s.target) == STDOUT:
                        _write_stdout(s.data)
                    else:
                        with open(s.target, "wb", buffering=0) as fh:
                            _write_all(fh.fileno(), s.data)
                except OSError as exc:
                    where = "standard output" if str(s.target) == STDOUT else str(s.target)
                    raise OutputError(f"cannot write {where}: {exc.strerror or exc}") from exc
        for tmp, folder in self._folders:
            folder.mkdir(exist_ok=True)
            for src in sorted(tmp.rglob("*")):
                if src.is_file():
                    target = folder / src.relative_to(tmp)
                    self._not_an_input(target)
                    target.parent.mkdir(parents=True, exist_ok=True)
                    os.replace(src, target)
            shutil.rmtree(tmp, ignore_errors=True)
        for s in self._staged:
            if s.temp is not None:
                os.replace(s.temp, s.target)
        self._staged.clear()
        self._folders.clear()

    @contextlib.contextmanager
    def transaction(self) -> Iterator[Outputs]:
        """Write inside this block; everything lands at its end, or nothing does.

        Ctrl-C (SIGINT) and SIGTERM during the commit itself are held until the commit is done,
        then delivered to the handlers that were in place.
        """
        try:
            yield self
        except BaseException:
            self._discard()
            raise
        held: list[int] = []
        previous = {}
        if _main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                previous[sig] = signal.signal(sig, lambda signum, _frame: held.append(signum))
        try:
            self._commit()
        except BaseException:
            self._discard()
            raise
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        if held:
            signal.raise_signal(held[0])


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


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()
