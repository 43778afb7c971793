"""trajbench core, in wings that import only downward (tests/test_core_boundaries.py):

* the plugin-facing base modules here: :mod:`bench.problem` (with :mod:`bench.nlp`,
  :mod:`bench.backend`, :mod:`bench.settings`), :mod:`bench.ocp` (with :mod:`bench.shooting`),
  :mod:`bench.generator`,
  :mod:`bench.refiner`, :mod:`bench.sampling`, :mod:`bench.seeds`, :mod:`bench.io`,
  :mod:`bench.errors`;
* :mod:`bench.running`: the registry, datasets, execution and the benchmark run;
* :mod:`bench.reporting`: tables, plots and leaderboards derived from a run's rows;
* :mod:`bench.conformance`: the checks every plugin must pass (``bench check``);
* :mod:`bench.cli`: the ``bench`` command line.

The core never imports a built-in plugin by name; problems, generators and refiners are
found through the entry-point groups ``bench.problems``, ``bench.generators`` and
``bench.refiners``, and speak for themselves through class attributes and hooks.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("trajbench")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"
