"""``bench list``, ``bench describe``, ``bench describe-refiner`` and ``bench
describe-generator``: what is registered and what a problem, a refiner or a generator is."""

from __future__ import annotations

import argparse
from typing import Any

from bench.cli import render
from bench.cli.arguments import parse_settings

JSON_HELP = f"machine-readable output ({render.JSON_NOTE})"


def register(sub: Any) -> None:
    p_list = sub.add_parser("list", help="registered problems, generators and refiners")
    p_list.add_argument("--kind", choices=["problem", "generator", "refiner"])
    p_list.add_argument("--json", action="store_true", help=JSON_HELP)
    p_list.set_defaults(func=cmd_list)

    p_desc = sub.add_parser("describe", help="a problem's formulation")
    p_desc.add_argument("problem", help="registered problem name (see 'bench list')")
    p_desc.add_argument("--json", action="store_true", help=JSON_HELP)
    p_desc.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a problem setting, e.g. --set horizon=20")
    p_desc.set_defaults(func=cmd_describe)

    p_dref = sub.add_parser("describe-refiner", help="a refiner's settings and defaults")
    p_dref.add_argument("refiner", help="registered refiner name (see 'bench list')")
    p_dref.add_argument("--json", action="store_true", help=JSON_HELP)
    p_dref.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a refiner setting")
    p_dref.set_defaults(func=cmd_describe_refiner)

    p_dgen = sub.add_parser("describe-generator",
                            help="a generator's sampling (and training) settings and defaults")
    p_dgen.add_argument("generator", help="registered generator name (see 'bench list')")
    p_dgen.add_argument("--json", action="store_true", help=JSON_HELP)
    p_dgen.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a generator setting")
    p_dgen.add_argument("--problem", help="also say whether it can sample for this problem")
    p_dgen.set_defaults(func=cmd_describe_generator)


def cmd_list(args: argparse.Namespace) -> int:
    from bench import registry

    kinds = [args.kind] if args.kind else list(registry.GROUPS)
    infos = {kind: registry.describe_all(kind) for kind in kinds}
    if args.json:
        render.print_json({k: [vars(i) for i in v] for k, v in infos.items()}, indent=2)
        return 0
    render.print_plugins(infos, registry.GROUPS)
    return 0


def _described(kind: str, name: str, plugin: Any) -> dict[str, Any]:
    """``plugin.describe()``; a plugin whose own code fails there is broken, in one line."""
    from bench.errors import BenchError, PluginLoadError, first_line

    try:
        return plugin.describe()
    except BenchError:
        raise
    except Exception as err:  # the plugin's code, not ours: `bench list` says broken too
        raise PluginLoadError(f"{kind} '{name}' is broken: describe() failed: "
                              f"{first_line(err)}") from err


def cmd_describe(args: argparse.Namespace) -> int:
    from bench.registry import create

    problem = create("problem", args.problem, parse_settings(args.set))
    info = _described("problem", args.problem, problem)
    if args.json:
        render.print_json(info, indent=2)
        return 0
    render.print_problem(info)
    return 0


def cmd_describe_generator(args: argparse.Namespace) -> int:
    from bench.registry import create_problem, plugin_class

    generator = plugin_class("generator", args.generator)(parse_settings(args.set) or None)
    problem = create_problem(args.problem) if args.problem else None
    info = generator.describe(problem)
    if args.json:
        render.print_json(info, indent=2, default=str)
        return 0
    render.print_generator(info)
    return 0


def cmd_describe_refiner(args: argparse.Namespace) -> int:
    from bench.registry import create

    refiner = create("refiner", args.refiner, parse_settings(args.set))
    info = _described("refiner", args.refiner, refiner)
    if args.json:
        render.print_json(info, indent=2, default=str)
        return 0
    render.print_refiner(info)
    return 0
