"""``bench solve``: one held-out instance, one start from a generator, refined."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from bench.cli import render
from bench.cli.arguments import parse_settings, refiner_or_default, seed
from bench.errors import ConfigError


def register(sub: Any) -> None:
    p_solve = sub.add_parser("solve", help="refine one start on one seeded problem instance")
    p_solve.add_argument("--problem", required=True, help="registered problem name")
    p_solve.add_argument("--seed", type=seed, default=0, help="draws the instance and the start")
    p_solve.add_argument("--refiner", help="default: the refiner that declares itself the "
                         "default")
    p_solve.add_argument("--init", help="generator giving the start (default: the generator "
                         "that declares itself the default)")
    p_solve.add_argument("--json", action="store_true",
                         help=f"one JSON object on stdout ({render.JSON_NOTE})")
    p_solve.add_argument("--plot", metavar="PNG", help="draw start and result")
    p_solve.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                         help="override a problem setting")
    p_solve.add_argument("--refiner-set", action="append", default=[], metavar="KEY=VALUE",
                         help="override a refiner setting (bench describe-refiner NAME lists "
                         "them)")
    p_solve.set_defaults(func=cmd_solve)


def cmd_solve(args: argparse.Namespace) -> int:
    from bench import seeds
    from bench.errors import BenchError, PluginError
    from bench.io import check_output_file
    from bench.registry import create, default_name, user_problem

    problem = user_problem(args.problem, parse_settings(args.set))
    refiner_name = refiner_or_default(args.refiner)
    refiner = create("refiner", refiner_name, parse_settings(args.refiner_set))
    reason = refiner.skip()
    if reason:
        raise BenchError(f"refiner '{refiner_name}' is not installed: {reason}")
    init = args.init or default_name("generator", "--init")
    generator = create("generator", init)
    if args.plot:
        check_output_file(Path(args.plot), "--plot")
        if Path(args.plot).suffix.lower() != ".png":  # the figure is PNG whatever the name
            raise ConfigError(f"--plot writes a PNG; give a name ending in .png, got "
                              f"'{args.plot}'")
    refiner.preflight(problem)
    y = seeds.held_out_params(problem, args.seed, 1)
    x0 = generator.sample(problem, y, 1, seed=args.seed)[0, 0]
    try:
        result = refiner.refine(problem, y[0], x0)
    except BenchError:
        raise
    except Exception as err:  # a plugin's failure is one line naming it
        raise PluginError(f"refiner '{refiner.name}' failed while solving: "
                          f"{type(err).__name__}: {err}") from err
    report = {
        "problem": problem.name, "seed": args.seed, "init": init, "refiner": refiner.name,
        "y": y[0].tolist(), "x0": x0.tolist(), "x": result.x.tolist(),
        "status": result.status, "success": result.success, "message": result.message,
        "objective": result.objective, "violation": result.violation,
        "violation_x0": float(problem.violation(x0[None], y[0])[0]),
        "solve_time_s": result.solve_time_s, "setup_time_s": result.setup_time_s,
        "iterations": result.iterations,
    }
    if args.plot:
        from bench.reporting.plot import plot_trajectories

        plot_trajectories(problem, y[0], [(f"{init} start", x0),
                                          (f"{refiner.name}: {result.status}", result.x)],
                          args.plot, title=f"{problem.name}, seed {args.seed}")
    if args.json:
        render.print_json(report)
        return 0
    colour = "green" if result.success else "red"
    render.console().print(
        f"{problem.name} seed {args.seed}: {init} start (V = {report['violation_x0']:.4g})"
        f" -> {refiner.name} [{colour}]{result.status}[/] ({result.message}); "
        f"success {result.success}; J = {result.objective:.6g}, V = {result.violation:.3g}; "
        f"{result.iterations} iterations in {1e3 * result.solve_time_s:.1f} ms "
        f"(setup {1e3 * result.setup_time_s:.0f} ms)"
        + (f"; plot: {args.plot}" if args.plot else "")
    )
    return 0
