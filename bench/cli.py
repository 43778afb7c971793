"""The ``bench`` command line.

Errors a user can cause (an unknown name, invalid settings, a bad file) print one line on
stderr and exit with code 2; anything else is our bug and stays a traceback.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from bench.errors import BenchError, ConfigError

EXIT_USER_ERROR = 2
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as shells report Ctrl-C


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error in one line (no usage dump) with exit code 2."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: error: {message} (see '{self.prog} --help')\n")
        raise SystemExit(EXIT_USER_ERROR)


def parse_settings(pairs: Sequence[str]) -> dict[str, Any]:
    """``KEY=VALUE`` pairs; a VALUE is read as JSON where it parses, else as a string."""
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep or not key:
            raise ConfigError(f"--set expects KEY=VALUE, got '{pair}'")
        try:
            out[key] = json.loads(raw)
        except json.JSONDecodeError:
            out[key] = raw
    return out


def _cmd_list(args: argparse.Namespace) -> int:
    from bench import registry

    kinds = [args.kind] if args.kind else list(registry.GROUPS)
    infos = {kind: registry.describe_all(kind) for kind in kinds}
    if args.json:
        print(json.dumps({k: [vars(i) for i in v] for k, v in infos.items()}, indent=2))
        return 0
    from rich.console import Console
    from rich.table import Table

    console = Console()
    for kind, rows in infos.items():
        table = Table(title=f"{kind}s ({registry.GROUPS[kind]})", title_justify="left")
        for column in ("name", "status", "distribution", "description"):
            table.add_column(column)
        for info in rows:
            style = {"ok": "green", "broken": "red"}.get(info.status, "yellow")
            text = info.description if info.status == "ok" else info.reason
            table.add_row(info.name, f"[{style}]{info.status}[/]",
                          f"{info.distribution} {info.version}", text)
        if not rows:
            table.add_row("-", "-", "-", "none registered")
        console.print(table)
    return 0


def _cmd_describe(args: argparse.Namespace) -> int:
    from bench.registry import create_problem

    problem = create_problem(args.problem, parse_settings(args.set))
    info = problem.describe()
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    _print_description(info)
    return 0


def _cmd_describe_refiner(args: argparse.Namespace) -> int:
    from bench.registry import load

    refiner = load("refiner", args.refiner)(parse_settings(args.set) or None)
    info = refiner.describe()
    if args.json:
        print(json.dumps(info, indent=2, default=str))
        return 0
    from rich.console import Console
    from rich.table import Table

    console = Console()
    console.print(f"[bold]{info['name']}[/]: {info['description']}")
    if info["skip"]:
        console.print(f"[yellow]not installed[/]: {info['skip']}")
    table = Table(title="settings", title_justify="left")
    for column in ("setting", "value", "default", "meaning"):
        table.add_column(column)
    for key, field in info["settings"].items():
        table.add_row(key, str(field["value"]), str(field["default"]), field["description"])
    console.print(table)
    return 0


def _cmd_solve(args: argparse.Namespace) -> int:

    from bench import seeds
    from bench.errors import BenchError
    from bench.registry import create_problem, load

    problem = create_problem(args.problem, parse_settings(args.set))
    refiner = load("refiner", args.refiner)(parse_settings(args.refiner_set) or None)
    reason = refiner.skip()
    if reason:
        raise BenchError(f"refiner '{args.refiner}' is not installed: {reason}")
    generator = load("generator", args.init)()
    if args.plot and not Path(args.plot).resolve().parent.is_dir():
        raise BenchError(f"--plot: folder {Path(args.plot).parent} does not exist")
    y = seeds.held_out_params(problem, args.seed, 1)
    x0 = generator.sample(problem, y, 1, seed=args.seed)[0, 0]
    result = refiner.refine(problem, y[0], x0)
    report = {
        "problem": problem.name, "seed": args.seed, "init": args.init, "refiner": refiner.name,
        "y": y[0].tolist(), "x0": x0.tolist(), "x": result.x.tolist(),
        "status": result.status, "success": result.success, "message": result.message,
        "objective": result.objective, "violation": result.violation,
        "violation_x0": float(problem.violation(x0[None], y[0])[0]),
        "solve_time_s": result.solve_time_s, "setup_time_s": result.setup_time_s,
        "iterations": result.iterations,
    }
    if args.plot:
        from bench.plot import plot_trajectories

        plot_trajectories(problem, y[0], [(f"{args.init} start", x0),
                                          (f"{refiner.name}: {result.status}", result.x)],
                          args.plot, title=f"{problem.name}, seed {args.seed}")
    if args.json:
        print(json.dumps(report))
        return 0
    from rich.console import Console

    colour = "green" if result.success else "red"
    Console().print(
        f"{problem.name} seed {args.seed}: {args.init} start (V = {report['violation_x0']:.4g})"
        f" -> {refiner.name} [{colour}]{result.status}[/] ({result.message}); "
        f"success {result.success}; J = {result.objective:.6g}, V = {result.violation:.3g}; "
        f"{result.iterations} iterations in {1e3 * result.solve_time_s:.1f} ms "
        f"(setup {1e3 * result.setup_time_s:.0f} ms)"
        + (f"; plot: {args.plot}" if args.plot else "")
    )
    return 0


def _execution(args: argparse.Namespace):
    from pydantic import ValidationError

    from bench.execution import ExecutionSettings
    from bench.problem import validation_message

    values = {"scheduler": args.scheduler, "dask_local": args.dask_local}
    if args.workers is not None:
        values["workers"] = args.workers
    try:
        return ExecutionSettings(**values)
    except ValidationError as err:
        raise ConfigError(f"invalid execution settings: {validation_message(err)}") from None


def _add_execution_args(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("where the solves run")
    group.add_argument("--workers", type=int, help="local processes (default: CPU count)")
    group.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler")
    group.add_argument("--dask-local", type=int, metavar="N", help="start a Dask LocalCluster")


def _cmd_data(args: argparse.Namespace) -> int:
    if args.action == "info":
        return _cmd_data_info(args)
    if args.action is not None or args.path is not None:
        raise ConfigError("usage: bench data --problem NAME ... or bench data info PATH")
    if not args.problem:
        raise ConfigError("bench data needs --problem (see 'bench list')")
    from bench import data
    from bench.registry import create_problem, load

    problem = create_problem(args.problem, parse_settings(args.set))
    refiner = load("refiner", args.refiner)(parse_settings(args.refiner_set) or None)
    sizes = {"problems": 100, "starts": 10, "max_final_time": None}
    if args.preset:
        if args.preset not in data.PRESETS or problem.name not in data.PRESETS[args.preset]:
            raise ConfigError(f"no preset '{args.preset}' for problem '{problem.name}'")
        sizes.update(data.PRESETS[args.preset][problem.name])
    for key in sizes:
        if getattr(args, key) is not None:
            sizes[key] = getattr(args, key)
    try:
        spec = data.GenerationSpec(
            problem=problem.name, problem_settings=problem.settings.model_dump(mode="json"),
            refiner=refiner.name, refiner_settings=refiner.settings.model_dump(mode="json"),
            seed=args.seed, problems_per_shard=args.problems_per_shard, **sizes)
    except Exception as err:  # pydantic's ValidationError
        raise ConfigError(f"invalid dataset settings: {err}") from None
    out = Path(args.out or f"data/{problem.name}-seed{args.seed}")
    execution = _execution(args)
    meta = data.prepare(spec, out, resume=args.resume)
    from rich.console import Console

    from bench.progress import progress_bar

    console = Console(stderr=True)
    console.print(f"{problem.name}: {spec.problems} problems x {spec.starts} starts with "
                  f"{refiner.name} on a {execution.label} -> {out}")
    import time as _time

    started = _time.perf_counter()
    with progress_bar(console, "solving", "rate") as bar:
        task = bar.add_task("solve", total=spec.problems * spec.starts, rate="")

        def on_progress(done: int, total: int, progress: data.Progress) -> None:
            elapsed = max(_time.perf_counter() - started, 1e-9)
            share = progress.successes / progress.solves if progress.solves else 0.0
            bar.update(task, completed=done,
                       rate=f"{progress.solves / elapsed:.1f} solves/s, {share:.0%} succeeded")

        meta = data.generate(spec, out, execution, resume=args.resume,
                             on_progress=on_progress, meta=meta)
    console.print(f"{out}: {meta.rows} solves, {meta.kept} kept, statuses {meta.status_counts}")
    return 0


def _cmd_data_info(args: argparse.Namespace) -> int:
    from bench import data

    if not args.path:
        raise ConfigError("usage: bench data info PATH")
    info = data.summary(Path(args.path))
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    from rich.console import Console
    from rich.table import Table

    console = Console()
    console.print(f"[bold]{info['path']}[/]: {info['problem']} solved by {info['refiner']}, "
                  f"seed {info['seed']}, {'complete' if info['complete'] else 'INCOMPLETE'}")
    console.print(f"{info['problems']}/{info['problems_planned']} problems, "
                  f"{info['rows']}/{info['rows_planned']} solves, {info['kept']} kept")
    console.print("statuses: " + ", ".join(f"{k} {v}" for k, v in info["status_counts"].items()))
    table = Table(title="statistics", title_justify="left")
    for column in ("quantity", "mean", "std", "min", "p25", "median", "p75", "max"):
        table.add_column(column)
    for label, key in (("objective (kept)", "objective"), ("solve time s", "solve_time_s")):
        stats = info[key]
        table.add_row(label, *(f"{stats[c]:.4g}" for c in
                               ("mean", "std", "min", "p25", "median", "p75", "max")))
    console.print(table)
    return 0


def _named_settings(pairs: Sequence[str], flag: str) -> dict[str, dict[str, Any]]:
    """``NAME.KEY=VALUE`` pairs as {NAME: {KEY: VALUE}}."""
    out: dict[str, dict[str, Any]] = {}
    for pair in pairs:
        name, dot, rest = pair.partition(".")
        if not dot or "=" not in rest:
            raise ConfigError(f"{flag} expects NAME.KEY=VALUE, got '{pair}'")
        out.setdefault(name, {}).update(parse_settings([rest]))
    return out


def _cmd_run(args: argparse.Namespace) -> int:
    from bench import runner

    values: dict[str, Any] = runner.load_config_file(args.config) if args.config else {}
    if args.resume:
        run_dir = Path(args.resume)
        if not (run_dir / runner.MANIFEST).is_file():
            raise ConfigError(f"--resume: {run_dir} is not a benchmark run (no manifest.json)")
        stored = runner.Manifest.model_validate_json((run_dir / runner.MANIFEST).read_text())
        config = stored.config
    else:
        cli = {"problem": args.problem, "generators": args.generator, "refiners": args.refiner,
               "problems": args.problems, "per_problem": args.per_problem, "seed": args.seed,
               "seeds": args.seeds, "out": args.out, "run_id": args.run_id}
        values.update({k: v for k, v in cli.items() if v is not None})
        if args.set:
            values["problem_settings"] = {**values.get("problem_settings", {}),
                                          **parse_settings(args.set)}
        for key, flag, pairs in (("generator_settings", "--generator-set", args.generator_set),
                                 ("refiner_settings", "--refiner-set", args.refiner_set)):
            for name, settings in _named_settings(pairs, flag).items():
                values.setdefault(key, {}).setdefault(name, {}).update(settings)
        if "problem" not in values:
            raise ConfigError("bench run needs --problem (or 'problem' in --config)")
        config = runner.make_config(values)
        run_dir = None
    execution = _execution(args)
    from rich.console import Console

    from bench.progress import progress_bar

    console = Console(stderr=True)
    command = "bench " + " ".join(sys.argv[1:]) if sys.argv[1:] else "bench run"

    bar = progress_bar(console, "refining")
    task = bar.add_task("refine", total=None)

    def on_start(manifest: Any, folder: Path) -> None:
        # called once names, settings and the run folder are checked: only then the bar shows
        skipped = "".join(f"\n  skipped {k}: {v}" for k, v in manifest.skipped_generators.items())
        console.print(f"run {manifest.run_id}: {config.problem}, {config.problems} problems x "
                      f"{config.per_problem} samples, generators {', '.join(manifest.generators)}"
                      f", refiners {', '.join(config.refiners)} on a {execution.label} -> "
                      f"{folder}{skipped}")
        bar.start()

    def on_progress(done: int, total: int) -> None:
        bar.update(task, completed=done, total=total)

    try:
        run_dir = runner.run(config, execution, command=command, resume_dir=run_dir,
                             on_progress=on_progress, on_start=on_start)
    finally:
        bar.stop()
    _report(run_dir, plots=not args.no_plots)
    return 0


def _report(run_dir: Path, plots: bool = True) -> None:
    """Print the run's tables, write tables.md (and plots) beside its rows."""
    from bench import tables
    from bench.io import write_atomic
    from bench.registry import create_problem
    from bench.runner import read_results

    manifest, rows = read_results(run_dir)
    problem = create_problem(manifest.config.problem, manifest.config.problem_settings)
    built = tables.all_tables(tables.Rows.from_table(rows), manifest.generators,
                              manifest.config.refiners, problem.settings.feasibility_tol)
    tables.print_rich(built)
    text = tables.render_markdown(built)
    if plots:
        from bench.plot import plot_run

        files = plot_run(run_dir)
        text += "\n" + "\n".join(f"![{f.stem}](plots/{f.name})" for f in files) + "\n"
    write_atomic(run_dir / "tables.md", text.encode())
    print(f"rows: {run_dir / 'results.parquet'}; tables: {run_dir / 'tables.md'}")


