"""``bench run`` (the benchmark), ``bench plot`` and ``bench leaderboard`` (reports of runs)."""

from __future__ import annotations

import argparse
import sys
import textwrap
from pathlib import Path
from typing import Any

from bench.cli import render, run_tables
from bench.cli.arguments import (
    add_execution_args,
    count,
    execution_settings,
    named_settings,
    parse_settings,
    seed,
)
from bench.errors import BenchError, ConfigError


def register_run(sub: Any) -> None:
    p_run = sub.add_parser("run", help="the benchmark: generators x refiners, Tables 1-3")
    p_run.add_argument("--problem", help="registered problem name (see 'bench list')")
    p_run.add_argument("--generator", nargs="+", action="extend",
                       help="generators (default: every ready one)")
    p_run.add_argument("--refiner", nargs="+", action="extend",
                       help="refiners (default: every refiner that declares itself a default; "
                            "the identity refiner is always run)")
    p_run.add_argument("--problems", type=count, help="held-out problems M (default 10)")
    p_run.add_argument("--per-problem", type=count,
                       help="candidates K per problem (default 10)")
    p_run.add_argument("--seed", type=seed, help="held-out stream and sampling seed (default 0)")
    p_run.add_argument("--seeds", type=seed, nargs="+", help="model seeds (one model each)")
    p_run.add_argument("--split", choices=["test", "validation", "shifted"],
                       help="held-out problems of the test stream (default; what the "
                       "leaderboards report), the validation stream (to choose a setting "
                       "on without tuning on the test problems) or the problem's shifted "
                       "distribution (problems unlike the training data: bench describe "
                       "PROBLEM says what it is)")
    p_run.add_argument("--config", help="TOML or YAML file with any of these options")
    p_run.add_argument("--resume", metavar="RUN", help="finish the run in folder RUN")
    p_run.add_argument("--out", help="folder of runs (default results)")
    p_run.add_argument("--run-id", help="name of the run folder (default: time and problem)")
    p_run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                       help="override a problem setting")
    p_run.add_argument("--generator-set", action="append", default=[],
                       metavar="NAME.KEY=VALUE", help="a setting of generator NAME, e.g. "
                       "NAME.steps=50")
    p_run.add_argument("--refiner-set", action="append", default=[],
                       metavar="NAME.KEY=VALUE", help="a setting of refiner NAME, e.g. "
                       "NAME.hessian=limited-memory")
    p_run.add_argument("--no-plots", action="store_true", help="skip the plots")
    p_run.add_argument("--wide", action="store_true",
                       help="print every column of the tables, however wide. Without it a "
                       "terminal (or COLUMNS) narrower than a table gets its deciding columns "
                       "and a line saying where the rest are; a pipe or a log file without "
                       "COLUMNS gets every column too")
    add_execution_args(p_run)
    # the resume hint is set once there is a run folder to resume (cmd_run)
    p_run.set_defaults(func=cmd_run, resume_hint=None)


def register_reports(sub: Any) -> None:
    p_plot = sub.add_parser("plot", help="plots of a finished run")
    p_plot.add_argument("run", help="run folder, e.g. results/20261213-101500-PROBLEM")
    p_plot.set_defaults(func=cmd_plot)

    p_lead = sub.add_parser("leaderboard", help="regenerate leaderboards/*.md from runs")
    p_lead.add_argument("--results", default="results", help="folder of runs")
    p_lead.add_argument("--run", nargs="+", action="extend",
                        help="these runs, one page per problem; a run of the shifted split "
                        "goes on the page of its problem's test run, and so does the front "
                        "(Table 6) of a second test run that holds a sweep (default: the "
                        "newest test run of each problem and the newest shifted run beside "
                        "it)")
    p_lead.add_argument("--out", default="leaderboards",
                        help="folder of the pages, PROBLEM.md and PROBLEM.html (default "
                        "leaderboards)")
    p_lead.add_argument("--allow-dirty", action="store_true",
                        help="write the page of a run made from a tree with uncommitted "
                        "changes (refused without it: no commit reproduces it), with a "
                        "warning at its top")
    p_lead.set_defaults(func=cmd_leaderboard)


# RunConfig fields as the options that set them, for messages
OPTION_OF = {"problem": "--problem", "generators": "--generator", "refiners": "--refiner",
             "problems": "--problems", "per_problem": "--per-problem", "seed": "--seed",
             "seeds": "--seeds", "out": "--out", "run_id": "--run-id", "split": "--split",
             "problem_settings": "--set", "generator_settings": "--generator-set",
             "refiner_settings": "--refiner-set"}


