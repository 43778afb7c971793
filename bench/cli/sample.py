"""``bench sample``: candidates for held-out problems from a generator, their violation
summary (the paper's Table 1 figures), optionally written to .npz or .parquet."""

from __future__ import annotations

import argparse
import io
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.cli import render
from bench.cli.arguments import count, parse_settings, seed
from bench.errors import BenchError, ConfigError, PluginError
from bench.stats import violation_stats

OPTIONS_NOTE = ("Further options are the generator's own: --NAME VALUE for each of its settings "
                "that it marks as an option (bench describe-generator NAME says which), a "
                "shortcut for --generator-set NAME=VALUE.")


def register(sub: Any) -> None:
    p_sample = sub.add_parser(
        "sample", help="draw candidates for held-out problems and summarise their violation",
        epilog=OPTIONS_NOTE)
    p_sample.add_argument("--problem", required=True, help="registered problem name")
    p_sample.add_argument("--generator", required=True, help="registered generator name")
    p_sample.add_argument("--problems", type=count, default=5, help="held-out problems")
    p_sample.add_argument("--per-problem", type=count, default=10,
                          help="candidates per problem")
    p_sample.add_argument("--seed", type=seed, default=0,
                          help="draws the held-out problems and the samples")
    p_sample.add_argument("--out", metavar="FILE", help="write samples to FILE (.npz or "
                                                       ".parquet)")
    p_sample.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                          help="a problem setting (default: the checkpoint's)")
    p_sample.add_argument("--generator-set", action="append", default=[], metavar="KEY=VALUE",
                          help="a generator setting (bench describe-generator NAME lists "
                               "them; or NAME.KEY=VALUE, as bench run takes it)")
    p_sample.add_argument("--json", action="store_true",
                          help=f"one JSON object on stdout ({render.JSON_NOTE})")
    p_sample.set_defaults(func=cmd_sample, plugin_options=True)


def cmd_sample(args: argparse.Namespace) -> int:
    from bench import seeds
    from bench.io import check_output_file
    from bench.registry import create, plugin_class, user_problem
    from bench.running.limits import FLOAT_BYTES, require_memory

    if args.problems < 1 or args.per_problem < 1:
        raise ConfigError("--problems and --per-problem must be at least 1")
    if args.out and Path(args.out).suffix not in (".npz", ".parquet"):
        raise ConfigError(f"--out must end in .npz or .parquet, got '{args.out}'")
    if args.out:  # before the model loads (seconds for a checkpoint)
        check_output_file(Path(args.out), "--out")
    cls = plugin_class("generator", args.generator)  # an unknown name before its settings
    options = _generator_options(cls, args.generator, getattr(args, "extra", []))
    # NAME.KEY=VALUE, as bench run takes it, is KEY=VALUE for the one generator here
    values = {key.removeprefix(f"{args.generator}."): value
              for key, value in parse_settings(args.generator_set).items()}
    generator = create("generator", args.generator, {**values, **options})
    problem_settings = parse_settings(args.set)
    if not problem_settings:  # a model's own problem settings, where a checkpoint was named
        problem_settings = generator.trained_problem_settings(args.problem) or {}
    problem = user_problem(args.problem, problem_settings or None)
    try:
        reason = generator.ready(problem)
    except BenchError:
        raise
    except Exception as err:  # a plugin's failure is one line naming it
        raise PluginError(f"generator '{generator.name}' is broken: {type(err).__name__}: "
                          f"{err}") from err
    if reason:
        raise BenchError(reason)
    # x, and V of every candidate, with y repeated per candidate
    require_memory(args.problems * args.per_problem * FLOAT_BYTES * (2 * problem.n + problem.k),
                   f"{args.problems} problems x {args.per_problem} samples")
    y = seeds.held_out_params(problem, args.seed, args.problems)
    started = time.perf_counter()
    x = generator.sample(problem, y, args.per_problem, seed=args.seed)
    seconds = time.perf_counter() - started
    flat_y = np.repeat(y, args.per_problem, axis=0)
    violation = np.asarray(problem.violation(x.reshape(-1, problem.n), flat_y))
    summary = violation_summary(violation, problem.settings.feasibility_tol)
    info = {"problem": problem.name, "problem_settings": problem.settings.model_dump(mode="json"),
            "generator": generator.name, "settings": generator.settings.model_dump(mode="json"),
            "seed": args.seed, "problems": args.problems, "per_problem": args.per_problem,
            "sample_time_s": seconds, **summary}
    if args.out:
        write_samples(Path(args.out), x, y, violation.reshape(x.shape[:2]), info)
        info["out"] = args.out
    if args.json:
        render.print_json(info)
        return 0
    how = generator.sampling_note()
    render.console().print(
        f"{problem.name}: {x.shape[0] * x.shape[1]} samples ({args.problems} held-out problems "
        f"x {args.per_problem}) from {generator.name}{f' ({how})' if how else ''} in "
        f"{seconds:.2f} s: V mean {summary['mean']:.4g} ± {summary['std']:.4g}, 25% quantile "
        f"{summary['p25']:.4g}, feasible {summary['feasible_per_mille']:.1f}‰ "
        f"(V < {problem.settings.feasibility_tol:g})"
        + (f"; wrote {args.out}" if args.out else ""))
    return 0


