"""The reporting wing: everything derived from a run's rows, never stored twice.

* :mod:`.tables`: the paper's Tables 1 and 2 and what the paper lacks (Table 3);
* :mod:`.plot`: the run's figures (trajectories, the ECDF of V, and the figures that plugins
  add through :meth:`bench.generator.Generator.figures`);
* :mod:`.leaderboard`: ``leaderboards/<problem>.md`` with its provenance header and the
  sections plugins add through :meth:`bench.generator.Generator.report_sections`.

It imports :mod:`bench.running` and the base modules, never :mod:`bench.cli`.
"""