def _config(args: argparse.Namespace) -> tuple[Any, Path | None, list[str]]:
    """The run's config (and folder, to resume one) from the options and a config file, and
    a warning for each generator, refiner or seed named twice."""
    from bench.running import config as run_config
    from bench.running.store import read_manifest

    values: dict[str, Any] = run_config.load_config_file(args.config) if args.config else {}
    repeated = _repeated_names(values, args)
    cli = {"problem": args.problem, "generators": args.generator, "refiners": args.refiner,
           "problems": args.problems, "per_problem": args.per_problem, "seed": args.seed,
           "seeds": args.seeds, "out": args.out, "run_id": args.run_id, "split": args.split}
    values.update({k: v for k, v in cli.items() if v is not None})
    if args.set:
        values["problem_settings"] = {**values.get("problem_settings", {}),
                                      **parse_settings(args.set)}
    for key, flag, pairs in (("generator_settings", "--generator-set", args.generator_set),
                             ("refiner_settings", "--refiner-set", args.refiner_set)):
        for name, settings in named_settings(pairs, flag).items():
            values.setdefault(key, {}).setdefault(name, {}).update(settings)
    if args.resume:
        run_dir = Path(args.resume)
        stored = read_manifest(run_dir).config
        _refuse_other_options(run_dir, stored, values)
        return stored, run_dir, repeated
    if "problem" not in values:
        raise ConfigError("bench run needs --problem (or 'problem' in --config)")
    return run_config.make_config(values), None, repeated


def _repeated_names(from_file: dict[str, Any], args: argparse.Namespace) -> list[str]:
    """A warning for each generator, refiner or model seed named more than once where the run
    takes its list from (the option, else the config file's key): it runs once."""
    warnings = []
    for key, flag, option in (("generators", "--generator", args.generator),
                              ("refiners", "--refiner", args.refiner),
                              ("seeds", "--seeds", args.seeds)):
        listed, where = ((option, flag) if option is not None else
                         (from_file.get(key), f"'{key}' in {args.config}"))
        if not isinstance(listed, list):
            continue  # absent, or a wrong type that the config's validation names
        for name in sorted({n for n in listed if isinstance(n, (str, int)) and
                            listed.count(n) > 1}, key=str):
            warnings.append(f"{where} names '{name}' {listed.count(name)} times; it runs once")
    return warnings


def _refuse_other_options(run_dir: Path, stored: Any, values: dict[str, Any]) -> None:
    """``--resume RUN`` continues RUN as it was started: options (or a config file) that
    say otherwise are refused, naming each one, as ``bench data --resume`` does. Options
    repeating the stored values are fine; where the solves run (--workers, ...) may change."""
    from bench.running import config as run_config

    if not values:
        return
    given = run_config.make_config({**stored.model_dump(), **values})
    differ = [f"{OPTION_OF.get(key, key)} {_shown(getattr(given, key))} (the run has "
              f"{_shown(getattr(stored, key))})"
              for key in type(stored).model_fields
              if key in values and getattr(given, key) != getattr(stored, key)]
    if differ:
        raise ConfigError(f"--resume {run_dir}: the run was started with other options: "
                          f"{'; '.join(differ)}; resume with the same ones or none")


def _shown(value: Any) -> str:
    import json

    if isinstance(value, list):
        return ",".join(str(v) for v in value)
    return json.dumps(value) if isinstance(value, dict) else str(value)


def cmd_run(args: argparse.Namespace) -> int:
    from bench.running import runner

    config, run_dir, repeated = _config(args)
    if run_dir is not None:
        args.resume_hint = f"bench run --resume {run_dir} continues it"
    execution = execution_settings(args)
    console = render.console(stderr=True)
    command = "bench " + " ".join(sys.argv[1:]) if sys.argv[1:] else "bench run"

    bar = render.progress_bar(console, "{task.description}")
    events = _BarEvents(args, config, execution, console, bar)
    for message in repeated:
        events.warning(message)
    try:
        run_dir = runner.run(config, execution, command=command, resume_dir=run_dir,
                             events=events)
    finally:
        render.stop_bar(bar)
    _report(run_dir, plots=not args.no_plots, wide=args.wide)
    return 0


