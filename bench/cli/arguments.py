"""Command-line values turned into settings: ``KEY=VALUE`` pairs, ``NAME.KEY=VALUE`` pairs,
dotted keys as nested groups, and where the solves run."""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from typing import Any

from bench.errors import ConfigError


def seed(text: str) -> int:
    """An argparse type: a seed, a whole number >= 0 (numpy's SeedSequence takes no other)."""
    value = _whole(text, "a seed")
    if value < 0:
        raise argparse.ArgumentTypeError(f"a seed is a whole number >= 0, got {text}")
    return value


def count(text: str) -> int:
    """An argparse type: a whole number >= 1."""
    value = _whole(text, "a count")
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text}")
    return value


def count_or_zero(text: str) -> int:
    """An argparse type: a whole number >= 0."""
    value = _whole(text, "a count")
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text}")
    return value


def positive_number(text: str) -> float:
    """An argparse type: a finite number > 0 (no NaN, no infinity)."""
    value = _number(text)
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text}")
    return value


def non_negative_number(text: str) -> float:
    """An argparse type: a finite number >= 0 (no NaN, no infinity)."""
    value = _number(text)
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text}")
    return value


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def finite_number(text: str) -> float:
    """An argparse type: a finite number (no NaN, no infinity)."""
    value = _number(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text}")
    return value


def _whole(text: str, what: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} is a whole number, got {text!r}") from None


def parse_settings(pairs: Sequence[str], flag: str = "--set") -> dict[str, Any]:
    """``KEY=VALUE`` pairs; a VALUE is read as JSON where it parses, else as a string. A value
    nested too deeply or too big for any setting is refused (:mod:`bench.values`)."""
    from bench.values import check_size, too_deep

    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep or not key:
            raise ConfigError(f"{flag} expects KEY=VALUE, got '{pair}'")
        try:
            out[key] = json.loads(raw)
        except json.JSONDecodeError:
            out[key] = raw
        except RecursionError:  # json's decoder recurses once per level: 50,000 ['s
            raise ConfigError(too_deep(f"{flag} {key}")) from None
        check_size(out[key], f"{flag} {key}")
    return out


def named_settings(pairs: Sequence[str], flag: str) -> dict[str, dict[str, Any]]:
    """``NAME.KEY=VALUE`` pairs as {NAME: {KEY: VALUE}}; NAME may be a variant NAME[LABEL],
    whose LABEL may hold dots (``model[lr-0.01].checkpoint=PATH``)."""
    out: dict[str, dict[str, Any]] = {}
    for pair in pairs:
        close = pair.find("].") if "[" in pair.partition(".")[0] else -1
        name, dot, rest = ((pair[:close + 1], ".", pair[close + 2:]) if close != -1
                           else pair.partition("."))
        if not dot or "=" not in rest:
            raise ConfigError(f"{flag} expects NAME.KEY=VALUE, got '{pair}'")
        out.setdefault(name, {}).update(parse_settings([rest], flag))
    return out


def nested(values: dict[str, Any]) -> dict[str, Any]:
    """``{"group.key": 1}`` -> ``{"group": {"key": 1}}``."""
    out: dict[str, Any] = {}
    for key, value in values.items():
        *parents, last = key.split(".")
        node = out
        for part in parents:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"setting '{part}' is not a group of settings")
            node = child
        node[last] = value
    return out


def add_execution_args(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("where the solves run")
    group.add_argument("--workers", type=count, help="local processes (default: CPU count)")
    group.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler")
    group.add_argument("--dask-local", type=count, metavar="N",
                       help="start a Dask LocalCluster")


def execution_settings(args: argparse.Namespace) -> Any:
    """The ExecutionSettings of ``--workers``, ``--scheduler`` and ``--dask-local``."""
    from pydantic import ValidationError

    from bench.running.execution import ExecutionSettings
    from bench.settings import validation_message

    values = {"scheduler": args.scheduler, "dask_local": args.dask_local}
    if args.workers is not None:
        values["workers"] = args.workers
    try:
        return ExecutionSettings(**values)
    except ValidationError as err:
        raise ConfigError(f"invalid execution settings: {validation_message(err)}") from None


def refiner_or_default(name: str | None) -> str:
    """``name``, or the refiner that declares itself the default."""
    from bench.registry import default_name

    return name or default_name("refiner", "--refiner")
