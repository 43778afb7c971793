"""Intra-op threads for small batches.

On a batch of a few rows, torch's work per operation is microseconds, and a second thread
only adds synchronisation: with every core busy (``bench run --workers`` as many as cores),
one operation on a (10, 161) tensor measured 4-11 ms on two threads against 0.015 ms on one,
because the other thread was not scheduled. Sampling and polishing therefore run small
batches on one thread.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

# Up to this many rows, sampling and polish run on one thread unless told otherwise.
SMALL_BATCH_ROWS = 256


@contextmanager
def threads_for(rows: int, threads: int | None = None) -> Iterator[None]:
    """Within the block, torch uses ``threads`` intra-op threads if given, else one for at
    most SMALL_BATCH_ROWS rows (else it is left as it is); restored afterwards."""
    import torch

    before = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    elif rows <= SMALL_BATCH_ROWS:
        torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)
