"""Atomic writes: a failed write leaves the old file and no temporary behind."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from bench.io import save_npy_atomic, write_atomic, write_table_atomic


def test_a_failed_atomic_write_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "part.parquet"
    write_table_atomic(target, pa.table({"a": [1, 2]}))
    with pytest.raises((TypeError, AttributeError)):  # pyarrow's own error for a non-table
        write_table_atomic(target, {"not": "a table"})
    assert pq.read_table(target)["a"].to_pylist() == [1, 2]
    array = tmp_path / "x.npy"
    save_npy_atomic(array, np.arange(3.0))
    with pytest.raises(ValueError):
        save_npy_atomic(array, np.array([object()]))  # object arrays need pickle: refused
    assert np.load(array).tolist() == [0.0, 1.0, 2.0]
    write_atomic(tmp_path / "m.json", b"{}")
    write_atomic(tmp_path / "m.json", b"[]")
    assert (tmp_path / "m.json").read_bytes() == b"[]"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.json", "part.parquet", "x.npy"]
