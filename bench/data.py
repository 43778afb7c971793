"""What plugins use of datasets, kept at its old path so plugins written against it keep
working: :class:`Dataset` is what :meth:`bench.generator.TrainableGenerator.train` receives,
and :func:`library_versions` what a checkpoint records. The dataset machinery lives in
:mod:`bench.running.data`, provenance in :mod:`bench.running.provenance`. This module only
re-exports (tests/test_core_boundaries.py checks it), and nothing in bench/ imports it.
"""

from bench.running.data import (
    Dataset,
    DatasetMeta,
    GenerationSpec,
    load_dataset,
    read_meta,
    read_rows,
)
from bench.running.provenance import library_versions

__all__ = ["Dataset", "DatasetMeta", "GenerationSpec", "library_versions", "load_dataset",
           "read_meta", "read_rows"]
