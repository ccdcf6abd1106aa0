"""Build of pincal's optional compiled kernel (everything else is in pyproject.toml).

``pincal/_kernel.cpp`` uses only the Pinocchio, Eigen and Boost *headers* of the wheels named in
``[build-system] requires`` (``libpinocchio``, ``cmeel-eigen``, ``cmeel-boost``): they are found
in the build environment's ``cmeel.prefix/include``. The extension is optional: when it cannot
be built (no C++ compiler, no headers) the install goes on and pincal uses its pure-Python path
(``pincal.kernel.available()`` tells which one runs).
"""

from __future__ import annotations

import site
import sys
import sysconfig
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext


def _cmeel_includes() -> list[str]:
    """For each of Pinocchio, Eigen and Boost, the first ``cmeel.prefix`` include folder with it.

    The build environment comes first on ``sys.path``; taking only the first folder of each
    library keeps headers of another installed version out of the build.
    """
    roots = [*sys.path, *site.getsitepackages(), sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]]
    found: dict[str, str] = {}
    for root in roots:
        include = Path(root) / "cmeel.prefix" / "include"
        for library, candidate in (("pinocchio", include), ("boost", include), ("Eigen", include / "eigen3")):
            if library not in found and (candidate / library).is_dir():
                found[library] = str(candidate)
    return list(dict.fromkeys(found.values()))


class BuildExt(build_ext):
    """Always compile (a failed compile must not hide behind a stale kernel in ``build/``)."""

    def initialize_options(self) -> None:
        """Set ``force``: an object left in ``build/`` by an earlier install is never reused."""
        super().initialize_options()
        self.force = True


kernel = Extension(
    "pincal._kernel",
    sources=["pincal/_kernel.cpp"],
    include_dirs=_cmeel_includes(),
    language="c++",
    define_macros=[
        # what libpinocchio's CMake target asks of every user of its headers
        ("BOOST_MPL_LIMIT_LIST_SIZE", "30"),
        ("BOOST_MPL_LIMIT_VECTOR_SIZE", "30"),
        ("BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS", None),
        ("BOOST_FUSION_INVOKE_MAX_ARITY", "12"),
        ("NDEBUG", None),
    ],
    extra_compile_args=["-std=c++17", "-O3", "-g0", "-fvisibility=hidden", "-Wno-deprecated-declarations"],
    extra_link_args=["-pthread"],
    optional=True,
)

setup(ext_modules=[kernel], cmdclass={"build_ext": BuildExt})
