"""Training datasets: locally optimal solutions of P_y from uniform random starts (Sec. 3.1).

A dataset is a directory: ``metadata.json`` (a :class:`DatasetMeta`) and parquet shards, each
holding every start of a contiguous range of problem instances, every row kept (failures
included, with their status) and a ``kept`` flag for rows the generators train on
(success, and final time within the optional cut-off). Every file is written atomically
(temporary file, then rename), so a killed run leaves only whole shards and ``--resume``
finishes the rest without losing or duplicating any.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from bench import seeds
from bench.errors import BenchError, ConfigError
from bench.io import write_atomic, write_table_atomic
from bench.running.columns import fixed_size_list, to_matrix
from bench.running.execution import ExecutionSettings, run_bounded, worker_objects
from bench.running.provenance import library_versions

FORMAT_VERSION = 1
METADATA = "metadata.json"


class GenerationSpec(BaseModel):
    """Everything that determines a dataset's rows; a resume must match it exactly."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    problem: str
    problem_settings: dict[str, Any]
    refiner: str
    refiner_settings: dict[str, Any]
    seed: int
    problems: int = Field(ge=1)
    starts: int = Field(ge=1)
    problems_per_shard: int = Field(ge=1)
    max_final_time: float | None = Field(
        None, description="Drop successful solutions with a final time above this "
        "(Problem.final_time; the two-car paper preset sets the authors' 12); dropped rows stay "
        "in the shards with kept = false."
    )


class DatasetMeta(BaseModel):
    """metadata.json of a dataset directory."""

    model_config = ConfigDict(extra="forbid")

    format_version: int = FORMAT_VERSION
    spec: GenerationSpec
    stream: str = "train"
    versions: dict[str, str]
    created: str
    complete: bool = False
    rows: int = 0
    kept: int = 0
    status_counts: dict[str, int] = Field(default_factory=dict)


# ---- the worker side ----------------------------------------------------------------------
def solve_shard(spec_json: str, first: int, last: int) -> dict[str, np.ndarray]:
    """Solve every start of instances first..last-1 of the training stream (a worker task)."""
    spec = GenerationSpec.model_validate_json(spec_json)
    problem, refiner = worker_objects(spec.problem, spec.problem_settings, spec.refiner,
                                      spec.refiner_settings)
    lower, upper = problem.bounds()
    indices = list(range(first, last))
    ys = seeds.params(problem, seeds.TRAIN, spec.seed, indices)
    rows: dict[str, list[Any]] = {key: [] for key in (
        "problem_index", "start", "y", "x", "status", "success", "kept", "objective",
        "violation", "solve_time_s", "iterations")}
    for index, y in zip(indices, ys, strict=True):
        for start in range(spec.starts):
            rng = np.random.default_rng(seeds.start_seed(seeds.TRAIN, spec.seed, index, start))
            result = refiner.refine(problem, y, rng.uniform(lower, upper))
            kept = result.success and (spec.max_final_time is None
                                       or problem.final_time(result.x) <= spec.max_final_time)
            for key, value in (("problem_index", index), ("start", start), ("y", y),
                               ("x", result.x), ("status", result.status),
                               ("success", result.success), ("kept", kept),
                               ("objective", result.objective),
                               ("violation", result.violation),
                               ("solve_time_s", result.solve_time_s),
                               ("iterations", result.iterations)):
                rows[key].append(value)
    return {key: np.asarray(value) for key, value in rows.items()}


def _to_table(columns: dict[str, np.ndarray]) -> Any:
    import pyarrow as pa

    return pa.table({key: fixed_size_list(value, value.shape[1]) if value.ndim == 2
                     else pa.array(value) for key, value in columns.items()})


# ---- the dataset directory ----------------------------------------------------------------
def shard_name(first: int, last: int) -> str:
    return f"shard-{first:06d}-{last:06d}.parquet"


def shard_ranges(spec: GenerationSpec) -> list[tuple[int, int]]:
    step = spec.problems_per_shard
    return [(i, min(i + step, spec.problems)) for i in range(0, spec.problems, step)]


