"""pincal: Pinocchio-based kinematic calibration.

Data flow (DESIGN.md): raw logs -> measurements -> pose set -> identification -> result ->
report / URDF / viewer. The sub-packages follow it, lowest layer first: ``io`` and ``geometry``
(foundation), ``model`` (robots, parameters, the calibration model), ``estimation`` (least
squares over residual blocks), ``kinds`` (measurement kinds), ``calibration`` (the calibration
and its pipeline), ``measurement`` (raw logs to pose sets), ``design``, ``compensation``,
``simulation``, ``outputs`` and ``cli``.

The public names are listed once, in ``__init__.pyi``; each loads on first use (the lazy loading
of Scientific Python's SPEC 1), so that ``import pincal`` and ``pincal --help`` do not pay for
Pinocchio, scipy, matplotlib or meshcat.

Notes of a calibration (fixed or released parameters, bound hits, no convergence) are logged
on the ``pincal`` logger at WARNING and kept in :attr:`CalibrationResult.warnings`;
``logging.getLogger("pincal").setLevel(logging.ERROR)`` silences them.

Units: SI everywhere (m, rad, s), quaternions scalar-last ``(qx, qy, qz, qw)``; only reports and
tables show mm and mrad.
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path
from typing import Any


def _exports() -> dict[str, str]:
    """``{name: module}`` of the stub's ``from MODULE import NAME as NAME`` lines."""
    tree = ast.parse((Path(__file__).parent / "__init__.pyi").read_text(encoding="utf-8"))
    return {
        alias.asname or alias.name: node.module
        for node in tree.body
        if isinstance(node, ast.ImportFrom) and node.module
        for alias in node.names
    }


_MODULE_OF = _exports()
__all__ = sorted([*_MODULE_OF, "__version__"])


def __getattr__(name: str) -> Any:
    if name == "__version__":
        from importlib import metadata

        try:
            version = metadata.version("pincal")
        except metadata.PackageNotFoundError:  # an uninstalled tree
            version = "0+unknown"
        globals()["__version__"] = version
        return version
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module 'pincal' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
