"""What a report reads of a run, checked against the run's own manifest before any table is
made of it (issue 42).

A manifest's run id names the run's pages, so it must be what a run id can be
(:data:`bench.running.config.RUN_ID`: a folder name, no path separator, no leading dot, no
control character). Rows that cannot be the run's (none at all, rows of another problem,
decision vectors of another length than the manifest's problem has, a column missing or of
another type) are one error naming the file: a table made of them would be wrong, or a
traceback. Rows that can be told apart from the run's are dropped with one warning each,
saying how many: a row repeating a (model seed, instance, generator, refiner, sample) that
was already read (the first is kept), and rows of a generator or refiner the manifest does
not list. A non-finite objective of a success, or a non-finite solve time, is read as what it
is (the tables count it as infinite) with a warning, since no refiner that works returns one.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from bench.errors import BenchError
from bench.problem import Problem
from bench.running.config import MANIFEST, RESULTS, RUN_ID, Manifest

# a page is RUN-ID.html or RUN-ID@N.html and a folder name is at most 255 bytes
RUN_ID_MAX = 240
# the columns a report reads, by the kind of value each holds
INTEGER_COLUMNS = ("model_seed", "instance", "sample")
NUMBER_COLUMNS = ("v_before", "solve_time_s", "objective", "iterations")
TEXT_COLUMNS = ("generator", "refiner")
KEY = ("model_seed", "instance", "generator", "refiner", "sample")  # one row per key


def check_run_id(run_dir: Path, manifest: Manifest) -> None:
    """The manifest's run id can name a page: one BenchError naming the manifest if not."""
    run_id = manifest.run_id
    if len(run_id) > RUN_ID_MAX or not RUN_ID.fullmatch(run_id):
        shown = repr(run_id if len(run_id) <= 60 else run_id[:60] + "...")
        raise BenchError(f"{run_dir / MANIFEST}: run id {shown} is not a run id (at most "
                         f"{RUN_ID_MAX} letters, digits and . _ = + -, not starting with a "
                         "dot), so it cannot name a page; the manifest was edited or damaged")


def checked_rows(run_dir: Path, manifest: Manifest, table: Any, problem: Problem,
                 warn: Callable[[str], None]) -> Any:
    """``table`` (the run's results.parquet) less the rows that are not the run's, each kind
    dropped with one warning; one BenchError naming the file if the rows cannot be the run's
    at all."""
    file = run_dir / RESULTS
    _check_columns(file, table)
    if table.num_rows == 0:
        raise BenchError(f"{file} holds no rows, so there is nothing to report; "
                         f"bench run --resume {run_dir} merges the run's parts again")
    _check_problem(file, manifest, table, problem)
    _check_widths(file, table, problem)
    from bench.reporting.tables import run_identity_refiners

    identity = run_identity_refiners(manifest)
    keep = np.ones(table.num_rows, bool)
    refiners = manifest.config.refiners
    for kind, listed in (("generator", manifest.generators),
                         ("refiner", None if refiners is None else  # the raw rows are always
                          [*refiners, *sorted(identity - set(refiners))])):
        if listed is None:  # a manifest that predates the list: nothing to tell apart
            continue
        values = _column(table, kind)
        unlisted = ~np.isin(values, listed)
        if unlisted.any():
            names = ", ".join(sorted(set(values[unlisted].tolist())))
            warn(f"{file}: {_rows(int(unlisted.sum()))} of {kind}s the manifest does not list "
                 f"({names}) dropped; the run's {kind}s are {', '.join(listed)}")
            keep &= ~unlisted
    repeats = _repeats(table) & keep
    if repeats.any():
        warn(f"{file}: {_rows(int(repeats.sum()))} repeating the (model seed, instance, "
             "generator, refiner, sample) of an earlier row dropped; the first of each is kept")
        keep &= ~repeats
    bad_params = _non_finite_params(table, problem) & keep
    if bad_params.any():  # the problem's sampler, not a generator: no table counts them
        instances = sorted(set(_column(table, "instance")[bad_params].tolist()))
        warn(f"{file}: {_rows(int(bad_params.sum()))} of {len(instances)} instances whose "
             f"parameters are not finite (the sample_params of problem '{problem.name}') "
             "left out of every table")
        keep &= ~bad_params
    if not keep.any():
        raise BenchError(f"{file} holds no rows of the run's generators and refiners "
                         f"({', '.join(manifest.generators)}), so there is nothing to report")
    if not keep.all():
        table = table.filter(keep)
    _warn_nonfinite(file, table, identity, warn)
    return table


