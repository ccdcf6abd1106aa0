"""The ``pincal`` executable's entry point: Ctrl-C is handled from the first instant.

Until the command line's own handling starts (:func:`pincal.cli.main`), an interrupt prints
``pincal: interrupted`` and exits 130 at once (SIGTERM: ``pincal: terminated``, 143), so that
no traceback escapes while the command's modules are still being imported. Only the
interpreter's own start-up, before any line of pincal runs, is outside its reach.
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


def run() -> int:
    """Run the ``pincal`` command with the process's arguments."""
    signal.signal(signal.SIGINT, _interrupted)
    signal.signal(signal.SIGTERM, _terminated)
    from pincal.cli import main

    return main()
