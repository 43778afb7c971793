"""The reporting wing: everything derived from a run's rows, never stored twice.

* :mod:`.tables`: the paper's Tables 1 and 2 and what the paper lacks (Tables 1b, 2b, 2c and 3),
  with the shifted geometric mean of :mod:`.timing`; :mod:`.table_text` gives them titles,
  headers and cells, and markdown;
* :mod:`.profiles`: performance and data profiles, drawn by :mod:`.profile_plot`;
* :mod:`.plot`: the run's figures (trajectories, the ECDF of V, the profiles, and the figures
  that plugins add through :meth:`bench.generator.Generator.figures`);
* :mod:`.report`: one finished run read once, its provenance and the plugins' sections;
* :mod:`.report_html`: the run as one static HTML page (``bench report``), with the
  per-instance view of :mod:`.instance_view`;
* :mod:`.leaderboard`: ``leaderboards/<problem>.md`` with its provenance header and the
  sections plugins add through :meth:`bench.generator.Generator.report_sections`, and the
  HTML report beside it.

It imports :mod:`bench.running` and the base modules, never :mod:`bench.cli`.
"""