def _cmd_plot(args: argparse.Namespace) -> int:
    from bench.plot import plot_run

    for file in plot_run(Path(args.run)):
        print(file)
    return 0


def _cmd_leaderboard(args: argparse.Namespace) -> int:
    from bench.leaderboard import write_leaderboards

    for file in write_leaderboards(Path(args.results), Path(args.out), runs=args.run):
        print(file)
    return 0


def _print_description(info: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    console.print(f"[bold]{info['name']}[/]: {info['description']}")
    console.print(f"n = {info['n']} decision variables, k = {info['k']} parameters, "
                  f"horizon N = {info['horizon']}")
    console.print(f"integrator: {info['integrator']}")
    layout = Table(title="layout of x", title_justify="left")
    for column in ("block", "indices", "shape", "components", "lower", "upper", "meaning"):
        layout.add_column(column)
    for b in info["x_layout"]:
        layout.add_row(b["name"], f"{b['start']}..{b['start'] + b['size'] - 1}",
                       "x".join(map(str, b["shape"])), ", ".join(b["components"]),
                       ", ".join(f"{v:g}" for v in b["lower"]),
                       ", ".join(f"{v:g}" for v in b["upper"]), b["description"])
    console.print(layout)
    params = Table(title="parameters y (sampler ranges)", title_justify="left")
    for column in ("index", "name", "low", "high", "meaning"):
        params.add_column(column)
    for j, p in enumerate(info["params"]):
        params.add_row(str(j), p["name"], f"{p['low']:g}", f"{p['high']:g}", p["description"])
    console.print(params)
    cons = info["constraints"]
    table = Table(title=f"constraints: {cons['n_ineq']} inequalities g <= 0, "
                        f"{cons['n_eq']} equalities h = 0", title_justify="left")
    for column in ("name", "kind", "count", "where", "formula"):
        table.add_column(column)
    for g in cons["groups"]:
        table.add_row(g["name"], g["kind"], str(g["count"]), g["where"], g["formula"])
    console.print(table)
    formulas = Table(title="formulation in words", title_justify="left", show_header=False)
    formulas.add_column("what")
    formulas.add_column("formula")
    for what, text in info["formulas"].items():
        formulas.add_row(what, text)
    console.print(formulas)
    console.print("settings: " + ", ".join(f"{k}={v}" for k, v in info["settings"].items()))


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="bench", description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)

    p_list = sub.add_parser("list", help="registered problems, generators and refiners")
    p_list.add_argument("--kind", choices=["problem", "generator", "refiner"])
    p_list.add_argument("--json", action="store_true", help="machine-readable output")
    p_list.set_defaults(func=_cmd_list)

    p_desc = sub.add_parser("describe", help="a problem's formulation")
    p_desc.add_argument("problem", help="registered problem name (see 'bench list')")
    p_desc.add_argument("--json", action="store_true", help="machine-readable output")
    p_desc.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a problem setting, e.g. --set horizon=20")
    p_desc.set_defaults(func=_cmd_describe)

    p_dref = sub.add_parser("describe-refiner", help="a refiner's settings and defaults")
    p_dref.add_argument("refiner", help="registered refiner name (see 'bench list')")
    p_dref.add_argument("--json", action="store_true", help="machine-readable output")
    p_dref.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a refiner setting")
    p_dref.set_defaults(func=_cmd_describe_refiner)

    p_solve = sub.add_parser("solve", help="refine one start on one seeded problem instance")
    p_solve.add_argument("--problem", required=True)
    p_solve.add_argument("--seed", type=int, default=0, help="draws the instance and the start")
    p_solve.add_argument("--refiner", default="ipopt")
    p_solve.add_argument("--init", default="uniform", help="generator giving the start")
    p_solve.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p_solve.add_argument("--plot", metavar="PNG", help="draw start and result")
    p_solve.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                         help="override a problem setting")
    p_solve.add_argument("--refiner-set", action="append", default=[], metavar="KEY=VALUE",
                         help="override a refiner setting, e.g. hessian=limited-memory")
    p_solve.set_defaults(func=_cmd_solve)

    p_data = sub.add_parser("data", help="make a training dataset, or 'data info PATH'")
    p_data.add_argument("action", nargs="?", help="'info' to summarise a dataset")
    p_data.add_argument("path", nargs="?", help="dataset directory (with 'info')")
    p_data.add_argument("--problem")
    p_data.add_argument("--problems", type=int, help="problem instances (default 100)")
    p_data.add_argument("--starts", type=int, help="uniform starts per instance (default 10)")
    p_data.add_argument("--seed", type=int, default=0, help="seed of the training stream")
    p_data.add_argument("--refiner", default="ipopt")
    p_data.add_argument("--out", help="dataset directory (default data/PROBLEM-seedS)")
    p_data.add_argument("--resume", action="store_true", help="finish an interrupted dataset")
    p_data.add_argument("--preset", choices=["paper"], help="the paper's scale")
    p_data.add_argument("--max-final-time", type=float,
                        help="drop solutions with t above this (authors: 12 for two-car)")
    p_data.add_argument("--problems-per-shard", type=int, default=4)
    p_data.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a problem setting")
    p_data.add_argument("--refiner-set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a refiner setting")
    p_data.add_argument("--json", action="store_true", help="with 'info': JSON output")
    _add_execution_args(p_data)
    p_data.set_defaults(func=_cmd_data, resume_hint="the same command with --resume "
                        "continues it")

    p_run = sub.add_parser("run", help="the benchmark: generators x refiners, Tables 1 and 2")
    p_run.add_argument("--problem")
    p_run.add_argument("--generator", nargs="+", action="extend",
                       help="generators (default: every ready one)")
    p_run.add_argument("--refiner", nargs="+", action="extend",
                       help="refiners (default: none ipopt; none is always run)")
    p_run.add_argument("--problems", type=int, help="held-out problems M (default 10)")
    p_run.add_argument("--per-problem", type=int, help="candidates K per problem (default 10)")
    p_run.add_argument("--seed", type=int, help="held-out stream and sampling seed (default 0)")
    p_run.add_argument("--seeds", type=int, nargs="+", help="model seeds (one model each)")
    p_run.add_argument("--config", help="TOML or YAML file with any of these options")
    p_run.add_argument("--resume", metavar="RUN", help="finish the run in folder RUN")
    p_run.add_argument("--out", help="folder of runs (default results)")
    p_run.add_argument("--run-id", help="name of the run folder (default: time and problem)")
    p_run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                       help="override a problem setting")
    p_run.add_argument("--generator-set", action="append", default=[],
                       metavar="NAME.KEY=VALUE", help="e.g. ddpm.steps=50")
    p_run.add_argument("--refiner-set", action="append", default=[],
                       metavar="NAME.KEY=VALUE", help="e.g. ipopt.hessian=limited-memory")
    p_run.add_argument("--no-plots", action="store_true", help="skip the plots")
    _add_execution_args(p_run)
    p_run.set_defaults(func=_cmd_run, resume_hint="bench run --resume RUN_FOLDER (printed "
                       "above) continues it")

    from bench.cli_train import register as register_training

    register_training(sub)

    p_plot = sub.add_parser("plot", help="plots of a finished run")
    p_plot.add_argument("run", help="run folder, e.g. results/20261213-101500-twocar")
    p_plot.set_defaults(func=_cmd_plot)

    p_lead = sub.add_parser("leaderboard", help="regenerate leaderboards/*.md from runs")
    p_lead.add_argument("--results", default="results", help="folder of runs")
    p_lead.add_argument("--run", nargs="+", help="these runs (default: newest per problem)")
    p_lead.add_argument("--out", default="leaderboards")
    p_lead.set_defaults(func=_cmd_leaderboard)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.version:
        from bench import __version__

        print(f"trajbench {__version__}")
        return 0
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    previous = _terminate_as_interrupt()
    try:
        return args.func(args)
    except BenchError as err:
        sys.stderr.write(f"bench: error: {err}\n")
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        hint = getattr(args, "resume_hint", None)
        sys.stderr.write("bench: interrupted" + (f"; finished work is kept (written atomically): "
                                                 f"{hint}" if hint else "") + "\n")
        return EXIT_INTERRUPTED
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _terminate_as_interrupt() -> Any:
    """SIGTERM (``kill``, a batch system's time limit) ends a command the way Ctrl-C does:
    workers stopped, finished work kept, one line. Returns the previous handler."""
    def _raise(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    try:
        return signal.signal(signal.SIGTERM, _raise)
    except ValueError:  # not the main thread (main() called from a thread): leave it
        return None


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
