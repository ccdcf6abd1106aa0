"""Robot descriptions: the URDF text a robot is built from, xacro, and where its meshes may be read.

What pincal promises about robot descriptions (README, "Robot descriptions"):

* **xacro executes code.** A ``.xacro`` file is a program (``$(eval ...)`` runs Python with its
  builtins, ``<xacro:include>`` reads any file): :func:`expand_xacro` runs only on a file named by
  the caller (``--robot X.urdf.xacro``, :func:`pincal.load_robot`). A result JSON stores the
  expanded URDF and its sha256 (``robot_description``); opening a result never runs xacro.
* **No environment values.** ``$(env VAR)`` is refused (the error names the variable);
  ``$(optenv VAR default)`` expands to its default, never to the environment's value, with one
  warning line naming the variables. The expansion depends on the file alone, and nothing of the
  shell's environment lands in a result, a URDF or a viewer page.
* **Meshes from known folders only** (:class:`MeshSearch`): a mesh reference is read when the
  file, links resolved, lies inside the description's folder, the ROS package holding it (the
  nearest folder above with a ``package.xml``), a ``package://`` package found above it (a folder
  of that name with a ``package.xml``) or a folder the user names (``--package-path``). Anything
  else (``file:///etc/...``, ``../../..``, a link out of those folders) is not read, and not
  embedded in a viewer page.
"""

from __future__ import annotations

import hashlib
import logging
import os
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote

from pincal.exceptions import RobotFileError

log = logging.getLogger("pincal")

#: A folder holding this file is a ROS package (its meshes may be referenced from inside it).
PACKAGE_MANIFEST = "package.xml"

_XACRO_LOCK = threading.Lock()


def is_xacro(path: str | Path) -> bool:
    """Whether ``path`` names a xacro file (``.xacro``, e.g. ``robot.urdf.xacro``)."""
    return str(path).endswith(".xacro")


def text_sha256(text: str) -> str:
    """SHA-256 (hex) of a description's text, UTF-8 encoded: what a result JSON records."""
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


class _EnvironmentRefused(Exception):
    """``$(env VAR)`` met during an expansion (raised inside xacro, caught around it)."""

    def __init__(self, name: str):
        self.name = name
        super().__init__(name)


@contextmanager
def _no_environment(defaults: list[str]) -> Iterator[None]:
    """Xacro's ``$(env)`` and ``$(optenv)`` without the environment: refused, and the default.

    xacro looks both up through module-level functions of ``xacro.substitution_args`` (and, for
    ``$(eval ...)``, through its ``_eval_dict``): they are replaced for the expansion and restored.
    """
    from xacro import substitution_args as sa

    def env(name: str) -> str:
        raise _EnvironmentRefused(str(name))

    def optenv(name: str, default: str = "") -> str:
        defaults.append(str(name))
        return default

    saved = (sa._eval_env, sa._eval_optenv, dict(sa._eval_dict))
    sa._eval_env, sa._eval_optenv = env, optenv
    sa._eval_dict.update(env=env, optenv=optenv)
    try:
        yield
    finally:
        sa._eval_env, sa._eval_optenv = saved[0], saved[1]
        sa._eval_dict.clear()
        sa._eval_dict.update(saved[2])


def expand_xacro(path: str | Path) -> str:
    """The URDF of a xacro file, expanded without the environment (see the module docstring).

    This runs the file's code: call it only on a file the user named.

    Raises:
        RobotFileError: ``$(env VAR)`` in the file (the variable named), or a file that xacro
            cannot expand (e.g. a ``$(find pkg)`` outside a ROS workspace: expand it there,
            ``xacro FILE > robot.urdf``).
    """
    path = Path(path)
    try:
        import xacro
    except ImportError:  # pragma: no cover - a dependency of pincal
        raise RobotFileError(str(path), "reading .xacro files needs the 'xacro' package (pip install xacro)") from None
    defaults: list[str] = []
    refused: str | None = None
    try:
        with _XACRO_LOCK, _no_environment(defaults):
            text = str(xacro.process_file(str(path)).toxml())
    except Exception as exc:  # xacro raises assorted errors (XacroException, substitution errors, XML)
        cause: BaseException | None = exc
        for _ in range(16):  # xacro wraps the error it met (XacroException.exc) in its own
            if cause is None or isinstance(cause, _EnvironmentRefused):
                break
            cause = getattr(cause, "exc", None) or cause.__cause__ or cause.__context__
        if not isinstance(cause, _EnvironmentRefused):
            cause = None
        if cause is None:
            first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise RobotFileError(
                str(path), f"xacro could not expand it ({first}); expand it with ROS's xacro into a .urdf"
            ) from None
        refused = cause.name
    if refused is not None:
        raise RobotFileError(
            str(path),
            f"$(env {refused}) reads the environment variable {refused}: pincal does not put environment values "
            "into a robot description (they would land in its outputs); write the value into the file, or "
            "expand it yourself (xacro FILE > robot.urdf) and give the .urdf",
        )
    if defaults:
        names = sorted(set(defaults))
        shown = ", ".join(f"{n} (set here, ignored)" if n in os.environ else n for n in names)
        log.warning(
            "%s: $(optenv) expanded to its default for %s: pincal does not read environment variables into a "
            "robot description",
            path,
            shown,
        )
    return text


