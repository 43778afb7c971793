"""Atomic files: every file trajbench writes goes through a temporary sibling and a rename, so
a killed process leaves the old file or the new one, never half of one.

A file or folder that cannot be written (a missing or read-only place, a folder where a file
should be, a full disk) is one :class:`~bench.errors.OutputError` naming it; commands check
their output places up front (:func:`check_new_folder`, :func:`check_output_file`) so that
happens before any work.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from bench.errors import OutputError


@contextlib.contextmanager
def _writing(path: Path) -> Iterator[None]:
    """An OSError while writing ``path`` as one OutputError naming it."""
    try:
        yield
    except OSError as err:
        raise OutputError(f"cannot write {path}: {err.strerror or err}") from None


def make_folder(path: Path) -> Path:
    """``path`` and its parents, made if missing; one OutputError if that cannot be done."""
    with _writing(path):
        path.mkdir(parents=True, exist_ok=True)
    if not path.is_dir():
        raise OutputError(f"cannot write {path}: it exists and is not a folder")
    return path


# The file a command holds locked (flock) while it writes a dataset, run or training folder.
LOCK = ".trajbench.lock"


@contextlib.contextmanager
def writing_folder(path: Path, flag: str) -> Iterator[None]:
    """Make ``path`` if missing and hold it for this process while the block writes there.

    A second command writing the same folder at the same time (two `bench data --out D`, two
    runs started in the same second under the default run id) is refused with one
    BenchError instead of mixing its work in; the caller checks again, inside the block,
    what its first check found (no dataset yet, say), since another command may have written
    it in between. The lock goes with the process, so a killed command leaves nothing to
    clean up. A folder this call made is removed again when the block fails before writing
    anything into it."""
    import fcntl

    from bench.errors import BenchError

    path = Path(path)
    made = not path.exists()
    make_folder(path)
    with _writing(path / LOCK):
        fd = os.open(path / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise BenchError(f"{flag}: another trajbench command is writing {path} now; wait "
                             "for it to end or choose another folder") from None
        try:
            yield
        except BaseException:
            if made and holds_only_the_lock(path):
                (path / LOCK).unlink()
                path.rmdir()
            raise
    finally:
        os.close(fd)


def holds_only_the_lock(path: Path) -> bool:
    """Whether folder ``path`` is empty but for a command's lock file."""
    return all(p.name == LOCK for p in Path(path).iterdir())


def _probe(folder: Path, target: Path) -> None:
    """Whether a file can be made in ``folder`` (tried, not guessed: permissions do not tell
    for root, or on read-only file systems)."""
    import tempfile

    try:
        os.rmdir(tempfile.mkdtemp(prefix=".trajbench-probe-", dir=folder))
    except OSError as err:
        raise OutputError(f"cannot write {target}: no file can be made in {folder} "
                          f"({err.strerror or err})") from None


def check_new_folder(path: Path, flag: str) -> None:
    """``path`` (a folder to be made, or one that exists) can be written: the nearest place
    that exists above it is a writable folder."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{flag}: {path} is a file, not a folder")
    probe = path
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise OutputError(f"{flag}: cannot make {path}: {probe} is a file, not a folder")
    _probe(probe, path)


def check_output_file(path: Path, flag: str) -> None:
    """``path`` can be written as a file: its folder exists and is writable, and it is not a
    folder itself."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{flag}: {path} is a folder; give a file name")
    folder = path.resolve().parent
    if not folder.is_dir():
        raise OutputError(f"{flag}: folder {path.parent} does not exist")
    _probe(folder, path)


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
    with _writing(path), _temp(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    return tmp


def replace(tmp: Path, path: Path) -> None:
    """Rename ``tmp`` over ``path`` (one OutputError if ``path`` is a folder, say)."""
    with _writing(path):
        try:
            os.replace(tmp, path)
        except OSError:
            tmp.unlink(missing_ok=True)
            raise


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    replace(write_temp(path, data), path)


def write_table_atomic(path: Path, table: Any) -> None:
    """Write a pyarrow table to ``path`` as parquet, atomically."""
    import pyarrow.parquet as pq

    with _writing(path), _temp(path) as tmp:
        pq.write_table(table, tmp)
        _fsync(tmp)
    replace(tmp, path)


def save_npy_atomic(path: Path, array: Any) -> None:
    """``numpy.save`` to ``path``, atomically."""
    import numpy as np

    with _writing(path), _temp(path) as tmp, open(tmp, "wb") as fh:
        np.save(fh, array, allow_pickle=False)
        fh.flush()
        os.fsync(fh.fileno())
    replace(tmp, path)


def save_figure_atomic(fig: Any, path: Path) -> Path:
    """A matplotlib figure to ``path`` as PNG (120 dpi, tight), atomically; the figure is
    closed. Returns ``path``."""
    import matplotlib.pyplot as plt

    tmp = path.with_name(f".{path.name}.tmp.png")
    try:
        with _writing(path):
            try:
                fig.savefig(tmp, dpi=120, bbox_inches="tight")
            except BaseException:
                tmp.unlink(missing_ok=True)
                raise
    finally:
        plt.close(fig)
    replace(tmp, path)
    return path
