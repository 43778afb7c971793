"""Sizes refused before any work starts: a run, dataset or sample whose arrays cannot fit in
this machine's memory is one clear error, not minutes of drawing followed by a MemoryError.

The estimates count the float64 arrays the command holds at once (candidates, and the rows a
run or dataset reads back to merge); they are lower bounds, so a refusal is certain to be
right, while a size just under the limit may still be slow or swap.
"""

from __future__ import annotations

import os
from pathlib import Path

from bench.errors import ConfigError

FLOAT_BYTES = 8
# per row besides its vectors: status, message, times, counts, flags (pyarrow, a rough floor)
ROW_OVERHEAD_BYTES = 128
# a worker process, a floor: Python with numpy, CasADi and a problem built (the two-car
# solver page's workers, with pydrake and torch loaded too, held about 390 MB each)
WORKER_BYTES = 150e6


def memory_bytes() -> int | None:
    """The memory this process may use: physical memory, or a smaller cgroup limit (a
    container's); None where neither can be read."""
    total = None
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, OSError, ValueError):
        pass
    for file in (Path("/sys/fs/cgroup/memory.max"),
                 Path("/sys/fs/cgroup/memory/memory.limit_in_bytes")):
        try:
            limit = int(file.read_text().strip())
        except (OSError, ValueError):  # absent, or "max"
            continue
        total = limit if total is None else min(total, limit)
    return total


def require_memory(needed: float, what: str) -> None:
    """Refuse ``what`` when its arrays (``needed`` bytes) exceed this machine's memory."""
    if shortfall := memory_shortfall(needed, what):
        raise ConfigError(shortfall)


def memory_shortfall(needed: float, what: str) -> str | None:
    """The line refusing ``what`` (``needed`` bytes) where this machine's memory is smaller;
    None where it fits or the memory is unknown. Raised by the caller as its kind of error
    (a ConfigError here, a ValueError inside a pydantic validator)."""
    available = memory_bytes()
    if available is None or needed <= available:
        return None
    return (f"{what} needs at least {size_text(needed)} of memory; this machine has "
            f"{size_text(available)}: ask for fewer")


def size_text(nbytes: float) -> str:
    """``nbytes`` in B, KB, MB, GB, TB or PB, three significant digits."""
    for unit in ("B", "KB", "MB", "GB", "TB", "PB"):
        if nbytes < 1000 or unit == "PB":
            return f"{nbytes:.3g} {unit}" if unit != "B" else f"{int(nbytes)} B"
        nbytes /= 1000
    raise AssertionError("unreachable")
