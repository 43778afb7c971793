"""Plugin discovery through Python entry points.

Three groups: ``bench.problems``, ``bench.generators``, ``bench.refiners``. The built-in
plugins register in this project's pyproject exactly as a third-party package would; nothing
here imports a plugin by name. A plugin is imported only when it is used or listed, and one
whose import fails is reported (``broken`` / ``not installed``) without affecting the others.

Defaults are the plugins' own word, never a name written here: :func:`declaring` finds the
plugins whose class declares a flag (a refiner's ``identity`` or ``default``, a generator's
``default``).
"""

from __future__ import annotations

import difflib
import functools
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from importlib.metadata import EntryPoint, EntryPoints, entry_points
from typing import TYPE_CHECKING, Any, Literal

from bench.errors import (
    BenchError,
    ConfigError,
    PluginError,
    PluginLoadError,
    UnknownPluginError,
    first_line,
)

if TYPE_CHECKING:
    from bench.problem import Problem

Kind = Literal["problem", "generator", "refiner"]
GROUPS: dict[str, str] = {
    "problem": "bench.problems",
    "generator": "bench.generators",
    "refiner": "bench.refiners",
}


@dataclass(frozen=True)
class PluginInfo:
    """What ``bench list`` shows of one registered plugin."""

    kind: str
    name: str
    target: str
    distribution: str
    version: str
    status: Literal["ok", "broken", "not installed"]
    description: str
    reason: str = ""


@functools.lru_cache(maxsize=4)
def _entry_points(path: tuple[str, ...]) -> EntryPoints:
    """Every entry point on ``path`` (``sys.path``): reading ~200 distributions' metadata costs
    ~20 ms, and a command asks once per plugin it names; a changed ``sys.path`` reads again."""
    del path  # the cache key: entry_points() reads sys.path itself
    return entry_points()


def _scan(kind: str) -> tuple[dict[str, EntryPoint], list[EntryPoint]]:
    """Entry points of ``kind`` by name, and those shadowed by an earlier one of that name."""
    if kind not in GROUPS:
        raise UnknownPluginError(_unknown_message("plugin kind", kind, list(GROUPS)))
    found: dict[str, EntryPoint] = {}
    shadowed: list[EntryPoint] = []
    for ep in _entry_points(tuple(sys.path)).select(group=GROUPS[kind]):
        # The first on sys.path wins, as for imports. The same distribution seen twice (a venv
        # over system site-packages) is no conflict; another one claiming the name is.
        first = found.setdefault(ep.name, ep)
        if first is not ep and (first.value, _dist_name(first)) != (ep.value, _dist_name(ep)):
            shadowed.append(ep)
    return dict(sorted(found.items())), shadowed


def _registered(kind: str) -> dict[str, EntryPoint]:
    return _scan(kind)[0]


def _dist_name(ep: EntryPoint) -> str:
    return ep.dist.metadata["Name"] if ep.dist is not None else "?"


def names(kind: str) -> list[str]:
    """Registered names of one kind, sorted, without importing anything."""
    return list(_registered(kind))


def _unknown_message(what: str, name: str, known: list[str]) -> str:
    close = difflib.get_close_matches(name, known, n=1)
    hint = f"; did you mean '{close[0]}'?" if close else ";"
    listing = ", ".join(known) if known else "none registered"
    return f"unknown {what} '{name}'{hint} known: {listing}"


def _describe_failure(err: BaseException,
                      ep: EntryPoint) -> tuple[Literal["broken", "not installed"], str]:
    """A module missing from another package is a dependency not installed; one missing from
    the plugin's own package (a misspelt entry point) is the plugin broken."""
    if isinstance(err, ModuleNotFoundError) and err.name:
        if err.name.split(".")[0] == ep.module.split(".")[0]:
            return "broken", f"its own module '{err.name}' does not exist ({err})"
        return "not installed", f"needs module '{err.name}' ({err})"
    return "broken", f"{type(err).__name__}: {err}"


def plugin_class(kind: str, name: str) -> Any:
    """The class registered as ``name`` (imported now); errors are user-facing."""
    registered = _registered(kind)
    if name not in registered:
        raise UnknownPluginError(_unknown_message(kind, name, list(registered)))
    ep = registered[name]
    try:
        obj = ep.load()
    except KeyboardInterrupt:
        raise
    except BaseException as err:  # any failure, sys.exit() on import included: report it
        status, reason = _describe_failure(err, ep)
        raise PluginLoadError(f"{kind} '{name}' is {status}: {reason}", status=status) from None
    check_buildable(kind, name, obj)
    return obj