def read_meta(path: Path) -> DatasetMeta:
    """The metadata of dataset ``path``; one clear error if it is missing or corrupt."""
    file = path / METADATA
    if not file.is_file():
        raise BenchError(f"{path} is not a trajbench dataset (no {METADATA})")
    try:
        return DatasetMeta.model_validate_json(file.read_text())
    except (ValidationError, ValueError) as err:
        raise BenchError(f"{file} is corrupt: {str(err).splitlines()[0]}") from None


@dataclass
class Progress:
    """Counts the progress bar shows."""

    solves: int = 0
    successes: int = 0


def prepare(spec: GenerationSpec, out: Path, resume: bool = False) -> DatasetMeta:
    """Check names, settings and the output directory; create it (or open it to resume)."""
    from bench.running.registry import create_problem, plugin_class

    problem = create_problem(spec.problem, spec.problem_settings)
    if spec.max_final_time is not None and problem.final_time(problem.bounds()[0]) is None:
        raise ConfigError(f"problem '{problem.name}' has no final time, so max_final_time "
                          "does not apply")
    refiner_cls = plugin_class("refiner", spec.refiner)
    refiner_cls(spec.refiner_settings or None)
    reason = refiner_cls.skip()
    if reason:
        raise BenchError(f"refiner '{spec.refiner}' is not installed: {reason}")
    return _open_directory(spec, out, resume)


def generate(spec: GenerationSpec, out: Path, execution: ExecutionSettings,
             resume: bool = False,
             on_progress: Callable[[int, int, Progress], None] | None = None,
             meta: DatasetMeta | None = None) -> DatasetMeta:
    """Make (or, with ``resume``, finish) the dataset ``spec`` in directory ``out``.

    ``meta`` is what :func:`prepare` returned, when the caller checked the directory first.
    """
    meta = meta or prepare(spec, out, resume)
    done = {p.name for p in out.glob("shard-*.parquet")}
    todo = [r for r in shard_ranges(spec) if shard_name(*r) not in done]
    total = spec.problems * spec.starts
    progress = Progress()
    already = total - sum((b - a) * spec.starts for a, b in todo)
    if on_progress:
        on_progress(already, total, progress)
    spec_json = spec.model_dump_json()

    def write_shard(shard: tuple[int, int], columns: dict[str, np.ndarray]) -> None:
        write_table_atomic(out / shard_name(*shard), _to_table(columns))
        progress.solves += len(columns["status"])
        progress.successes += int(columns["success"].sum())
        if on_progress:
            on_progress(already + progress.solves, total, progress)

    if todo:
        run_bounded(execution, todo, lambda shard: (solve_shard, (spec_json, *shard)),
                    write_shard)
    return _finish(meta, out)


def _open_directory(spec: GenerationSpec, out: Path, resume: bool) -> DatasetMeta:
    if (out / METADATA).exists():
        meta = read_meta(out)
        if not resume:
            raise BenchError(f"{out} already holds a dataset; pass --resume to finish it or "
                             "choose another --out")
        if meta.spec != spec:
            diff = [key for key in GenerationSpec.model_fields
                    if getattr(meta.spec, key) != getattr(spec, key)]
            raise BenchError(f"{out} was made with other settings ({', '.join(diff)} differ); "
                             "--resume needs exactly the same ones")
        return meta
    if out.exists() and any(out.iterdir()):
        raise BenchError(f"{out} exists and is not a trajbench dataset; choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    meta = DatasetMeta(spec=spec, versions=library_versions(),
                       created=datetime.now(timezone.utc).isoformat(timespec="seconds"))
    write_atomic(out / METADATA, meta.model_dump_json(indent=2).encode())
    return meta


def _finish(meta: DatasetMeta, out: Path) -> DatasetMeta:
    table = read_rows(out, meta)
    statuses = Counter(table["status"].to_pylist())
    meta.rows = table.num_rows
    meta.kept = int(sum(table["kept"].to_pylist()))
    meta.status_counts = dict(sorted(statuses.items()))
    meta.complete = {shard_name(*r) for r in shard_ranges(meta.spec)} <= {
        p.name for p in out.glob("shard-*.parquet")}
    write_atomic(out / METADATA, meta.model_dump_json(indent=2).encode())
    return meta


