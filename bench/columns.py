"""Arrow columns of fixed-size float vectors (a row's x or y), written and read one way
everywhere: datasets, run parts, sample files and plots."""

from __future__ import annotations

from typing import Any

import numpy as np


def fixed_size_list(values: Any, width: int) -> Any:
    """Rows of ``width`` float64 values as a pyarrow FixedSizeListArray."""
    import pyarrow as pa

    flat = pa.array(np.asarray(values, dtype=np.float64).reshape(-1))
    return pa.FixedSizeListArray.from_arrays(flat, width)


def to_matrix(column: Any, width: int) -> np.ndarray:
    """A fixed-size-list column back as a (rows, width) array."""
    values = column.combine_chunks().flatten().to_numpy(zero_copy_only=False)
    return values.reshape(-1, width)