def check_buildable(kind: str, name: str, obj: Any) -> None:
    """A class of the right base that can be built: no abstract method left, settings that
    validate with their defaults. Anything else is ``broken``, with the reason."""
    base = _base_class(kind)
    if base is not None and not (isinstance(obj, type) and issubclass(obj, base)):
        raise PluginLoadError(
            f"{kind} '{name}' is broken: {obj!r} is not a subclass of {base.__name__}"
        )
    missing = sorted(getattr(obj, "__abstractmethods__", ()))
    if missing:
        raise PluginLoadError(f"{kind} '{name}' is broken: {obj.__name__} does not implement "
                              f"{', '.join(missing)}")
    settings = getattr(obj, "Settings", None)
    if settings is not None:
        from pydantic import ValidationError

        from bench.settings import validation_message

        try:
            settings()
        except ValidationError as err:
            raise PluginLoadError(f"{kind} '{name}' is broken: its settings "
                                  f"({settings.__name__}) have no valid defaults: "
                                  f"{validation_message(err)}") from None


def _base_class(kind: str) -> type | None:
    if kind == "problem":
        from bench.problem import Problem

        return Problem
    if kind == "refiner":
        from bench.refiner import Refiner

        return Refiner
    from bench.generator import Generator

    return Generator


def describe_all(kind: str) -> list[PluginInfo]:
    """Every registered plugin of ``kind``, importing each to read its description."""
    out = []
    registered, shadowed = _scan(kind)
    for name, ep in registered.items():
        common = _common(kind, ep)
        try:
            obj = plugin_class(kind, name)
        except PluginLoadError as err:
            out.append(PluginInfo(**common, status=err.status, description="", reason=str(err)))
            continue
        description = getattr(obj, "description", None) or (obj.__doc__ or "").strip()
        description = description.splitlines()[0] if description else ""
        skip = getattr(obj, "skip", None)
        reason = skip() if callable(skip) else None
        if reason:  # importable, but an optional dependency is missing
            out.append(PluginInfo(**common, status="not installed", description=description,
                                  reason=f"{kind} '{name}' is not installed: {reason}"))
            continue
        problem = build_error(kind, name, obj)
        if problem:
            out.append(PluginInfo(**common, status="broken", description=description,
                                  reason=problem))
            continue
        out.append(PluginInfo(**common, status="ok", description=description))
    for ep in shadowed:
        winner = registered[ep.name]
        out.append(PluginInfo(**_common(kind, ep), status="broken", description="",
                              reason=f"name '{ep.name}' is already registered by "
                                     f"{_dist_name(winner)} ({winner.value}); this one is "
                                     "ignored"))
    return out


def build_error(kind: str, name: str, cls: Any) -> str:
    """Why ``cls`` cannot be built with its default settings ("" when it can): an instance is
    made, and a problem's or a refiner's description drawn, as ``bench describe`` would."""
    try:
        instance = cls()
        if kind in ("problem", "refiner"):
            instance.describe()
    except Exception as err:  # a plugin's own code can fail in any way; report it
        from bench.errors import first_line

        return f"{kind} '{name}' is broken: cannot be built with its default settings: " \
               f"{first_line(err)}"
    return ""


def create(kind: str, name: str, settings: Mapping[str, Any] | None = None) -> Any:
    """An instance of the registered plugin ``name`` with validated settings. Settings a user
    gave that do not validate are a ConfigError; a plugin that fails to build otherwise is
    ``broken`` (PluginLoadError), never a traceback."""
    from bench.errors import BenchError, first_line

    cls = plugin_class(kind, name)
    try:
        return cls(settings or None)
    except BenchError:
        raise
    except Exception as err:  # the plugin's own __init__ failed
        raise PluginLoadError(f"{kind} '{name}' is broken: cannot be built: "
                              f"{first_line(err)}") from err


def origin(kind: str, name: str) -> tuple[str, str]:
    """(distribution, version) of the package that registered plugin ``name``; ("?", "?") for
    a name not registered."""
    ep = _registered(kind).get(name)
    if ep is None:
        return "?", "?"
    common = _common(kind, ep)
    return common["distribution"], common["version"]


