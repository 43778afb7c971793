"""A run's folder: its layout, its row schema and every file in it, written and read here only.

``results/<run-id>/`` holds ``manifest.json`` (a :class:`~bench.running.config.Manifest`),
``results.parquet`` (the merged rows), ``parts/`` (one parquet file per (model seed,
generator, refiner, instance): the unit a resume keeps) and ``candidates/`` (each generator's
draw per model seed, with its times and failures, and the partial draw of one that was
interrupted). docs/reference/run-folder.md describes each file and column.

The row schema: the keys of a part (:data:`PART_COLUMNS`), the run's own columns (run id,
problem, the candidate's V before refinement, per family too, and its sampling time), and one
column per field of :class:`bench.refiner.RefineResult` (:func:`bench.refiner.result_columns`),
so a field a refiner adds to its result is a column of every run without a change here.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bench.columns import fixed_size_list
from bench.errors import BenchError
from bench.io import write_atomic, write_table_atomic
from bench.problem import Problem
from bench.refiner import result_columns
from bench.running.config import MANIFEST, RESULTS, Manifest, RunConfig
from bench.settings import error_line, read_model

PartKey = tuple[int, str, str, int]  # (model seed, generator, refiner, instance)


def part_name(model_seed: int, generator: str, refiner: str, instance: int) -> str:
    return f"part-s{model_seed}-{generator}-{refiner}-{instance:05d}.parquet"


def candidate_file(run_dir: Path, model_seed: int, generator: str) -> Path:
    return run_dir / "candidates" / f"s{model_seed}-{generator}.npy"


def time_file(run_dir: Path, model_seed: int, generator: str) -> Path:
    return run_dir / "candidates" / f"s{model_seed}-{generator}-seconds.npy"


def failure_file(run_dir: Path, model_seed: int, generator: str) -> Path:
    return run_dir / "candidates" / f"s{model_seed}-{generator}-failures.json"


def partial_file(run_dir: Path, model_seed: int, generator: str) -> Path:
    """The candidates of the first instances drawn, while a generator is still drawing."""
    return run_dir / "candidates" / f"s{model_seed}-{generator}-partial.npz"


# what a part file must hold to count as finished
PART_COLUMNS = {"model_seed", "instance", "generator", "refiner", "sample", "status", "x0", "x"}


def read_manifest(run_dir: Path) -> Manifest:
    """The manifest of run ``run_dir``; one clear error if it is missing or corrupt."""
    file = run_dir / MANIFEST
    if not file.is_file():
        raise BenchError(f"{run_dir} is not a benchmark run (no {MANIFEST})")
    return read_model(file, Manifest)


def write_manifest(run_dir: Path, manifest: Manifest) -> None:
    write_atomic(run_dir / MANIFEST, manifest.model_dump_json(indent=2).encode())


def read_results(run_dir: Path | str) -> tuple[Manifest, Any]:
    """(manifest, rows) of a finished run; one clear error otherwise."""
    import pyarrow.parquet as pq

    run_dir = Path(run_dir)  # a user's script passes a string as often as a Path
    manifest = read_manifest(run_dir)
    if not (run_dir / RESULTS).is_file():
        raise BenchError(f"{run_dir} has not finished; resume it with --resume {run_dir}")
    try:
        return manifest, pq.read_table(run_dir / RESULTS)
    except Exception as err:  # pyarrow raises several kinds on a damaged file
        raise BenchError(f"{run_dir / RESULTS} is corrupt: {err}") from None


def rows_on_disk(file: Path) -> int | None:
    """The row count of a parquet file, or None when it is missing or does not read back."""
    import pyarrow.parquet as pq

    try:
        return pq.read_metadata(file).num_rows
    except Exception:  # missing, or pyarrow's several kinds of damaged file
        return None


def part_fault(file: Path, per_problem: int) -> str:
    """What is wrong with a part file ("missing", a damaged file's error, too few rows or
    columns), or "" when it reads back whole."""
    import pyarrow.parquet as pq

    if not file.exists():
        return "missing"
    try:
        rows = pq.read_metadata(file).num_rows
        names = set(pq.read_schema(file).names)
    except Exception as err:  # pyarrow raises several kinds on a damaged file
        return error_line(err)
    if rows == per_problem and PART_COLUMNS <= names:
        return ""
    return f"{rows} rows, columns {sorted(PART_COLUMNS - names)} missing"


def drop_unreadable_parts(run_dir: Path, keys: list[PartKey], per_problem: int,
                           warn: Callable[[str], None]) -> None:
    """A part file that does not read back whole (damaged after it was written) is not
    finished work: it is removed, with a warning, and refined again."""
    for key in keys:
        file = run_dir / "parts" / part_name(*key)
        if file.exists() and (reason := part_fault(file, per_problem)):
            warn(f"{file} is unreadable ({reason}); refining that part again")
            file.unlink()


@dataclass
class Drawn:
    """A generator's candidates for every instance, (M, K, n); the seconds each instance's K
    took, (M,); and the instances where the generator failed, with its message."""

    x: np.ndarray
    seconds: np.ndarray
    failures: dict[int, str]


def stored_candidates(run_dir: Path, problem: Problem, config: RunConfig, model_seed: int,
                       name: str, warn: Callable[[str], None]) -> Drawn | None:
    """A generator's candidates as an earlier (interrupted) run kept them, or None where they
    are to be drawn (absent, unreadable, or of another size). A run from before the timing
    was kept has NaN seconds."""
    file = candidate_file(run_dir, model_seed, name)
    if not file.exists():
        return None
    return read_candidates(file, (config.problems, config.per_problem, problem.n),
                            time_file(run_dir, model_seed, name),
                            failure_file(run_dir, model_seed, name), warn)


def read_candidates(file: Path, shape: tuple[int, ...], time_file: Path, failure_file: Path,
                     warn: Callable[[str], None]) -> Drawn | None:
    """Candidates stored by an earlier (interrupted) run, or None to draw them again."""
    try:
        stored = np.load(file, allow_pickle=False)
        seconds = (np.load(time_file, allow_pickle=False) if time_file.exists()
                   else np.full(shape[0], np.nan))
        failures = ({int(i): str(m) for i, m in json.loads(failure_file.read_bytes()).items()}
                    if failure_file.exists() else {})
    except (OSError, ValueError, EOFError, AttributeError) as err:
        warn(f"{file.parent} holds unreadable candidates ({str(err).splitlines()[0]}); "
             "drawing them again")
        return None
    if stored.shape != shape or seconds.shape != shape[:1]:
        return None
    return Drawn(stored, seconds, failures)


def write_partial(file: Path, out: np.ndarray, seconds: np.ndarray,
                   failures: dict[int, str]) -> None:
    """The first instances' candidates, times and failures in one file, atomically."""
    import io

    buffer = io.BytesIO()
    np.savez(buffer, candidates=out, seconds=seconds,
             failures=np.array(json.dumps({str(i): m for i, m in failures.items()})))
    write_atomic(file, buffer.getvalue())