def _non_finite_params(table: Any, problem: Problem) -> np.ndarray:
    """Rows whose instance's parameters y hold a NaN or an inf."""
    from bench.columns import to_matrix

    return ~np.all(np.isfinite(to_matrix(table["y"], problem.k)), axis=1)


def _rows(count: int) -> str:
    return f"{count} row{'s' * (count != 1)}"


def _column(table: Any, name: str) -> np.ndarray:
    return np.asarray(table[name].to_numpy(zero_copy_only=False))


def _check_columns(file: Path, table: Any) -> None:
    """Every column a report reads is there and holds values of its kind."""
    import pyarrow as pa

    kinds = {**{c: (pa.types.is_integer, "integers") for c in INTEGER_COLUMNS},
             **{c: (_is_number, "numbers") for c in NUMBER_COLUMNS},
             **{c: (_is_text, "text") for c in TEXT_COLUMNS},
             "success": (pa.types.is_boolean, "true or false")}
    missing = [c for c in (*kinds, "x0", "x", "y") if c not in table.column_names]
    if missing:
        raise BenchError(f"{file} lacks the column{'s' * (len(missing) > 1)} "
                         f"{', '.join(missing)}: it is not the rows of a benchmark run")
    for name, (is_kind, said) in kinds.items():
        column = table[name]
        if not is_kind(column.type) or (said != "numbers" and column.null_count):
            raise BenchError(f"{file}: column {name} holds {column.type}"
                             f"{' with nulls' if column.null_count else ''}, not {said}: it "
                             "is not the rows of a benchmark run")


def _check_widths(file: Path, table: Any, problem: Problem) -> None:
    """The vectors x0, x and y have the lengths the manifest's problem gives them."""
    import pyarrow as pa

    for name, width, what in (("x0", problem.n, "n"), ("x", problem.n, "n"),
                              ("y", problem.k, "k")):
        kind = table[name].type
        size = kind.list_size if pa.types.is_fixed_size_list(kind) else None
        if size != width:
            held = f"vectors of {size} numbers" if size is not None else str(kind)
            raise BenchError(f"{file}: column {name} holds {held}, not of {what} = {width} "
                             f"as problem {problem.name} has with the "
                             "manifest's settings: the rows are of another problem, or the "
                             "manifest's problem settings were edited")


def _is_number(kind: Any) -> bool:
    import pyarrow as pa

    return pa.types.is_floating(kind) or pa.types.is_integer(kind)


def _is_text(kind: Any) -> bool:
    import pyarrow as pa

    return pa.types.is_string(kind) or pa.types.is_large_string(kind)


def _check_problem(file: Path, manifest: Manifest, table: Any, problem: Problem) -> None:
    """The rows name the manifest's problem (where they name one: the column is optional)."""
    if "problem" not in table.column_names:
        return
    named = sorted({str(p) for p in table["problem"].to_pylist()} - {problem.name})
    if named:
        raise BenchError(f"{file} holds rows of problem {', '.join(named)}, but the manifest's "
                         f"problem is {manifest.config.problem}: the rows are of another run, "
                         "or the manifest's problem was edited")


def _repeats(table: Any) -> np.ndarray:
    """Which rows repeat the key (:data:`KEY`) of an earlier row."""
    seen: set[tuple[Any, ...]] = set()
    out = np.zeros(table.num_rows, bool)
    for j, key in enumerate(zip(*(table[c].to_pylist() for c in KEY), strict=True)):
        out[j] = key in seen
        seen.add(key)
    return out


def _warn_nonfinite(file: Path, table: Any, identity: frozenset[str],
                    warn: Callable[[str], None]) -> None:
    from bench.reporting.tables import raw_rows

    refined = ~raw_rows(_column(table, "refiner"), identity)
    success = _column(table, "success").astype(bool)
    objective = _column(table, "objective").astype(float)
    times = _column(table, "solve_time_s").astype(float)
    said = [f"{count} {what}" for count, what in (
        (int(np.sum(refined & success & ~np.isfinite(objective))),
         "successful attempts with a non-finite objective"),
        (int(np.sum(refined & ~np.isfinite(times))), "attempts with a non-finite solve time"))
        if count]
    if said:
        warn(f"{file} holds {' and '.join(said)}; the tables count them as infinite (an "
             "untimed solve at its refiner's time limit in the shifted geometric means)")
