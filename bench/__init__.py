"""trajbench core: plugin registry, base classes, configuration and the `bench` CLI.

The core never imports a built-in plugin by name; problems, generators and refiners are
found through the entry-point groups ``bench.problems``, ``bench.generators`` and
``bench.refiners``.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("trajbench")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"