def read_partial(file: Path, out: np.ndarray,
                  seconds: np.ndarray) -> tuple[int, dict[int, str]]:
    """Fill ``out`` and ``seconds`` with the instances an interrupted draw kept; returns how
    many, and their failures. A partial file that does not fit (another size of run, a
    damaged file) is drawn again from the first instance."""
    if not file.exists():
        return 0, {}
    try:
        with np.load(file, allow_pickle=False) as stored:
            candidates, times = stored["candidates"], stored["seconds"]
            failures = {int(i): str(m) for i, m in json.loads(str(stored["failures"])).items()}
    except (OSError, ValueError, KeyError, EOFError):
        return 0, {}
    count = len(candidates)
    if candidates.shape[1:] != out.shape[1:] or times.shape != (count,) or count > len(out):
        return 0, {}
    out[:count], seconds[:count] = candidates, times
    return count, failures


def part_table(run_id: str, problem: Problem, key: PartKey, y: np.ndarray,
                candidates: np.ndarray, rows: list[dict[str, Any]],
                sample_time_s: float) -> Any:
    """The rows of one part as a table: the part's key and the run's own columns, then the
    refiner's result (:func:`bench.refiner.result_columns`) row by row, the sampling time and
    V before per family, then y, x0 and x."""
    import pyarrow as pa

    model_seed, generator, refiner, instance = key
    n = candidates.shape[1]
    count = len(rows)
    v_before = problem.violation(np.asarray(candidates, float), y)
    families = problem.violation_by_family(candidates, np.tile(y, (count, 1)))
    columns = {
        "run_id": [run_id] * count, "problem": [problem.name] * count,
        "model_seed": [model_seed] * count, "instance": [instance] * count,
        "generator": [generator] * count, "refiner": [refiner] * count,
        "sample": [r["sample"] for r in rows], "row_seed": [r["row_seed"] for r in rows],
        "v_before": [float(v_before[r["sample"]]) for r in rows],
        **{column: [kind(r[column]) for r in rows] for column, kind in result_columns().items()},
        "sample_time_s": [float(sample_time_s)] * count,
        **{f"v_before:{family}": values.astype(float) for family, values in families.items()},
    }
    table = pa.table(columns)
    table = table.append_column("y", fixed_size_list(np.tile(y, (count, 1)), len(y)))
    table = table.append_column("x0", fixed_size_list(candidates, n))
    return table.append_column("x", fixed_size_list(np.stack([r["x"] for r in rows]), n))


def merge(run_dir: Path, keys: list[PartKey]) -> int:
    import pyarrow as pa
    import pyarrow.parquet as pq

    tables = [pq.read_table(run_dir / "parts" / part_name(*k)) for k in keys]
    table = pa.concat_tables(tables).sort_by([("model_seed", "ascending"),
                                              ("instance", "ascending"),
                                              ("generator", "ascending"),
                                              ("refiner", "ascending"),
                                              ("sample", "ascending")])
    write_table_atomic(run_dir / RESULTS, table)
    return table.num_rows
