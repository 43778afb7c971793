"""Timing helper shared by the benchmark scripts (run as ``python benchmarks/NAME.py``, so this
directory is on sys.path)."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


def median_ms(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of ``fn`` in milliseconds over ``repeats`` calls, after one warm-up."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def ipopt_dataset_spec(problem_name: str, problems: int, starts: int, problems_per_shard: int):
    """The seeded dataset work (seed 0, IPOPT with its defaults) the throughput scripts time."""
    from bench.registry import create_problem, plugin_class
    from bench.running import data

    problem = create_problem(problem_name)
    refiner = plugin_class("refiner", "ipopt")()
    return data.GenerationSpec(
        problem=problem.name, problem_settings=problem.settings.model_dump(mode="json"),
        refiner=refiner.name, refiner_settings=refiner.settings.model_dump(mode="json"),
        seed=0, problems=problems, starts=starts, problems_per_shard=problems_per_shard)


def timed_generation(spec, settings) -> tuple[int, float, list[tuple[float, int]]]:
    """Make ``spec``'s dataset in a temporary directory on ``settings``' executor: (rows, wall
    seconds, progress marks as (seconds since start, solves done), the first before any)."""
    import shutil
    import tempfile
    from pathlib import Path

    from bench.running import data

    out = Path(tempfile.mkdtemp()) / "ds"
    marks: list[tuple[float, int]] = []
    try:
        start = time.perf_counter()
        meta = data.generate(spec, out, settings, on_progress=lambda done, total, _: marks.append(
            (time.perf_counter() - start, done)))
        wall = time.perf_counter() - start
    finally:
        shutil.rmtree(out.parent)
    return meta.rows, wall, marks
