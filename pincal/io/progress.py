"""Progress bars of long steps: stage name, count, rate and estimate, on stderr (tqdm).

A long step wraps its loop in :func:`progress` (or :func:`track`); a bar appears only when
progress is on and the step has run for :data:`DELAY` seconds, so short steps stay silent and a
bar costs one counter increment per item otherwise (never per evaluation of the engine: the
loops wrapped are over folds, poses, candidates and plots).

Progress is on when the command line turns it on (:func:`showing`): on a terminal by default,
with ``--progress`` anywhere, never with ``--quiet``. The library leaves it off; a notebook may
call ``pincal.io.progress.enable(True)``. Bars are transient: a finished bar leaves no line, so
that stderr keeps only the messages that matter.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time
from collections.abc import Iterable, Iterator
from typing import Any, TypeVar

T = TypeVar("T")

#: A bar appears once its step has run this long [s].
DELAY = 2.0

#: A bar is redrawn at most this often [s].
REFRESH = 0.5

_state = {"on": False}

#: The open stages, innermost last: (bar, its name), for :func:`step` and :func:`detail`.
_stages: list[tuple[Any, str]] = []


def enabled() -> bool:
    """Whether bars are shown (the command line's choice, or :func:`enable`)."""
    return _state["on"]


def enable(on: bool = True) -> None:
    """Turn bars on or off for the process (the command line scopes it with :func:`showing`)."""
    _state["on"] = bool(on)


@contextlib.contextmanager
def showing(on: bool) -> Iterator[None]:
    """Bars on (or off) while the block runs, then as they were."""
    saved = _state["on"]
    _state["on"] = bool(on)
    try:
        yield
    finally:
        _state["on"] = saved


class _Silent:
    """A bar that shows nothing (progress off): the same calls, no cost."""

    n = 0

    def update(self, n: int = 1) -> None:
        self.n += n

    def set_description_str(self, text: str, refresh: bool = True) -> None:
        """Ignore the stage name."""

    def set_postfix_str(self, text: str, refresh: bool = True) -> None:
        """Ignore the detail."""

    def close(self) -> None:
        """Nothing to close."""


@contextlib.contextmanager
def progress(desc: str, total: int | None = None, unit: str = "it", **options: Any) -> Iterator[Any]:
    """A progress bar for ``total`` items of a step named ``desc`` (a no-op when progress is off).

    Args:
        desc: The stage's name (``cross-validation``, ``simulating poses``).
        total: How many items (None: a count and a rate, no estimate).
        unit: What an item is (``pose``, ``fold``, ``candidate``).
        **options: More tqdm options.

    Yields:
        The bar: ``update(n)``, ``set_description_str``, ``set_postfix_str``.
    """
    if not enabled():
        yield _Silent()
        return
    from tqdm import tqdm

    # the terminal's width, redrawn as it changes; a fixed 100 x 40 where there is none (a file, or
    # a pseudo-terminal of size 0, on which tqdm would hide every bar)
    try:
        columns = os.get_terminal_size(sys.stderr.fileno()).columns
    except (OSError, ValueError, AttributeError):
        columns = 0
    settings = {"delay": DELAY, "leave": False, "mininterval": REFRESH, "dynamic_ncols": columns > 0}
    settings = settings | ({} if columns > 0 else {"ncols": 100, "nrows": 40}) | options
    bar = tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, **settings)
    try:
        yield bar
    finally:
        bar.close()


def track(items: Iterable[T], desc: str, total: int | None = None, unit: str = "it") -> Iterator[T]:
    """``items`` with a progress bar (:func:`progress`)."""
    if total is None and hasattr(items, "__len__"):
        total = len(items)  # type: ignore[arg-type]
    with progress(desc, total, unit) as bar:
        for item in items:
            yield item
            bar.update(1)


@contextlib.contextmanager
def stage(desc: str) -> Iterator[Any]:
    """A step without a count: its name and elapsed time, refreshed every second while it runs."""
    with progress(desc, None, "s", bar_format="{desc}: {elapsed}{postfix}") as bar:
        if isinstance(bar, _Silent):
            yield bar
            return
        done = threading.Event()

        def tick() -> None:
            t0 = time.monotonic()
            while not done.wait(1.0):
                bar.n = int(time.monotonic() - t0)
                bar.refresh()

        thread = threading.Thread(target=tick, name="pincal-stage", daemon=True)
        thread.start()
        _stages.append((bar, desc))
        try:
            yield bar
        finally:
            _stages.pop()
            done.set()
            thread.join()


def step(name: str) -> None:
    """Name the part of the innermost open :func:`stage` now running (``<stage>: <name>``); cheap when off."""
    if _stages:
        bar, desc = _stages[-1]
        bar.set_description_str(f"{desc}: {name}", refresh=False)
        bar.set_postfix_str("", refresh=False)


def detail(text: str, *args: object) -> None:
    """A detail after the innermost open stage's name and time (``text % args``: formatted only when shown)."""
    if _stages:
        _stages[-1][0].set_postfix_str(text % args if args else text, refresh=False)
