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
