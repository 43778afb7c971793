"""Atomic files: every file trajbench writes goes through a temporary sibling and a rename, so
a killed process leaves the old file or the new one, never half of one."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any


def temp_sibling(path: Path) -> Path:
    """A hidden temporary name next to ``path`` (same directory, so the rename is atomic)."""
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def _temp(path: Path) -> Iterator[Path]:
    """A temporary sibling of ``path``, removed again if writing it fails."""
    tmp = temp_sibling(path)
    try:
        yield tmp
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_temp(path: Path, data: bytes) -> Path:
    """Write ``data`` to a synced temporary sibling of ``path`` and return it (not renamed:
    callers replacing several files together rename them at the end)."""
    with _temp(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    return tmp


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    os.replace(write_temp(path, data), path)


def write_table_atomic(path: Path, table: Any) -> None:
    """Write a pyarrow table to ``path`` as parquet, atomically."""
    import pyarrow.parquet as pq

    with _temp(path) as tmp:
        pq.write_table(table, tmp)
        _fsync(tmp)
    os.replace(tmp, path)


def save_npy_atomic(path: Path, array: Any) -> None:
    """``numpy.save`` to ``path``, atomically."""
    import numpy as np

    with _temp(path) as tmp, open(tmp, "wb") as fh:
        np.save(fh, array, allow_pickle=False)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def save_figure_atomic(fig: Any, path: Path) -> Path:
    """A matplotlib figure to ``path`` as PNG (120 dpi, tight), atomically; the figure is
    closed. Returns ``path``."""
    import matplotlib.pyplot as plt

    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=120, bbox_inches="tight")
    plt.close(fig)
    tmp.replace(path)
    return path
