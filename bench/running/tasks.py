"""The worker side of a benchmark run: one task refines the K candidates of one
(model seed, instance, generator, refiner), and every outcome, a plugin's crash included,
becomes a row."""

from __future__ import annotations

import math
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.running.execution import worker_objects
from bench.seeds import derived_seed


@dataclass(frozen=True)
class RefineJob:
    """What a worker needs to refine one part of a run (sent to it, so plain data only)."""

    problem: str
    problem_settings: dict[str, Any]
    refiner: str
    refiner_settings: dict[str, Any]
    grace: float  # seconds past the refiner's own time limit before a call is stopped
    instance: int
    generator: str
    seed: int
    model_seed: int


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


def refine_part(job: RefineJob, y: np.ndarray, candidates: np.ndarray) -> dict[str, Any]:
    """Refine the K candidates of one (model seed, instance, generator, refiner): a task."""
    problem, refiner = worker_objects(job.problem, job.problem_settings, job.refiner,
                                      job.refiner_settings)
    limit = float(getattr(refiner.settings, "time_limit_s", math.inf)) + job.grace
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
                   row_seed=derived_seed(job.instance, job.generator, job.refiner,
                                         sample, job.seed, job.model_seed))
        rows.append(row)
    return {"rows": rows}


def _failure(status: str, message: str, x0: np.ndarray, elapsed: float) -> dict[str, Any]:
    return {"status": status, "success": False, "message": message, "solve_time_s": elapsed,
            "setup_time_s": 0.0, "iterations": 0, "objective": math.nan, "v_after": math.inf,
            "x": np.full_like(np.asarray(x0, float), np.nan)}