def read_rows(path: Path, meta: DatasetMeta | None = None) -> Any:
    """All rows of a dataset as one pyarrow Table, sorted by (problem_index, start)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    meta = meta or read_meta(path)
    tables = []
    for file in sorted(path.glob("shard-*.parquet")):
        try:
            tables.append(pq.read_table(file))
        except (OSError, pa.ArrowInvalid) as err:
            raise BenchError(f"shard {file} is corrupt: {err}") from None
    if not tables:
        raise BenchError(f"{path} has no shards yet")
    table = pa.concat_tables(tables)
    return table.sort_by([("problem_index", "ascending"), ("start", "ascending")])


@dataclass
class Dataset:
    """The kept rows of a dataset as arrays: what the generators train on."""

    meta: DatasetMeta
    x: np.ndarray  # (N, n)
    y: np.ndarray  # (N, k)
    problem_index: np.ndarray  # (N,)
    objective: np.ndarray  # (N,)
    solve_time_s: np.ndarray  # (N,)

    @property
    def fingerprint(self) -> str:
        """A content hash: a checkpoint records which data it was trained on."""
        import hashlib

        digest = hashlib.sha256()
        for array in (self.x, self.y, self.problem_index):
            digest.update(np.ascontiguousarray(array).tobytes())
        return digest.hexdigest()[:16]


def load_dataset(path: str | Path, problem: Any | None = None) -> Dataset:
    """The kept rows of dataset ``path``; refuses one made for another problem or dimension."""
    path = Path(path)
    meta = read_meta(path)
    if problem is not None:
        if meta.spec.problem != problem.name:
            raise BenchError(f"{path} holds a dataset of '{meta.spec.problem}', "
                             f"not '{problem.name}'")
        if problem.settings.model_dump(mode="json") != _settings_of(problem, meta):
            raise BenchError(f"{path} was made with other '{problem.name}' settings "
                             f"({meta.spec.problem_settings}); they must match")
    table = read_rows(path, meta)
    table = table.filter(table["kept"])
    if table.num_rows == 0:
        raise BenchError(f"{path} has no kept solutions")
    n = len(table["x"][0])
    k = len(table["y"][0])
    return Dataset(meta=meta, x=to_matrix(table["x"], n), y=to_matrix(table["y"], k),
                   problem_index=table["problem_index"].to_numpy(),
                   objective=table["objective"].to_numpy(),
                   solve_time_s=table["solve_time_s"].to_numpy())


def _settings_of(problem: Any, meta: DatasetMeta) -> dict[str, Any]:
    return type(problem.settings)(**meta.spec.problem_settings).model_dump(mode="json")


def summary(path: Path) -> dict[str, Any]:
    """What ``bench data info`` prints, from the files themselves."""
    meta = read_meta(path)
    table = read_rows(path, meta)
    status = Counter(table["status"].to_pylist())
    kept = table.filter(table["kept"])
    objective = kept["objective"].to_numpy() if kept.num_rows else np.array([math.nan])
    times = table["solve_time_s"].to_numpy()
    problems = len(set(table["problem_index"].to_pylist()))
    return {
        "path": str(path), "problem": meta.spec.problem, "refiner": meta.spec.refiner,
        "seed": meta.spec.seed, "complete": meta.complete,
        "problems": problems, "problems_planned": meta.spec.problems,
        "rows": table.num_rows, "rows_planned": meta.spec.problems * meta.spec.starts,
        "kept": kept.num_rows, "status_counts": dict(sorted(status.items())),
        "objective": _stats(objective), "solve_time_s": _stats(times),
        "versions": meta.versions,
    }


def _stats(values: Iterable[float]) -> dict[str, float]:
    v = np.asarray(list(values), dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"mean": math.nan, "std": math.nan, "min": math.nan, "p25": math.nan,
                "median": math.nan, "p75": math.nan, "max": math.nan}
    return {"mean": float(v.mean()), "std": float(v.std()), "min": float(v.min()),
            "p25": float(np.quantile(v, 0.25)), "median": float(np.median(v)),
            "p75": float(np.quantile(v, 0.75)), "max": float(v.max())}

