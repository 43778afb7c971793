"""``bench check``: the shipped conformance suite (:mod:`bench.conformance`) run on installed
plugins, the way ``benchopt test`` checks a benchmark's solvers.

Exit code 0 when every check passed or was skipped, 1 when one failed, 2 for a usage error
(an unknown name, say)."""

from __future__ import annotations

import argparse
from typing import Any

from bench.cli import render
from bench.cli.arguments import nested, parse_settings
from bench.errors import ConfigError, UnknownPluginError

EXIT_CHECK_FAILED = 1
KINDS = ("problem", "generator", "refiner")


def register(sub: Any) -> None:
    p = sub.add_parser("check", help="run the conformance suite on an installed plugin",
                       description="Run the conformance suite on a problem, generator or "
                       "refiner plugin. Generators and refiners are checked on the suite's "
                       "reference problem unless --problem names one.")
    p.add_argument("name", nargs="?", help="a registered plugin (see 'bench list')")
    p.add_argument("--all", action="store_true", help="check every registered plugin")
    p.add_argument("--kind", choices=KINDS, help="needed only when a name is registered as "
                   "two kinds")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a setting of the plugin under test")
    p.add_argument("--problem", help="check a generator or refiner on this registered problem "
                   "instead of the reference problem")
    p.add_argument("--problem-set", action="append", default=[], metavar="KEY=VALUE",
                   help="a setting of that problem")
    p.add_argument("--only", action="append", default=[], metavar="CHECK",
                   help="run only this check (repeatable)")
    p.add_argument("--train", action="store_true", help="train a trainable generator briefly "
                   "(one epoch on the reference problem) and check the whole round trip")
    p.add_argument("--train-set", action="append", default=[], metavar="KEY=VALUE",
                   help="a training setting for --train (bench describe-generator NAME "
                   "lists them)")
    p.add_argument("--json", action="store_true",
                   help=f"the reports as JSON on stdout ({render.JSON_NOTE})")
    p.set_defaults(func=cmd_check)


def resolve_kind(name: str, kind: str | None) -> str:
    """The kind ``name`` is registered as; one clear error when it is none or ambiguous."""
    from bench import registry

    if kind:
        if name not in registry.names(kind):
            registry.plugin_class(kind, name)  # the unknown-name error, with a suggestion
        return kind
    found = [k for k in KINDS if name in registry.names(k)]
    if len(found) == 1:
        return found[0]
    if found:
        raise ConfigError(f"'{name}' is registered as {' and '.join(found)}; pass --kind")
    everything = sorted({n for k in KINDS for n in registry.names(k)})
    import difflib

    close = difflib.get_close_matches(name, everything, n=1)
    hint = f"; did you mean '{close[0]}'?" if close else ""
    raise UnknownPluginError(f"unknown plugin '{name}'{hint} known: {', '.join(everything)}")


def cmd_check(args: argparse.Namespace) -> int:
    from bench import registry
    from bench.conformance import check_plugin, checks

    if bool(args.name) == bool(args.all):
        raise ConfigError("bench check needs a plugin name or --all")
    if args.all:
        kinds = [args.kind] if args.kind else list(KINDS)
        targets = [(kind, name) for kind in kinds for name in registry.names(kind)]
    else:
        targets = [(resolve_kind(args.name, args.kind), args.name)]
    known = {kind: {c.name for c in checks(kind)} | {"builds"} for kind, _ in targets}
    for wanted in args.only:
        if not any(wanted in names for names in known.values()):
            everything = sorted(set().union(*known.values()))
            raise ConfigError(f"unknown check '{wanted}'; known: {', '.join(everything)}")
    settings = nested(parse_settings(args.set))
    problem_settings = parse_settings(args.problem_set, "--problem-set") or None
    train_settings = nested(parse_settings(args.train_set, "--train-set"))
    if not args.all:
        _check_user_settings(*targets[0], settings, args.problem)
        _check_train_settings(*targets[0], args.train, train_settings)
    _check_problem(args.problem, problem_settings, targets)
    reports = []
    for kind, name in targets:
        only = [c for c in args.only if c in known[kind]] or None
        reports.append(check_plugin(
            kind, name, settings=settings if not args.all else None, problem=args.problem,
            problem_settings=problem_settings, only=only,
            train=args.train, train_settings=train_settings))
    if args.json:
        render.print_json([r.to_dict() for r in reports], indent=2)
    else:
        render.print_check_reports(reports)
    return 0 if all(r.ok for r in reports) else EXIT_CHECK_FAILED


def _check_user_settings(kind: str, name: str, settings: dict[str, Any],
                         problem: str | None) -> None:
    """Settings the user gave that do not validate are the user's error (one line, exit 2),
    not the plugin's failure to conform; a plugin that fails to build on valid settings is
    left to the checks to report."""
    from bench import registry
    from bench.errors import BenchError

    if not settings:
        return
    try:
        registry.create(kind, name, settings)
    except ConfigError as err:
        hint = " (a problem's settings go in --problem-set)" if problem else ""
        raise ConfigError(f"{err}{hint}") from None
    except BenchError:  # broken: the checks report it
        return


def _check_problem(problem: str | None, problem_settings: dict[str, Any] | None,
                   targets: list[tuple[str, str]]) -> None:
    """``--problem`` and ``--problem-set`` are the user's choice of what to test on: a name
    that is not a problem, a problem that does not load or settings that do not validate are
    a usage error, never the non-conformance of the plugins under test."""
    from bench import registry

    if problem is None:
        if problem_settings:  # the reference problem's own settings
            from bench.conformance.reference import ReferenceTransfer

            ReferenceTransfer(problem_settings)
        return
    if all(kind == "problem" for kind, _ in targets):
        raise ConfigError("--problem names the problem a generator or refiner is checked on; "
                          "a problem is checked on itself")
    registry.create("problem", problem, problem_settings)


def _check_train_settings(kind: str, name: str, train: bool,
                          train_settings: dict[str, Any]) -> None:
    """``--train-set`` values that cannot train are the user's error, not the plugin's."""
    from bench import registry
    from bench.errors import BenchError
    from bench.generator import TrainableGenerator

    if not train_settings:
        return
    if not train:
        raise ConfigError("--train-set sets the training that --train asks for; add --train")
    try:
        cls = registry.plugin_class(kind, name)
    except BenchError:  # broken: the checks report it
        return
    if kind != "generator" or not issubclass(cls, TrainableGenerator):
        raise ConfigError(f"{kind} '{name}' does not train: --train-set applies to a "
                          "trainable generator")
    # the settings the round trip trains with (check_train_round_trip), the user's on top
    cls.train_settings({"epochs": 1, "device": "cpu", "seed": 0, **train_settings})
