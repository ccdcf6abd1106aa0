"""What a command will cost, said before the work: time, memory and disk from the sizes asked.

Every size option of the command line has a documented maximum (the ``MAX_*`` constants of the
module that does the work, shown in ``--help``); below it, a command whose estimate is long or
large says so before it starts (:func:`announce`), and refuses what this machine's free memory
cannot hold, naming the option, instead of ending as ``MemoryError``. The estimates come from
measured rates (``docs/benchmarks.md``, section 11): they say the order, not the second.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

from pincal.exceptions import UsageError

log = logging.getLogger("pincal")

#: An estimate longer than this, or larger than :data:`ANNOUNCE_BYTES`, is said before the work [s].
ANNOUNCE_SECONDS = 10.0
ANNOUNCE_BYTES = 1 << 30


def human_bytes(n: float) -> str:
    """``3.5 GB``, ``120 MB``, ``12 kB``."""
    for unit, size in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.2g} {unit}" if n < 10 * size else f"{n / size:.0f} {unit}"
    return f"{n:.0f} B"


def human_seconds(s: float) -> str:
    """``40 s``, ``12 min``, ``3.1 h``."""
    if s < 90:
        return f"{max(s, 1):.0f} s"
    if s < 5400:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.2g} h"


@dataclass(frozen=True)
class Estimate:
    """What a step will take.

    Attributes:
        seconds: Time on a 2-core machine like the benchmarks' [s].
        memory: Peak memory beyond the command's start [bytes].
        disk: Bytes written (0: nothing worth saying).
    """

    seconds: float
    memory: float
    disk: float = 0.0

    def text(self) -> str:
        """``about 12 min, 3.5 GB of memory[, 6.6 GB on disk]``."""
        disk = f", {human_bytes(self.disk)} on disk" if self.disk >= 1e6 else ""
        return f"about {human_seconds(self.seconds)}, {human_bytes(self.memory)} of memory{disk}"


def available_memory() -> int | None:
    """Memory this machine can still give [bytes] (``MemAvailable`` of ``/proc/meminfo``), or None if unknown."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def available_disk(folder: str | Path) -> int | None:
    """Free bytes on the disk of ``folder`` (its nearest existing parent), or None if unknown."""
    path = Path(folder).absolute()
    while not path.exists() and path != path.parent:
        path = path.parent
    try:
        st = os.statvfs(path)
    except (OSError, AttributeError):
        return None
    return st.f_bavail * st.f_frsize


def announce(what: str, estimate: Estimate, options: str, out: str | Path | None = None) -> None:
    """Say what ``what`` will take before it starts, and refuse what cannot fit.

    Args:
        what: The work, for people (``design: 200,000 candidates``).
        estimate: Its estimate.
        options: The options that set its size (``--candidates, --samples``), named in a refusal.
        out: The output folder whose disk must hold ``estimate.disk``, if any.

    Raises:
        UsageError: More memory than the machine has free, or more disk than the output's has
            (both figures named).
    """
    free = available_memory()
    if free is not None and estimate.memory > free:
        raise UsageError(
            f"{what} needs {estimate.text()}, and this machine has {human_bytes(free)} of memory free: "
            f"ask for less ({options})"
        )
    if out is not None and estimate.disk:
        disk = available_disk(out)
        if disk is not None and estimate.disk > disk:
            raise UsageError(
                f"{what} needs {estimate.text()}, and {out} has {human_bytes(disk)} free: ask for less ({options})"
            )
    if estimate.seconds > ANNOUNCE_SECONDS or estimate.memory > ANNOUNCE_BYTES or estimate.disk > ANNOUNCE_BYTES:
        log.info("%s: %s (Ctrl-C stops it, writing nothing)", what, estimate.text())
