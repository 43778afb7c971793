"""The benchmark run: generators x refiners on held-out problems, one row per sample.

``bench run`` draws M held-out instances (the test seed stream), samples K candidates per
instance from each generator, refines each with each refiner (``none`` always included, so
the raw candidates go through the same path), and writes one row per
(model seed, instance, generator, refiner, sample) to ``results/<run-id>/results.parquet``
with a manifest. Work is written in parts as it finishes (atomically), so a killed run
resumes with ``--resume RUN`` without redoing finished parts. Every table, leaderboard and
plot is derived from the rows (:mod:`bench.tables`).
"""

from __future__ import annotations

import json
import math
import os
import platform
import signal
import subprocess
import threading
import time
import zlib
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, wait
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from bench import seeds
from bench.data import library_versions
from bench.errors import BenchError, ConfigError
from bench.execution import ExecutionSettings, executor, worker_objects
from bench.io import save_npy_atomic, write_atomic, write_table_atomic
from bench.problem import validation_message

MANIFEST = "manifest.json"
RESULTS = "results.parquet"


class RunConfig(BaseModel):
    """Everything a run needs; a TOML/YAML config file holds the same fields."""

    model_config = ConfigDict(extra="forbid")

    problem: str
    problem_settings: dict[str, Any] = Field(default_factory=dict)
    generators: list[str] | None = Field(
        None, description="None: every registered generator that is ready.")
    generator_settings: dict[str, dict[str, Any]] = Field(default_factory=dict)
    refiners: list[str] = Field(default_factory=lambda: ["none", "ipopt"])
    refiner_settings: dict[str, dict[str, Any]] = Field(default_factory=dict)
    problems: int = Field(10, ge=1, description="Held-out instances M.")
    per_problem: int = Field(10, ge=1, description="Candidates K per instance and generator.")
    seed: int = Field(0, description="Seed of the held-out stream and of sampling.")
    seeds: list[int] | None = Field(
        None, description="Model seeds: one trained model per seed (a generator's checkpoint "
        "setting may contain '{seed}'); confidence intervals then run across models.")
    time_limit_grace_s: float = Field(
        5.0, ge=0.0, description="A refine call running this long past its refiner's own "
        "time limit is stopped and recorded as time_limit.")
    out: str = Field("results", description="Folder that holds one folder per run.")
    run_id: str | None = None

    @field_validator("refiners")
    @classmethod
    def _none_first(cls, value: list[str]) -> list[str]:
        return ["none"] + [r for r in dict.fromkeys(value) if r != "none"]

    @property
    def model_seeds(self) -> list[int]:
        return self.seeds if self.seeds else [self.seed]


class Manifest(BaseModel):
    """manifest.json of a run."""

    config: RunConfig
    run_id: str
    command: str
    generators: list[str]
    skipped_generators: dict[str, str]
    versions: dict[str, str]
    machine: dict[str, str]
    git_commit: str
    started: str
    finished: str | None = None
    rows: int = 0
    wall_s: float = 0.0


def derived_seed(*parts: int | str) -> int:
    """A 63-bit seed from (instance, generator, refiner, sample, seed, ...), stable across runs."""
    words = [p if isinstance(p, int) else zlib.crc32(p.encode()) for p in parts]
    return int(np.random.SeedSequence(words).generate_state(2, np.uint32).view(np.uint64)[0]
               >> np.uint64(1))


def machine_info() -> dict[str, str]:
    info = {"platform": platform.platform(), "processor": platform.processor() or "",
            "cpus": str(os.cpu_count())}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu"] = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        import torch

        info["gpu"] = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none"
    except Exception:  # torch without a working CUDA runtime
        info["gpu"] = "none"
    return info


def git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).resolve().parent, timeout=5, check=False)
        dirty = subprocess.run(["git", "status", "--porcelain"], capture_output=True, text=True,
                               cwd=Path(__file__).resolve().parent, timeout=5, check=False)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    commit = out.stdout.strip() or "unknown"
    return commit + ("+dirty" if dirty.stdout.strip() else "")


def load_config_file(path: str) -> dict[str, Any]:
    """A TOML or YAML config file as a dict (validated later by RunConfig)."""
    file = Path(path)
    if not file.is_file():
        raise ConfigError(f"config file {path} does not exist")
    text = file.read_text()
    try:
        if file.suffix == ".toml":
            import tomllib

            return tomllib.loads(text)
        if file.suffix in (".yaml", ".yml"):
            try:
                import yaml
            except ModuleNotFoundError:
                raise ConfigError("YAML configs need PyYAML: pip install pyyaml") from None
            loaded = yaml.safe_load(text)
            if not isinstance(loaded, dict):
                raise ConfigError(f"{path}: expected a mapping at the top level")
            return loaded
    except ConfigError:
        raise
    except Exception as err:  # tomllib.TOMLDecodeError, yaml.YAMLError
        raise ConfigError(f"{path}: {str(err).splitlines()[0]}") from None
    raise ConfigError(f"{path}: config files are .toml or .yaml")