def description_text(path: str | Path) -> str:
    """The URDF XML of ``path``: the file as it is, or a ``.xacro`` file expanded (:func:`expand_xacro`).

    Raises:
        RobotFileError: Missing file, or a xacro file that cannot be expanded.
    """
    path = Path(path)
    if not path.exists():
        raise RobotFileError(str(path), "file not found")
    if not path.is_file():
        raise RobotFileError(str(path), "is not a file")
    if is_xacro(path):
        return expand_xacro(path)
    return path.read_bytes().decode("utf-8-sig", errors="replace")


def _real(path: Path) -> Path:
    return Path(os.path.realpath(path))


def _inside(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def package_root(folder: Path) -> Path | None:
    """The ROS package holding ``folder``: the nearest folder at or above it with a ``package.xml``."""
    for candidate in (folder, *folder.parents):
        if (candidate / PACKAGE_MANIFEST).is_file():
            return candidate
    return None


@dataclass(frozen=True)
class MeshSearch:
    """Where the meshes of a robot description may be read from (see the module docstring).

    Attributes:
        base: The description's folder (relative references start there), or ``None`` when no
            folder of the description is known (a result JSON opened far from its robot).
        folders: Folders the user names: relative references and ``package://PKG`` (as
            ``DIR/PKG``, ``DIR/share/PKG`` or ``DIR`` itself when it is named ``PKG``) are
            looked for there too, and anything inside them may be read.
    """

    base: Path | None
    folders: tuple[Path, ...] = field(default=())

    def __post_init__(self) -> None:
        object.__setattr__(self, "folders", tuple(Path(f) for f in self.folders))

    def roots(self) -> tuple[Path, ...]:
        """The folders (links resolved) a mesh file may lie in, packages found by name aside."""
        out = [_real(f) for f in self.folders]
        if self.base is not None:
            base = _real(self.base)
            out.append(base)
            package = package_root(base)
            if package is not None:
                out.append(package)
        return tuple(dict.fromkeys(out))

    def resolve(self, filename: str) -> tuple[Path | None, str]:
        """The file of a mesh reference, or ``None`` and why not (``not found``, ``outside ...``).

        ``file://`` is an absolute path; ``package://PKG/...`` is searched in the named folders, then
        as a folder ``PKG`` (or ``share/PKG``) at or above the description; anything else is relative
        to the description's folder (or a named folder). A file found is read only when it lies
        inside :meth:`roots` or inside the package it was found in, that package being a named
        folder's or holding a ``package.xml``.
        """
        roots = self.roots()
        if filename.startswith("package://"):
            return self._package(filename, roots)
        text = unquote(filename[7:]) if filename.startswith("file://") else filename
        candidates = []
        if Path(text).is_absolute():
            candidates.append(Path(text))
        else:
            if self.base is not None:
                candidates.append(self.base / text)
            candidates += [f / text for f in self.folders]
        found = [c for c in candidates if c.is_file()]
        for c in found:
            real = _real(c)
            if any(_inside(real, r) for r in roots):
                return real, ""
        if found:
            return None, self._outside(found[0])
        return None, self._not_found()

    def _not_found(self) -> str:
        if self.base is None:
            return (
                "not found: the robot's own folder is not known here (its file is gone or changed); "
                "name it with --package-path"
            )
        return "not found"

    def _package(self, filename: str, roots: tuple[Path, ...]) -> tuple[Path | None, str]:
        package, _, rest = filename[10:].partition("/")
        if not package or package in (".", "..") or not rest:
            return None, "not a package://PKG/path reference"
        places: list[tuple[Path, bool]] = []  # (package folder, found in a named folder)
        for f in self.folders:
            places += [(f / package, True), (f / "share" / package, True)]
            if f.name == package:
                places.append((f, True))
        if self.base is not None:
            for parent in (self.base, *self.base.parents):
                places += [(parent / package, False), (parent / "share" / package, False)]
                if parent.name == package:
                    places.append((parent, False))
        first_outside: Path | None = None
        for folder, named in places:
            candidate = folder / rest
            if not candidate.is_file():
                continue
            real, home = _real(candidate), _real(folder)
            trusted = named or (home / PACKAGE_MANIFEST).is_file() or any(_inside(home, r) for r in roots)
            if trusted and (_inside(real, home) or any(_inside(real, r) for r in roots)):
                return real, ""
            first_outside = first_outside or candidate
        if first_outside is not None:
            return None, self._outside(first_outside)
        return None, self._not_found()

    def _outside(self, path: Path) -> str:
        if self.base is None:
            return f"{path} is not in a folder named with --package-path (the robot's folder is not known): not read"
        return (
            f"{path} is outside the robot description's folder, its ROS package and the folders named with "
            "--package-path: not read"
        )
