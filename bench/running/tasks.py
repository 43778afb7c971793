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

from bench.refiner import failure_row, result_row
from bench.running.execution import worker_objects
from bench.running.supervision import SETUP, Skip, watched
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
    if (threading.current_thread() is not threading.main_thread()
            or not hasattr(signal, "setitimer") or not math.isfinite(seconds)):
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


# A worker's set-up for a task (imports, building the solver) may take this long before the
# parent treats it as hung (bench.running.supervision).
SETUP_LIMIT_S = 600.0


def call_limit(refiner: Any, grace: float) -> float:
    """Seconds one refine call may take: the refiner's own time limit plus ``grace``."""
    return float(getattr(refiner.settings, "time_limit_s", math.inf)) + grace


def guarded_refine(refiner: Any, problem: Any, y: np.ndarray, x0: np.ndarray, limit: float,
                   label: str, skip: Skip) -> dict[str, Any]:
    """One refine call as a row's fields: the refiner's result, or ``time_limit`` when it
    ran past ``limit`` (stopped by an alarm where one can fire, else judged afterwards; the
    parent stops what answers neither), or ``error`` with the exception a plugin raised. A
    unit in ``skip`` (one a lost worker was running) is not run again."""
    if label in skip:
        status, message = skip[label]
        return failure_row(status, message, x0, 0.0)
    start = time.perf_counter()
    try:
        with watched(label, limit), _deadline(limit):
            result = refiner.refine(problem, y, x0)
        elapsed = time.perf_counter() - start
        row = result_row(result)
        if elapsed > limit:  # where no signal could stop it (threads), judge afterwards
            row.update(status="time_limit", success=False,
                       message=f"refine call took {elapsed:.1f} s, past the limit")
    except _RefineTimeout:
        row = failure_row("time_limit", f"refine call stopped after {limit:.1f} s", x0,
                       time.perf_counter() - start)
    except (Exception, SystemExit) as err:  # a plugin's bug becomes a row, the run goes on
        row = failure_row("error", f"{type(err).__name__}: {err}", x0,
                       time.perf_counter() - start)
    if row["x"].shape != x0.shape:
        row.update(failure_row("error", "refiner returned x of the wrong shape", x0, 0.0))
    return row


def set_up(skip: Skip, build: Any) -> tuple[Any, str | None]:
    """``build()`` (the worker's problem and refiner) as the task's watched set-up: its
    result and None, or None and why it failed (then every unit of the task is that
    failure)."""
    if SETUP in skip:
        return None, skip[SETUP][1]
    try:
        with watched(SETUP, SETUP_LIMIT_S):
            return build(), None
    except (Exception, SystemExit) as err:  # a plugin that cannot build: every row says so
        return None, f"set-up failed: {type(err).__name__}: {err}"


def refine_part(job: RefineJob, y: np.ndarray, candidates: np.ndarray,
                skip: Skip | None = None) -> dict[str, Any]:
    """Refine the K candidates of one (model seed, instance, generator, refiner): a task.
    ``skip``: units not to run again (see :mod:`bench.running.supervision`)."""
    skip = skip or {}
    built, failed = set_up(skip, lambda: worker_objects(
        job.problem, job.problem_settings, job.refiner, job.refiner_settings))
    rows: list[dict[str, Any]] = []
    for sample, x0 in enumerate(candidates):
        x0 = np.asarray(x0, float)
        if built is None:
            status = skip[SETUP][0] if SETUP in skip else "error"
            row = failure_row(status, str(failed), x0, 0.0)
        else:
            problem, refiner = built
            row = guarded_refine(refiner, problem, y, x0, call_limit(refiner, job.grace),
                                 str(sample), skip)
        row.update(sample=sample,
                   row_seed=derived_seed(job.instance, job.generator, job.refiner,
                                         sample, job.seed, job.model_seed))
        rows.append(row)
    return {"rows": rows}


def failed_part(job: RefineJob, candidates: np.ndarray, message: str) -> dict[str, Any]:
    """The rows of a part that could not be refined at all (its generator failed on the
    instance): every sample an ``error`` row with ``message``."""
    rows = []
    for sample, x0 in enumerate(candidates):
        row = failure_row("error", message, x0, 0.0)
        row.update(sample=sample, row_seed=derived_seed(job.instance, job.generator,
                                                        job.refiner, sample, job.seed,
                                                        job.model_seed))
        rows.append(row)
    return {"rows": rows}
