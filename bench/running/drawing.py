"""The draw stage of a run (:class:`bench.running.runner.Run`): each generator's K candidates
per held-out instance, sampled once, kept with the run as they are drawn (an interrupted draw
resumes where it stopped), and read back by :func:`bench.running.store.stored_candidates`."""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench import seeds
from bench.columns import to_matrix
from bench.errors import PluginError
from bench.generator import Generator
from bench.io import save_npy_atomic, write_atomic
from bench.problem import Problem
from bench.running import store
from bench.running.config import RunConfig

# while a generator draws, the instances drawn so far are kept at most this often: an
# interrupted draw (DDPM-500: about 4 min per model for 100 instances x 10 on 2 cores) resumes
# where it stopped
PARTIAL_EVERY_S = 30.0


@dataclass
class Drawing:
    """What the draw stage leaves for the refine stage: the instances' parameters, those that
    are not finite (with why), and every (model seed, generator)'s candidates."""

    y: np.ndarray
    bad_params: dict[int, str]
    drawn: dict[tuple[int, str], store.Drawn]


def candidates(run_dir: Path, problem: Problem, generator: Generator, y: np.ndarray,
                config: RunConfig, model_seed: int, name: str, keys: list[store.PartKey],
                warn: Callable[[str], None],
                on_drawn: Callable[[int], None] | None = None,
                bad_params: dict[int, str] | None = None) -> store.Drawn:
    """K candidates per instance, sampled once and kept with the run (read back by
    :func:`store.stored_candidates`). An instance where the generator fails (raises, or returns
    the wrong shape or type: ``Generator.sample`` checks) has NaN candidates and its failure
    kept beside them, so its rows say what went wrong and the run goes on.
    ``on_drawn(n)``: n more instances have their candidates (drawn, or read back from an
    interrupted draw). ``bad_params``: instances whose parameters are not finite, which the
    generator is not asked for (NaN candidates, no failure of its own)."""
    file, time_file = store.candidate_file(run_dir, model_seed, name), store.time_file(run_dir,
                                                                              model_seed, name)
    failure_file = store.failure_file(run_dir, model_seed, name)
    out = np.empty((config.problems, config.per_problem, problem.n))
    seconds = np.empty(config.problems)
    partial = store.partial_file(run_dir, model_seed, name)
    first, failures = store.read_partial(partial, out, seconds)
    if on_drawn and first:
        on_drawn(first)
    # Set-up is not sampling: a generator loads its model (and imports) here, untimed, so the
    # first instance's time is comparable with the others'. Whether it is ready was asked
    # in plan.ready_generators (a broken one skipped or refused there): this is the warm-up.
    with contextlib.suppress(Exception):
        generator.ready(problem)
    kept = time.perf_counter()
    for i in range(first, config.problems):
        # one seed per (instance, generator, seed): any instance's candidates can be redrawn
        seed = seeds.derived_seed(i, name, config.seed, model_seed)
        started = time.perf_counter()
        try:
            if bad_params and i in bad_params:
                out[i] = np.nan  # not the generator's to draw (the rows say why)
            else:
                out[i] = generator.sample(problem, y[i:i + 1], config.per_problem, seed)[0]
        except PluginError as err:
            out[i] = np.nan
            failures[i] = str(err)
        now = time.perf_counter()
        seconds[i] = 0.0 if bad_params and i in bad_params else now - started
        if on_drawn:
            on_drawn(1)
        if now - kept > PARTIAL_EVERY_S and i + 1 < config.problems:
            store.write_partial(partial, out[:i + 1], seconds[:i + 1], failures)
            kept = time.perf_counter()
    drop_parts_drawn_otherwise(run_dir, model_seed, name, out, keys, warn)
    save_npy_atomic(time_file, seconds)
    write_atomic(failure_file, json.dumps({str(i): m for i, m in failures.items()}).encode())
    save_npy_atomic(file, out)
    partial.unlink(missing_ok=True)
    return store.Drawn(out, seconds, failures)


def drop_parts_drawn_otherwise(run_dir: Path, model_seed: int, name: str, x: np.ndarray,
                                keys: list[store.PartKey], warn: Callable[[str], None]) -> None:
    """Candidates drawn again on a resume: finished parts whose starts are not the new
    candidates (a generator that does not draw the same twice) are refined again."""
    import pyarrow.parquet as pq

    for key in keys:
        file = run_dir / "parts" / store.part_name(*key)
        if key[:2] != (model_seed, name) or not file.exists():
            continue
        x0 = to_matrix(pq.read_table(file, columns=["x0"])["x0"], x.shape[2])
        if not np.array_equal(x0, x[key[3]], equal_nan=True):
            warn(f"{file.name} was refined from other candidates than those drawn again; "
                 "refining it again")
            file.unlink()