def _generator_options(cls: Any, name: str, extra: list[str]) -> dict[str, Any]:
    """``--NAME VALUE`` (or ``--NAME=VALUE``) for the generator's settings marked as options
    (:data:`bench.settings.OPTION`), each value read as ``--generator-set`` reads one and
    checked alone, so that a bad one is named by its option."""
    from bench.settings import coerce_settings, option_fields

    known = option_fields(cls.Settings)
    out: dict[str, Any] = {}
    rest = list(extra)
    while rest:
        token = rest.pop(0)
        flag, has_value, raw = token.partition("=")
        if not flag.startswith("--"):
            raise ConfigError(f"unrecognized argument '{token}' (see 'bench sample --help')")
        if flag not in known:
            listed = (f"its options: {', '.join(known)}" if known
                      else "it marks no setting as an option")
            raise ConfigError(f"generator '{name}' takes no {flag} ({listed}; bench "
                              f"describe-generator {name})")
        if not has_value:
            if not rest:
                raise ConfigError(f"{flag} needs a value")
            raw = rest.pop(0)
        key = known[flag]
        [(_, value)] = parse_settings([f"{key}={raw}"]).items()
        try:
            coerce_settings(cls.Settings, {key: value}, "generator", name)
        except ConfigError as err:
            raise ConfigError(f"{flag} {raw}: {err}") from None
        out[key] = value
    return out


def violation_summary(violation: np.ndarray, tol: float) -> dict[str, float]:
    """Table 1's statistics of V (:func:`bench.stats.violation_stats`, a non-finite V counted
    as +inf) under the names ``bench sample --json`` has always printed."""
    v = violation_stats(violation, tol)
    return {"mean": v["mean"], "std": v["std"], "p25": v["q25"], "median": v["median"],
            "feasible_per_mille": v["feasible_permille"]}


def write_samples(path: Path, x: np.ndarray, y: np.ndarray, violation: np.ndarray,
                  info: dict[str, Any]) -> None:
    """x (m, per, n), y (m, k) and V (m, per) to .npz or .parquet, atomically."""
    from bench.io import write_atomic

    if path.suffix == ".npz":
        buffer = io.BytesIO()
        np.savez(buffer, x=x, y=y, violation=violation, info=np.array(json.dumps(info)))
        write_atomic(path, buffer.getvalue())
        return
    import pyarrow as pa
    import pyarrow.parquet as pq

    from bench.columns import fixed_size_list

    m, per, n = x.shape
    table = pa.table({
        "problem_index": np.repeat(np.arange(m), per), "candidate": np.tile(np.arange(per), m),
        "y": fixed_size_list(np.repeat(y, per, axis=0), y.shape[1]), "x": fixed_size_list(x, n),
        "violation": violation.reshape(-1)})
    table = table.replace_schema_metadata({"trajbench": json.dumps(info)})
    buffer = pa.BufferOutputStream()
    pq.write_table(table, buffer)
    write_atomic(path, buffer.getvalue().to_pybytes())
