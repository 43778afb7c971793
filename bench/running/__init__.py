"""The running wing: how the core finds plugins and runs them at scale.

* :mod:`.registry`: plugins found through entry points (the only door to a plugin);
* :mod:`.provenance`: library versions, machine, git commit of a result;
* :mod:`.execution`: process pools and Dask clusters, with the worker fixes measured for them;
* :mod:`.columns`: Arrow columns of fixed-size vectors (x, y) in and out;
* :mod:`.data`: training datasets of locally optimal solutions, as atomic parquet shards;
* :mod:`.config`: a benchmark run's configuration and manifest;
* :mod:`.tasks`: the worker side of a run (one typed :class:`~.tasks.RefineJob` per task);
* :mod:`.runner`: the benchmark run itself, resumable, one row per sample.

It imports the plugin-facing base modules of :mod:`bench` and nothing of
:mod:`bench.reporting` or :mod:`bench.cli`.
"""