class _BarEvents:
    """A run's events (:class:`bench.running.runner.RunEvents`, whose methods it has; not a
    subclass, so the CLI does not import the runner before a run) as ``bench run`` shows them:
    a line when it starts, a bar per stage as the stage starts (drawing, refining), warnings
    as single lines."""

    def __init__(self, args: argparse.Namespace, config: Any, execution: Any, console: Any,
                 bar: Any) -> None:
        self.args, self.config, self.execution = args, config, execution
        self.console, self.bar = console, bar
        self.tasks: dict[str, Any] = {}

    def started(self, manifest: Any, folder: Path) -> None:
        # called once names, settings and the run folder are checked: only then the bar shows;
        # interrupted from here on, the run has a folder to resume (main prints the hint)
        config = self.config
        self.args.resume_hint = f"bench run --resume {_near(folder)} continues it"
        skipped = "".join(f"\n  skipped {k}: {v}" for k, v in manifest.skipped_generators.items())
        self.console.print(
            f"run {manifest.run_id}: {config.problem}, {config.problems} problems x "
            f"{config.per_problem} samples, generators {', '.join(manifest.generators)}, "
            f"refiners {', '.join(manifest.config.refiners)} on a {self.execution.label} -> "
            f"{folder}{skipped}", markup=False, highlight=False)
        self.bar.start()

    def drew(self, label: str, done: int, total: int) -> None:
        if "draw" not in self.tasks:
            self.tasks["draw"] = self.bar.add_task("drawing", total=total)
        self.bar.update(self.tasks["draw"], completed=done, description=f"drawing {label}")

    def refined(self, done: int, total: int) -> None:
        if "refine" not in self.tasks:
            self.tasks["refine"] = self.bar.add_task("refining", total=total)
        self.bar.update(self.tasks["refine"], completed=done, total=total)

    def warning(self, message: str) -> None:
        self.console.print(f"warning: {message}", markup=False, highlight=False)


def _report(run_dir: Path, plots: bool = True, wide: bool = False) -> None:
    """Print the run's tables (their deciding columns where the terminal is too narrow, see
    :func:`bench.cli.run_tables.print_tables`), write tables.md (and plots) beside its rows."""
    from bench.reporting.plot import plot_run
    from bench.reporting.report import answer_sections, run_report, write_tables_md

    report = run_report(run_dir)
    left_out = run_tables.print_tables(report.tables, wide=wide)
    out = render.console()
    for text in answer_sections(report):  # the run's answer, as wide as the tables above
        plain = text.replace("**", "").replace("`", "")
        out.print(textwrap.fill(plain, width=max(out.width, 40)), markup=False,
                  highlight=False)
    write_tables_md(report, plot_run(run_dir, report) if plots else [])
    run_dir = _near(run_dir)
    rows, tables = run_dir / "results.parquet", run_dir / "tables.md"
    print(f"rows: {rows}; tables: {tables}")
    if left_out is not None:  # last on the screen: the way to the columns left out
        print(f"columns left out to fit {left_out} are in tables.md and the HTML page, "
              f"bench report {run_dir}")
        print(f"every column here: bench run --resume {run_dir} --wide")


def _near(path: Path) -> Path:
    """``path`` relative to the working folder where it lies below it (a resumed run's folder
    comes back absolute), so the closing lines stay short; else as it is."""
    try:
        return path.resolve().relative_to(Path.cwd().resolve())
    except ValueError:
        return path


def cmd_plot(args: argparse.Namespace) -> int:
    """A benchmark run's plots, or a training run's (asked of every trainable generator)."""
    from bench.reporting.plot import plot_run
    from bench.running.config import MANIFEST

    run = Path(args.run)
    if (run / MANIFEST).is_file() or not run.is_dir():
        files = plot_run(run)
    else:
        files = _training_figures(run)
        if not files:
            raise BenchError(f"{run} is neither a benchmark run (no {MANIFEST}) nor a training "
                             "run of a registered generator")
    for file in files:
        print(file)
    return 0


def _training_figures(run: Path) -> list[Path]:
    from bench.generator import TrainableGenerator
    from bench.registry import names, plugin_class

    for name in names("generator"):
        try:
            cls = plugin_class("generator", name)
        except BenchError:  # a broken plugin draws nothing; `bench list` says why
            continue
        if issubclass(cls, TrainableGenerator):
            files = cls.training_figures(run)
            if files:
                return files
    return []


def cmd_leaderboard(args: argparse.Namespace) -> int:
    from bench.io import check_new_folder
    from bench.reporting.leaderboard import write_leaderboards

    check_new_folder(Path(args.out), "--out")
    for file in write_leaderboards(Path(args.results), Path(args.out), runs=args.run,
                                   on_warning=lambda m: print(f"warning: {m}", file=sys.stderr),
                                   allow_dirty=args.allow_dirty):
        print(file)
    return 0