def make_config(values: dict[str, Any]) -> RunConfig:
    try:
        return RunConfig(**values)
    except ValidationError as err:
        raise ConfigError(f"invalid run config: {validation_message(err)}") from None


# ---- the worker side ----------------------------------------------------------------------
class _RefineTimeout(Exception):
    pass


@contextmanager
def _deadline(seconds: float) -> Iterator[None]:
    """Interrupt the block after ``seconds`` where signals can (a process's main thread)."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal,
                                                                                  "setitimer"):
        yield
        return

    def _raise(signum: int, frame: Any) -> None:
        raise _RefineTimeout()

    previous = signal.signal(signal.SIGALRM, _raise)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def refine_part(job: dict[str, Any], y: np.ndarray, candidates: np.ndarray) -> dict[str, Any]:
    """Refine the K candidates of one (model seed, instance, generator, refiner): a task."""
    problem, refiner = worker_objects(job["problem"], job["problem_settings"], job["refiner"],
                                      job["refiner_settings"])
    limit = float(getattr(refiner.settings, "time_limit_s", math.inf)) + job["grace"]
    v_before = problem.violation(np.asarray(candidates, float), y)
    rows: list[dict[str, Any]] = []
    for sample, x0 in enumerate(candidates):
        start = time.perf_counter()
        try:
            with _deadline(limit):
                result = refiner.refine(problem, y, x0)
            elapsed = time.perf_counter() - start
            row = {"status": result.status, "success": result.success,
                   "message": result.message, "solve_time_s": result.solve_time_s,
                   "setup_time_s": result.setup_time_s, "iterations": result.iterations,
                   "objective": result.objective, "v_after": result.violation,
                   "x": np.asarray(result.x, float)}
            if elapsed > limit:  # where no signal could stop it (threads), judge afterwards
                row.update(status="time_limit", success=False,
                           message=f"refine call took {elapsed:.1f} s, past the limit")
        except _RefineTimeout:
            row = _failure("time_limit", f"refine call stopped after {limit:.1f} s", x0,
                           time.perf_counter() - start)
        except Exception as err:  # a plugin's bug becomes a row, the run goes on
            row = _failure("error", f"{type(err).__name__}: {err}", x0,
                           time.perf_counter() - start)
        if row["x"].shape != x0.shape:
            row.update(_failure("error", "refiner returned x of the wrong shape", x0, 0.0))
        row.update(sample=sample, v_before=float(v_before[sample]),
                   row_seed=derived_seed(job["instance"], job["generator"], job["refiner"],
                                         sample, job["seed"], job["model_seed"]))
        rows.append(row)
    return {"rows": rows}


def _failure(status: str, message: str, x0: np.ndarray, elapsed: float) -> dict[str, Any]:
    return {"status": status, "success": False, "message": message, "solve_time_s": elapsed,
            "setup_time_s": 0.0, "iterations": 0, "objective": math.nan, "v_after": math.inf,
            "x": np.full_like(np.asarray(x0, float), np.nan)}


# ---- the main side ----------------------------------------------------------------------
def _part_name(model_seed: int, generator: str, refiner: str, instance: int) -> str:
    return f"part-s{model_seed}-{generator}-{refiner}-{instance:05d}.parquet"


def _candidate_file(run_dir: Path, model_seed: int, generator: str) -> Path:
    return run_dir / "candidates" / f"s{model_seed}-{generator}.npy"


def _generators(config: RunConfig, problem: Any) -> tuple[dict[str, list[Any]], dict[str, str]]:
    """Generator objects per name (one per model seed) and the reasons for those skipped."""
    from bench.registry import load, names

    explicit = config.generators is not None
    wanted = config.generators if explicit else names("generator")
    ready: dict[str, list[Any]] = {}
    skipped: dict[str, str] = {}
    for name in wanted:
        cls = load("generator", name)
        per_seed = []
        for model_seed in config.model_seeds:
            settings = dict(config.generator_settings.get(name, {}))
            if isinstance(settings.get("checkpoint"), str):
                settings["checkpoint"] = settings["checkpoint"].replace("{seed}", str(model_seed))
            generator = cls(settings or None)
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
    from bench.registry import load

    settings = {}
    for name in config.refiners:
        refiner = load("refiner", name)(config.refiner_settings.get(name) or None)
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
    from bench.registry import create_problem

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
    candidates = {(ms, name): _candidates(run_dir, problem, gen, y, config, ms, name)
                  for name, per_seed in generators.items()
                  for ms, gen in zip(config.model_seeds, per_seed, strict=True)}
    jobs = [(ms, name, refiner, i) for (ms, name) in candidates for refiner in config.refiners
            for i in range(config.problems)]
    todo = [j for j in jobs if not (run_dir / "parts" / _part_name(*j)).exists()]
    total = len(jobs) * config.per_problem
    done = (len(jobs) - len(todo)) * config.per_problem
    if on_progress:
        on_progress(done, total)
    if todo:
        with executor(execution) as ex:
            pending: dict[Future, tuple[int, str, str, int]] = {}
            queue = list(todo)
            limit = 2 * max(execution.workers, execution.dask_local or 0, 2)
            while queue or pending:
                while queue and len(pending) < limit:
                    ms, name, refiner, i = queue.pop(0)
                    job = {"problem": problem.name,
                           "problem_settings": problem.settings.model_dump(mode="json"),
                           "refiner": refiner, "refiner_settings": refiner_settings[refiner],
                           "grace": config.time_limit_grace_s, "instance": i,
                           "generator": name, "seed": config.seed, "model_seed": ms}
                    future = ex.submit(refine_part, job, y[i], candidates[ms, name][i])
                    pending[future] = (ms, name, refiner, i)
                finished, _ = wait(list(pending), return_when=FIRST_COMPLETED)
                for future in finished:
                    key = pending.pop(future)
                    table = _part_table(run_dir.name, problem.name, key, y[key[3]],
                                        candidates[key[0], key[1]][key[3]],
                                        future.result()["rows"])
                    write_table_atomic(run_dir / "parts" / _part_name(*key), table)
                    done += config.per_problem
                    if on_progress:
                        on_progress(done, total)
    rows = _merge(run_dir, jobs)
    manifest.finished = datetime.now(timezone.utc).isoformat(timespec="seconds")
    manifest.rows = rows
    manifest.wall_s = manifest.wall_s + (time.perf_counter() - started)
    write_atomic(run_dir / MANIFEST, manifest.model_dump_json(indent=2).encode())
    return run_dir


def _candidates(run_dir: Path, problem: Any, generator: Any, y: np.ndarray, config: RunConfig,
                model_seed: int, name: str) -> np.ndarray:
    """K candidates per instance, (M, K, n); sampled once and kept with the run."""
    file = _candidate_file(run_dir, model_seed, name)
    if file.exists():
        stored = np.load(file, allow_pickle=False)
        if stored.shape == (config.problems, config.per_problem, problem.n):
            return stored
    out = np.empty((config.problems, config.per_problem, problem.n))
    for i in range(config.problems):
        # one seed per (instance, generator, seed): any instance's candidates can be redrawn
        seed = derived_seed(i, name, config.seed, model_seed)
        sample = np.asarray(generator.sample(problem, y[i:i + 1], config.per_problem, seed),
                            dtype=float)
        if sample.shape != (1, config.per_problem, problem.n):
            raise BenchError(f"generator '{name}' returned shape {sample.shape}, expected "
                             f"(1, {config.per_problem}, {problem.n})")
        out[i] = sample[0]
    save_npy_atomic(file, out)
    return out


def _part_table(run_id: str, problem: str, key: tuple[int, str, str, int], y: np.ndarray,
                candidates: np.ndarray, rows: list[dict[str, Any]]) -> Any:
    import pyarrow as pa

    model_seed, generator, refiner, instance = key
    n = candidates.shape[1]
    count = len(rows)

    def fixed(values: np.ndarray, width: int) -> Any:
        flat = pa.array(np.asarray(values, float).reshape(-1))
        return pa.FixedSizeListArray.from_arrays(flat, width)

    columns = {
        "run_id": [run_id] * count, "problem": [problem] * count,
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
    }
    table = pa.table(columns)
    table = table.append_column("y", fixed(np.tile(y, (count, 1)), len(y)))
    table = table.append_column("x0", fixed(candidates, n))
    return table.append_column("x", fixed(np.stack([r["x"] for r in rows]), n))


def _merge(run_dir: Path, jobs: list[tuple[int, str, str, int]]) -> int:
    import pyarrow as pa
    import pyarrow.parquet as pq

    tables = [pq.read_table(run_dir / "parts" / _part_name(*j)) for j in jobs]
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


def config_json(config: RunConfig) -> str:
    return json.dumps(config.model_dump(mode="json"), indent=2)
