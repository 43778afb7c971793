"""``bench data``: a training dataset of locally optimal solutions; ``bench data info PATH``."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from bench.cli import render
from bench.cli.arguments import (
    add_execution_args,
    count,
    execution_settings,
    non_negative_number,
    parse_settings,
    positive_number,
    refiner_or_default,
    seed,
)
from bench.errors import ConfigError

DEFAULT_SIZES: dict[str, Any] = {"problems": 100, "starts": 10, "max_final_time": None}
# a preset's solver margin: the refiner's margin setting (solutions keep g(x) <= -margin)
MARGIN = "margin"


def register(sub: Any) -> None:
    p_data = sub.add_parser("data", help="make a training dataset, or 'data info PATH'")
    p_data.add_argument("action", nargs="?", help="'info' to summarise a dataset")
    p_data.add_argument("path", nargs="?", help="dataset directory (with 'info')")
    p_data.add_argument("--problem", help="registered problem name (see 'bench list')")
    p_data.add_argument("--problems", type=count, help="problem instances (default: the "
                        "problem's 'default' preset, else 100)")
    p_data.add_argument("--starts", type=count, help="uniform starts per instance (default: "
                        "the problem's 'default' preset, else 10)")
    p_data.add_argument("--seed", type=seed, default=0, help="seed of the training stream")
    p_data.add_argument("--refiner", help="default: the refiner that declares itself the "
                        "default")
    p_data.add_argument("--out", help="dataset directory (default data/PROBLEM-seedS)")
    p_data.add_argument("--resume", action="store_true", help="finish an interrupted dataset")
    p_data.add_argument("--preset", help="a size the problem declares (Problem.presets), "
                        "e.g. paper: the paper's scale")
    p_data.add_argument("--max-final-time", type=positive_number,
                        help="drop solutions with t above this (authors: 12 for two-car)")
    p_data.add_argument("--backoff", type=non_negative_number,
                        help="solve with every inequality tightened to g(x) <= -BACKOFF so "
                        "that solutions keep that slack (the refiner's margin setting; default: "
                        "the preset's margin, else 0; "
                        "docs/measurements/models.md#backed-off-data)")
    p_data.add_argument("--problems-per-shard", type=count, default=4,
                        help="problems per shard file, the unit of work a worker solves and "
                        "--resume keeps (default 4)")
    p_data.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a problem setting")
    p_data.add_argument("--refiner-set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a refiner setting")
    p_data.add_argument("--json", action="store_true",
                        help=f"with 'info': JSON output ({render.JSON_NOTE})")
    add_execution_args(p_data)
    p_data.set_defaults(func=cmd_data, resume_hint="the same command with --resume "
                        "continues it")


def cmd_data(args: argparse.Namespace) -> int:
    if args.action == "info":
        return cmd_data_info(args)
    if args.action is not None or args.path is not None:
        raise ConfigError("usage: bench data --problem NAME ... or bench data info PATH")
    if not args.problem:
        raise ConfigError("bench data needs --problem (see 'bench list')")
    from pydantic import ValidationError

    from bench.registry import create, create_problem, plugin_class
    from bench.running import data
    from bench.settings import validation_message

    problem = create_problem(args.problem, parse_settings(args.set))
    preset_name = args.preset or "default"
    if args.preset and args.preset not in problem.presets:
        known = ", ".join(problem.presets) or "it declares no preset"
        raise ConfigError(f"no preset '{args.preset}' for problem '{problem.name}' ({known})")
    # a named preset stands alone: it does not inherit the default preset's values
    preset = dict(problem.presets.get(preset_name, {}))
    refiner_name = refiner_or_default(args.refiner)
    refiner_set = parse_settings(args.refiner_set)
    margin_setting = plugin_class("refiner", refiner_name).margin_setting
    backoff, backoff_warning = _backoff(preset.pop(MARGIN, 0.0), args.backoff, refiner_set,
                                        refiner_name, margin_setting)
    if backoff and margin_setting:
        refiner_set[margin_setting] = backoff
    refiner = create("refiner", refiner_name, refiner_set)
    sizes = {**DEFAULT_SIZES, **preset}
    for key in sizes:
        if getattr(args, key) is not None:
            sizes[key] = getattr(args, key)
    try:
        spec = data.GenerationSpec(
            problem=problem.name, problem_settings=problem.settings.model_dump(mode="json"),
            refiner=refiner.name, refiner_settings=refiner.settings.model_dump(mode="json"),
            seed=args.seed, problems_per_shard=args.problems_per_shard, **sizes)
    except ValidationError as err:
        raise ConfigError(f"invalid dataset settings: {validation_message(err)}") from None
    out = Path(args.out or f"data/{problem.name}-seed{args.seed}")
    execution = execution_settings(args)
    console = render.console(stderr=True)
    if backoff_warning:
        console.print(f"warning: {backoff_warning}", markup=False, highlight=False)
    bar = render.progress_bar(console, "solving", "rate")
    task = bar.add_task("solve", total=spec.problems * spec.starts, rate="")
    started = time.perf_counter()

    def on_start(meta: data.DatasetMeta) -> None:
        # called once names, settings, the solver and the directory are checked
        console.print(f"{problem.name}: {spec.problems} problems x {spec.starts} starts with "
                      f"{refiner.name} on a {execution.label} -> {out}")
        bar.start()

    def on_progress(done: int, total: int, progress: data.Progress) -> None:
        elapsed = max(time.perf_counter() - started, 1e-9)
        if progress.solves:
            share = progress.successes / progress.solves
            rate = f"{progress.solves / elapsed:.1f} solves/s, {share:.0%} succeeded"
        else:  # a resumed dataset whose shards so far were all finished before
            rate = "nothing left to solve" if done == total else "resuming"
        bar.update(task, completed=done, rate=rate)

    def on_warning(message: str) -> None:
        console.print(f"warning: {message}", markup=False, highlight=False)

    try:
        meta = data.generate(spec, out, execution, resume=args.resume, on_progress=on_progress,
                             on_start=on_start, on_warning=on_warning)
    finally:
        render.stop_bar(bar)
    console.print(f"{out}: {meta.rows} solves, {meta.kept} kept, statuses {meta.status_counts}")
    return 0


def _backoff(preset: float, flag: float | None, refiner_set: dict[str, Any],
             refiner_name: str, setting: str | None) -> tuple[Any, str | None]:
    """The margin a dataset's solutions keep: ``--backoff``, else the refiner's own margin
    setting (``Refiner.margin_setting``) in ``--refiner-set``, else the preset's; and a warning
    where the preset asks one of a refiner that keeps none (its solutions then keep none).
    Asked for explicitly of such a refiner, it is an error."""
    given = refiner_set.get(setting) if setting else None
    if flag is not None and given is not None and given != flag:
        raise ConfigError(f"--backoff {flag:g} and --refiner-set {setting}={given} disagree; "
                          "give one")
    explicit = flag if flag is not None else given
    value = explicit if explicit is not None else preset
    if not value or setting:
        return value, None
    if explicit is not None:
        raise ConfigError(f"refiner '{refiner_name}' declares no margin setting, so it cannot "
                          f"keep the margin {value} asked for; drop --backoff or use a refiner "
                          "that has one (bench describe-refiner NAME)")
    return 0.0, (f"refiner '{refiner_name}' declares no margin setting: its solutions keep no "
                 f"margin (the preset asks {value}; docs/measurements/models.md#backed-off-data)")


def cmd_data_info(args: argparse.Namespace) -> int:
    from bench.running import data

    if not args.path:
        raise ConfigError("usage: bench data info PATH")
    info = data.summary(Path(args.path))
    if args.json:
        render.print_json(info, indent=2)
        return 0
    render.print_dataset(info)
    return 0
