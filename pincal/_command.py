"""The ``pincal`` executable's entry point: Ctrl-C is handled from the first instant.

Until the command line's own handling starts (:func:`pincal.cli.main`), an interrupt prints
``pincal: interrupted`` and exits 130 at once (SIGTERM: ``pincal: terminated``, 143), so that
no traceback escapes while the command's modules are still being imported. Only the
interpreter's own start-up, before any line of pincal runs, is outside its reach.

The process's BLAS runs on one thread unless the environment says otherwise: pincal's
matrices are tall and narrow or small, where a threaded OpenBLAS only adds its overhead (its
threads start with numpy's import: on a busy 2-core machine ``import numpy`` took 0.77-1.13 s
with the default threads against 0.39-0.40 s with one; ``docs/benchmarks.md``). A user's own
``OPENBLAS_NUM_THREADS`` (or ``OMP_NUM_THREADS``) is kept.
"""

from __future__ import annotations

import os
import signal


def _interrupted(*_: object) -> None:
    os.write(2, b"pincal: interrupted\n")
    os._exit(130)


def _terminated(*_: object) -> None:
    os.write(2, b"pincal: terminated\n")
    os._exit(143)


#: The thread settings of BLAS libraries the pincal process sets when the environment has none.
BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def run() -> int:
    """Run the ``pincal`` command with the process's arguments."""
    signal.signal(signal.SIGINT, _interrupted)
    signal.signal(signal.SIGTERM, _terminated)
    if not any(name in os.environ for name in BLAS_THREADS):
        for name in BLAS_THREADS:
            os.environ[name] = "1"
    from pincal.cli import main

    return main()
