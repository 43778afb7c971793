"""Running the suite on one plugin: by its registered name (what ``bench check`` does) or by
its class (what a plugin's own tests can do before it is installed)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from bench.conformance.core import Check, CheckResult, Kind, Report, registered, run_all
from bench.conformance.generators import GeneratorSubject
from bench.conformance.problems import ProblemSubject
from bench.conformance.reference import ReferenceTransfer
from bench.conformance.refiners import RefinerSubject
from bench.errors import BenchError
from bench.problem import Problem


def checks(kind: Kind) -> list[Check]:
    """Every check of ``kind``, in the order they run."""
    return registered(kind)


def _loaded(kind: Kind, target: str | type) -> tuple[str, type]:
    """(name, class) of a registered name or a class, checked as the registry checks it."""
    from bench import registry

    if isinstance(target, str):
        return target, registry.plugin_class(kind, target)
    name = getattr(target, "name", target.__name__)
    registry.check_buildable(kind, name, target)
    return name, target


def _maker(kind: Kind, name: str, cls: type, base: Mapping[str, Any] | None) -> Any:
    def make(extra: Mapping[str, Any] | None) -> Any:
        from bench.settings import coerce_settings

        values = {**(base or {}), **(extra or {})}
        return cls(coerce_settings(cls.Settings, values, kind, name))
    return make


def _problem(problem: str | Problem | None, settings: Mapping[str, Any] | None) -> Problem:
    """The problem a generator or a refiner is checked on: a registered one, an instance, or
    (by default) the suite's reference problem."""
    from bench.registry import create_problem

    if isinstance(problem, Problem):
        return problem
    if problem is None:
        return ReferenceTransfer(settings or None)
    return create_problem(problem, settings)


def check_plugin(kind: Kind, target: str | type, settings: Mapping[str, Any] | None = None,
                 problem: str | Problem | None = None,
                 problem_settings: Mapping[str, Any] | None = None,
                 only: Iterable[str] | None = None, train: bool = False,
                 train_settings: Mapping[str, Any] | None = None) -> Report:
    """Every check of ``kind`` on the plugin ``target`` (a registered name or a class).

    ``settings`` are the plugin's own; a generator or a refiner is checked on ``problem``
    (default: :class:`~bench.conformance.reference.ReferenceTransfer`, whose optimum is known).
    A plugin that does not load or build fails the first check, ``builds``, with the reason,
    and the others are skipped; nothing here raises for what a plugin does.
    """
    label = target if isinstance(target, str) else getattr(target, "name", target.__name__)
    tested_on = ""
    try:
        name, cls = _loaded(kind, target)
        make = _maker(kind, name, cls, settings)
        if kind == "problem":
            subject: Any = ProblemSubject(name=name, make=make,
                                          registered=isinstance(target, str))
            subject.problem  # noqa: B018 (builds it: a failure is reported as such)
        else:
            on = _problem(problem, problem_settings)
            tested_on = on.name
            if kind == "generator":
                subject = GeneratorSubject(name=name, make=make, problem=on, train=train,
                                           train_settings=dict(train_settings or {}))
            else:
                subject = RefinerSubject(name=name, make=make, problem=on)
    except Exception as err:  # noqa: BLE001 (a plugin may fail to build in any way)
        reason = str(err) if isinstance(err, BenchError) else f"{type(err).__name__}: {err}"
        results = [CheckResult(check="builds", outcome="failed", message=reason,
                               doc="the plugin loads and builds with its default settings")]
        results += [CheckResult(check=one.name, outcome="skipped", doc=one.doc,
                                message="not run: the plugin does not build")
                    for one in checks(kind) if only is None or one.name in set(only)]
        return Report(kind=kind, name=str(label), tested_on=tested_on, results=results)
    results = [CheckResult(check="builds", outcome="passed",
                           doc="the plugin loads and builds with its default settings")]
    results += run_all(checks(kind), subject, only)
    return Report(kind=kind, name=name, tested_on=tested_on, results=results)