def _common(kind: str, ep: EntryPoint) -> dict[str, str]:
    version = ep.dist.version if ep.dist is not None else "?"
    return dict(kind=kind, name=ep.name, target=ep.value, distribution=_dist_name(ep),
                version=version)


def create_problem(name: str, settings: Mapping[str, Any] | None = None) -> Problem:
    """An instance of the registered problem ``name`` with validated settings."""
    return create("problem", name, settings)


def user_problem(name: str, settings: Mapping[str, Any] | None = None) -> Problem:
    """:func:`create_problem` for the settings a user gave a command: also settings that each
    validate but overflow (a radius of 1e308) are a ConfigError. The check builds
    CasADi's V (a fraction of a second), so workers and tests, which rebuild a problem the
    command has checked, skip it."""
    problem = create_problem(name, settings)
    if settings:
        _check_finite(problem, name, settings)
    return problem


#: the largest V a user's settings may give at a point of the box (float64 squares to 1.8e308)
V_LIMIT = 1e150


def _check_finite(problem: Problem, name: str, settings: Mapping[str, Any]) -> None:
    """The box bounds' widths, y at the middle of its ranges, and V for it at the box's corners
    and centre must be finite: a huge finite setting otherwise ran as rows of errors and
    warnings (exit 0)."""
    import warnings

    import numpy as np

    try:
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            what = _not_finite(problem)
    except ArithmeticError:  # Python float arithmetic overflows where numpy gives inf
        what = "an overflow"
    except PluginError as err:  # raised in the plugin's method, checked where it returned
        if not isinstance(err.__cause__, ArithmeticError):  # a huge setting overflowed there
            raise
        what = "an overflow"
    except BenchError:
        raise
    except Exception as err:  # the plugin's code raised: its fault, said in one line
        raise PluginError(f"problem '{name}' failed while its settings were checked "
                          f"({first_line(err)})") from err
    if what is None:
        return
    given = ", ".join(f"{key}={value}" for key, value in settings.items())
    raise ConfigError(f"problem '{name}' with {given} gives {what}: a setting is out of range")


def _not_finite(problem: Problem) -> str | None:
    """What of :func:`_check_finite`'s list is not finite, or None."""
    import numpy as np

    lower, upper = problem.bounds()
    both = np.isfinite(lower) & np.isfinite(upper)
    if not np.all(np.isfinite(upper[both] - lower[both])):
        return "box bounds too wide to sample"
    # y at the middle of the ranges it is drawn from (drawing one can take seconds where a
    # problem draws its obstacle layouts by rejection)
    space = problem.param_space()
    y = np.array([[spec.low / 2 + spec.high / 2 for spec in space]])
    if not np.all(np.isfinite(y)):
        return "a non-finite parameter range"
    zero = problem.clip(np.zeros(problem.n))
    points = np.stack([np.where(np.isfinite(lower), lower, zero),
                       np.where(both, lower / 2 + upper / 2, zero),
                       np.where(np.isfinite(upper), upper, zero)])
    # CasADi's V, not torch's: the problem has CasADi loaded already, torch costs seconds.
    # Finite is not enough: torch's batched V squares distances, so a V near float64's
    # square root overflows there (a final time of up to 1e300 gave V 4e301 here and inf in
    # torch at random points of the box: every row inf, the solves errors)
    values = [float(problem.violation_casadi(x, y[0])) for x in points]
    if not all(abs(value) < V_LIMIT for value in values):
        return (f"a constraint violation of {max(values, key=abs):.3g} (at most {V_LIMIT:.0e} "
                "is scored without overflow)")
    return None


def declaring(kind: str, flag: str, inherited: bool = False) -> list[str]:
    """Names of the registered plugins of ``kind`` whose class sets ``flag`` true, sorted.

    Plugins that do not import are left out (``bench list`` reports them). ``inherited``:
    count a flag a class inherits; by default only the class's own declaration counts, so a
    subclass of a default plugin is not a default too.
    """
    out = []
    for name in names(kind):
        try:
            cls = plugin_class(kind, name)
        except PluginLoadError:
            continue
        value = getattr(cls, flag, False) if inherited else vars(cls).get(flag, False)
        if value is True:
            out.append(name)
    return out


def default_name(kind: str, what: str) -> str:
    """The one plugin of ``kind`` that declares itself the default (``default = True``);
    ``what`` names the option that would choose one, for the error when none does."""
    found = declaring(kind, "default")
    if not found:
        raise UnknownPluginError(f"no {kind} declares itself the default; pass {what}")
    return found[0]
