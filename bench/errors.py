"""Errors a user can cause. The CLI turns each into one line on stderr and exit code 2."""

from __future__ import annotations


class BenchError(Exception):
    """Base class of every error caused by user input (names, configs, files, shapes)."""


class UnknownPluginError(BenchError):
    """A plugin name that no entry point registers."""


class PluginLoadError(BenchError):
    """A registered plugin whose import failed (``status`` "broken" or "not installed")."""

    def __init__(self, message: str, status: str = "broken") -> None:
        super().__init__(message)
        self.status = status


class ConfigError(BenchError):
    """Settings that do not validate."""


class ShapeError(BenchError):
    """Arrays whose shape does not match the problem's dimensions."""


class PluginError(BenchError):
    """A plugin that failed while it was used (its build, sampling or solve raised, or it
    returned something malformed). The message names the plugin; the plugin's own exception
    is chained as ``__cause__`` (``BENCH_TRACEBACK=1`` prints it)."""


class OutputError(BenchError):
    """A file or folder that cannot be written where the user asked (missing or read-only
    place, a folder where a file should be, a full disk)."""


def first_line(err: BaseException) -> str:
    """A plugin's exception as one line for a message: its type and the first line of its
    text (a plugin's error text may run over many lines)."""
    lines = [line for line in str(err).splitlines() if line.strip()]
    return f"{type(err).__name__}: {lines[0]}" if lines else type(err).__name__
