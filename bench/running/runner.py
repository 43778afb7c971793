"""The benchmark run: generators x refiners on held-out problems, one row per sample.

``bench run`` draws M held-out instances (the test seed stream), samples K candidates per
instance from each generator, refines each with each refiner (the identity refiner always
included, so the raw candidates go through the same path), and writes one row per
(model seed, instance, generator, refiner, sample) to ``results/<run-id>/results.parquet``
with a manifest. Work is written in parts as it finishes (atomically), so a killed run
resumes with ``--resume RUN`` without redoing finished parts. Every table, leaderboard and
plot is derived from the rows (:mod:`bench.reporting`).

Besides the refiner's outcome, each row carries what the candidate cost to draw
(``sample_time_s``: the generator's wall time for its instance over K) and its violation before
refinement per constraint family (``v_before:FAMILY``, summing to ``v_before``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from bench import seeds
from bench.errors import BenchError
from bench.generator import Generator
from bench.io import save_npy_atomic, write_atomic, write_table_atomic
from bench.problem import Problem
from bench.running.columns import fixed_size_list
from bench.running.config import MANIFEST, RESULTS, Manifest, RunConfig, run_refiners
from bench.running.execution import ExecutionSettings, run_bounded
from bench.running.provenance import git_commit, library_versions, machine_info
from bench.running.tasks import RefineJob, refine_part

PartKey = tuple[int, str, str, int]  # (model seed, generator, refiner, instance)


def _part_name(model_seed: int, generator: str, refiner: str, instance: int) -> str:
    return f"part-s{model_seed}-{generator}-{refiner}-{instance:05d}.parquet"


def _candidate_file(run_dir: Path, model_seed: int, generator: str) -> Path:
    return run_dir / "candidates" / f"s{model_seed}-{generator}.npy"


def _time_file(run_dir: Path, model_seed: int, generator: str) -> Path:
    return run_dir / "candidates" / f"s{model_seed}-{generator}-seconds.npy"


def _generators(config: RunConfig,
                problem: Problem) -> tuple[dict[str, list[Generator]], dict[str, str]]:
    """Generator objects per name (one per model seed) and the reasons for those skipped."""
    from bench.running.registry import names, plugin_class

    explicit = config.generators is not None
    wanted = config.generators if explicit else names("generator")
    ready: dict[str, list[Generator]] = {}
    skipped: dict[str, str] = {}
    for name in wanted:
        configured = plugin_class("generator", name)(config.generator_settings.get(name) or None)
        per_seed = []
        # a generator without models (per_model_seed False) runs for the first seed only
        model_seeds = config.model_seeds if configured.per_model_seed else config.model_seeds[:1]
        for model_seed in model_seeds:
            generator = configured.for_model_seed(model_seed)
            reason = generator.ready(problem)
            if reason:
                if explicit:
                    raise BenchError(f"generator '{name}' is not ready: {reason}")
                skipped[name] = reason
                break
            per_seed.append(generator)
        if name not in skipped:
            ready[name] = per_seed
    if not ready:
        raise BenchError("no generator is ready: " + "; ".join(f"{k}: {v}"
                                                               for k, v in skipped.items()))
    return ready, skipped


def _check_refiners(config: RunConfig) -> dict[str, dict[str, Any]]:
    from bench.running.registry import plugin_class

    settings = {}
    for name in config.refiners or []:
        refiner = plugin_class("refiner", name)(config.refiner_settings.get(name) or None)
        reason = refiner.skip()
        if reason:
            raise BenchError(f"refiner '{name}' is not installed: {reason}")
        settings[name] = refiner.settings.model_dump(mode="json")
    return settings


def run(config: RunConfig, execution: ExecutionSettings, command: str = "",
        resume_dir: Path | None = None,
        on_progress: Callable[[int, int], None] | None = None,
        on_start: Callable[[Manifest, Path], None] | None = None) -> Path:
    """Run (or resume) the benchmark; returns the run directory."""
    from bench.running.registry import create_problem

    config = config.model_copy(update={"refiners": run_refiners(config.refiners)})
    problem = create_problem(config.problem, config.problem_settings)
    refiner_settings = _check_refiners(config)
    generators, skipped = _generators(config, problem)
    if resume_dir is not None:
        run_dir = resume_dir
        manifest = Manifest.model_validate_json((run_dir / MANIFEST).read_text())
    else:
        run_id = config.run_id or (datetime.now().strftime("%Y%m%d-%H%M%S")
                                   + f"-{problem.name}")
        run_dir = Path(config.out) / run_id
        if run_dir.exists():
            raise BenchError(f"run folder {run_dir} exists; pass --resume {run_dir} or "
                             "another --run-id")
        (run_dir / "parts").mkdir(parents=True)
        (run_dir / "candidates").mkdir()
        manifest = Manifest(config=config, run_id=run_id, command=command,
                            generators=list(generators), skipped_generators=skipped,
                            versions=library_versions(), machine=machine_info(),
                            git_commit=git_commit(),
                            started=datetime.now(timezone.utc).isoformat(timespec="seconds"))
        write_atomic(run_dir / MANIFEST, manifest.model_dump_json(indent=2).encode())
    if on_start:
        on_start(manifest, run_dir)
    started = time.perf_counter()
    y = seeds.held_out_params(problem, config.seed, config.problems)
    drawn = {(ms, name): _candidates(run_dir, problem, gen, y, config, ms, name)
             for name, per_seed in generators.items()
             for ms, gen in zip(config.model_seeds, per_seed, strict=False)}
    candidates = {key: x for key, (x, _) in drawn.items()}
    sample_seconds = {key: seconds for key, (_, seconds) in drawn.items()}
    keys: list[PartKey] = [(ms, name, refiner, i) for (ms, name) in candidates
                           for refiner in config.refiners or [] for i in range(config.problems)]
    todo = [k for k in keys if not (run_dir / "parts" / _part_name(*k)).exists()]
    total = len(keys) * config.per_problem
    done = (len(keys) - len(todo)) * config.per_problem
    if on_progress:
        on_progress(done, total)
    problem_settings = problem.settings.model_dump(mode="json")

    def task(key: PartKey) -> tuple[Callable[..., dict[str, Any]], tuple[Any, ...]]:
        ms, name, refiner, i = key
        job = RefineJob(problem=problem.name, problem_settings=problem_settings,
                        refiner=refiner, refiner_settings=refiner_settings[refiner],
                        grace=config.time_limit_grace_s, instance=i, generator=name,
                        seed=config.seed, model_seed=ms)
        return refine_part, (job, y[i], candidates[ms, name][i])

    def write_part(key: PartKey, result: dict[str, Any]) -> None:
        nonlocal done
        ms, name, _, i = key
        table = _part_table(run_dir.name, problem, key, y[i], candidates[ms, name][i],
                            result["rows"], sample_seconds[ms, name][i] / config.per_problem)
        write_table_atomic(run_dir / "parts" / _part_name(*key), table)
        done += config.per_problem
        if on_progress:
            on_progress(done, total)

    if todo:
        run_bounded(execution, todo, task, write_part)
    rows = _merge(run_dir, keys)
    manifest.finished = datetime.now(timezone.utc).isoformat(timespec="seconds")
    manifest.rows = rows
    manifest.wall_s = manifest.wall_s + (time.perf_counter() - started)
    write_atomic(run_dir / MANIFEST, manifest.model_dump_json(indent=2).encode())
    return run_dir


def _candidates(run_dir: Path, problem: Problem, generator: Generator, y: np.ndarray,
                config: RunConfig, model_seed: int,
                name: str) -> tuple[np.ndarray, np.ndarray]:
    """K candidates per instance, (M, K, n), and the seconds each instance's K took, (M,);
    sampled once and kept with the run (a run from before the timing was kept has NaN).

    ``Generator.sample`` checks the shape of what a plugin returns."""
    file, time_file = _candidate_file(run_dir, model_seed, name), _time_file(run_dir,
                                                                              model_seed, name)
    if file.exists():
        stored = np.load(file, allow_pickle=False)
        if stored.shape == (config.problems, config.per_problem, problem.n):
            seconds = (np.load(time_file, allow_pickle=False) if time_file.exists()
                       else np.full(config.problems, np.nan))
            return stored, seconds
    out = np.empty((config.problems, config.per_problem, problem.n))
    seconds = np.empty(config.problems)
    # Set-up is not sampling: a generator loads its model (and imports) here, untimed, so the
    # first instance's time is comparable with the others'.
    generator.ready(problem)
    for i in range(config.problems):
        # one seed per (instance, generator, seed): any instance's candidates can be redrawn
        seed = seeds.derived_seed(i, name, config.seed, model_seed)
        started = time.perf_counter()
        out[i] = generator.sample(problem, y[i:i + 1], config.per_problem, seed)[0]
        seconds[i] = time.perf_counter() - started
    save_npy_atomic(time_file, seconds)
    save_npy_atomic(file, out)
    return out, seconds


def _part_table(run_id: str, problem: Problem, key: PartKey, y: np.ndarray,
                candidates: np.ndarray, rows: list[dict[str, Any]],
                sample_time_s: float) -> Any:
    import pyarrow as pa

    model_seed, generator, refiner, instance = key
    n = candidates.shape[1]
    count = len(rows)
    families = problem.violation_by_family(candidates, np.tile(y, (count, 1)))
    columns = {
        "run_id": [run_id] * count, "problem": [problem.name] * count,
        "model_seed": [model_seed] * count, "instance": [instance] * count,
        "generator": [generator] * count, "refiner": [refiner] * count,
        "sample": [r["sample"] for r in rows], "row_seed": [r["row_seed"] for r in rows],
        "v_before": [r["v_before"] for r in rows],
        "status": [r["status"] for r in rows], "success": [bool(r["success"]) for r in rows],
        "message": [str(r["message"]) for r in rows],
        "solve_time_s": [float(r["solve_time_s"]) for r in rows],
        "setup_time_s": [float(r["setup_time_s"]) for r in rows],
        "iterations": [int(r["iterations"]) for r in rows],
        "objective": [float(r["objective"]) for r in rows],
        "v_after": [float(r["v_after"]) for r in rows],
        "sample_time_s": [float(sample_time_s)] * count,
        **{f"v_before:{family}": values.astype(float) for family, values in families.items()},
    }
    table = pa.table(columns)
    table = table.append_column("y", fixed_size_list(np.tile(y, (count, 1)), len(y)))
    table = table.append_column("x0", fixed_size_list(candidates, n))
    return table.append_column("x", fixed_size_list(np.stack([r["x"] for r in rows]), n))


def _merge(run_dir: Path, keys: list[PartKey]) -> int:
    import pyarrow as pa
    import pyarrow.parquet as pq

    tables = [pq.read_table(run_dir / "parts" / _part_name(*k)) for k in keys]
    table = pa.concat_tables(tables).sort_by([("model_seed", "ascending"),
                                              ("instance", "ascending"),
                                              ("generator", "ascending"),
                                              ("refiner", "ascending"),
                                              ("sample", "ascending")])
    write_table_atomic(run_dir / RESULTS, table)
    return table.num_rows


def read_results(run_dir: Path) -> tuple[Manifest, Any]:
    """(manifest, rows) of a finished run; one clear error otherwise."""
    import pyarrow.parquet as pq

    if not (run_dir / MANIFEST).is_file():
        raise BenchError(f"{run_dir} is not a benchmark run (no {MANIFEST})")
    try:
        manifest = Manifest.model_validate_json((run_dir / MANIFEST).read_text())
    except (ValidationError, ValueError) as err:
        raise BenchError(f"{run_dir / MANIFEST} is corrupt: {str(err).splitlines()[0]}") from None
    if not (run_dir / RESULTS).is_file():
        raise BenchError(f"{run_dir} has not finished; resume it with --resume {run_dir}")
    try:
        return manifest, pq.read_table(run_dir / RESULTS)
    except Exception as err:  # pyarrow raises several kinds on a damaged file
        raise BenchError(f"{run_dir / RESULTS} is corrupt: {err}") from None
