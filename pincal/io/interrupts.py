"""Ctrl-C and SIGTERM kept through third-party code that swallows them.

trimesh (imported by yourdfpy and by the viewer page) wraps its optional imports and several loaders
in ``except BaseException``: a Ctrl-C, or pincal's SIGTERM (raised as a ``KeyboardInterrupt``),
arriving in one of them is caught there and lost, and the command goes on. :func:`kept_signals`
notes every SIGINT and SIGTERM that reaches its handler inside the block and, when the block ends
without raising, delivers the first one again: the command then stops as it would have.
:func:`import_trimesh` imports trimesh's optional dependencies first, outside its handlers, then
trimesh, inside :func:`kept_signals`.
"""

from __future__ import annotations

import contextlib
import importlib
import signal
import threading
from collections.abc import Iterator
from types import FrameType, ModuleType
from typing import Any

#: trimesh's optional imports that it guards with ``except BaseException`` (imported here first).
TRIMESH_OPTIONAL = ("scipy.sparse", "scipy.spatial", "networkx", "PIL.Image", "rtree.index", "lxml.etree")


@contextlib.contextmanager
def kept_signals() -> Iterator[None]:
    """Deliver again, after the block, a SIGINT or SIGTERM that code inside it swallowed.

    Each signal still runs its handler at once (a ``KeyboardInterrupt`` is raised where the code
    is); if that is caught and lost, the first signal is raised again when the block ends.
    Off the main thread no handler can be installed: the block runs as it is.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired: list[int] = []
    previous: dict[int, Any] = {}

    def note(signum: int, frame: FrameType | None) -> None:
        fired.append(signum)
        handler = previous[signum]
        if callable(handler):
            handler(signum, frame)
        else:  # SIG_DFL: what the signal would have done
            signal.signal(signum, signal.SIG_DFL)
            signal.raise_signal(signum)

    for sig in (signal.SIGINT, signal.SIGTERM):
        handler = signal.getsignal(sig)
        if handler in (signal.SIG_IGN, None):
            continue  # ignored (or not set from Python): leave it so
        previous[sig] = handler
        signal.signal(sig, note)
    try:
        yield
    finally:
        for signum, saved in previous.items():
            signal.signal(signum, saved)
    if fired:
        signal.raise_signal(fired[0])


def import_trimesh() -> ModuleType:
    """trimesh, with its optional dependencies imported first and the signals kept (module docstring)."""
    with kept_signals():
        for name in TRIMESH_OPTIONAL:
            try:
                importlib.import_module(name)
            except Exception:  # optional: trimesh records the failure itself
                continue
        import trimesh
    return trimesh
