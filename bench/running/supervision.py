"""Tasks run under supervision: a worker that hangs or dies costs rows, not the run.

A task's unit of work (one refine call, one solve of a dataset) runs inside
:func:`watched`, which tells the parent, through a queue, which worker runs which unit and by
when it should end. The worker enforces that deadline itself where it can (SIGALRM in its main
thread, see :mod:`bench.running.tasks`); a plugin stuck in C code with its signals blocked
does not answer that, so the parent watches too. A unit still running ``margin`` seconds past
its deadline has its worker killed (SIGKILL); a worker that dies on its own (a segfault, an
``os._exit`` in a plugin, the OOM killer) is noticed when the pool breaks. Either way the pool
is replaced, every task that was in flight is submitted again, and the unit that was running
on the lost worker is handed to its task as ``skip``: the task records it as a failure
(``time_limit`` or ``error``, with the reason) instead of running it again.

The parent supervises local process pools. A Dask cluster's workers run tasks in threads
and cannot be watched this way; there the worker's own deadline check applies, after the fact.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

from bench.errors import BenchError
from bench.running.execution import (
    ExecutionSettings,
    executor,
    new_pool,
    pool_processes,
    stop_pool,
)

Key = TypeVar("Key")
Result = TypeVar("Result")
# What a task must not run again, by unit label: (status, message) of the row to record.
Skip = dict[str, tuple[str, str]]
SETUP = ""  # the label of a task's set-up (building the solver), before its first unit

# How long past its own deadline the parent lets a unit run before it kills the worker: the
# worker's alarm comes first; this covers a slow queue on a loaded machine.
MIN_MARGIN_S = 2.0
# A pool that breaks with no unit to blame (a worker dead at start-up, or between tasks) is
# replaced this many times before the run gives up.
MAX_UNEXPLAINED_BREAKS = 3
_POLL_S = 0.25

# ---- the worker side ------------------------------------------------------------------------
_HEARTBEATS: Any = None  # this worker's queue to the parent, when a supervisor set one
_TASK: int | None = None  # the supervised task this worker runs now


def attach(heartbeats: Any) -> None:
    """Called in a pool worker at start-up: report units on ``heartbeats``."""
    global _HEARTBEATS
    _HEARTBEATS = heartbeats


@contextlib.contextmanager
def watched(label: str, seconds: float) -> Iterator[None]:
    """Run the block as unit ``label`` of the current task, expected to end within
    ``seconds``; the supervising parent kills this worker if it has not ended
    ``seconds + margin`` after it began. Does nothing outside a supervised pool."""
    if _HEARTBEATS is None or _TASK is None:
        yield
        return
    _send(("start", _TASK, os.getpid(), label, float(seconds), time.time()))
    try:
        yield
    finally:
        _send(("end", _TASK, os.getpid(), label, 0.0, time.time()))


def _send(message: tuple[Any, ...]) -> None:
    with contextlib.suppress(Exception):  # a parent gone or a queue closed: nothing to tell
        _HEARTBEATS.put(message)


def _supervised_call(task_id: int, fn: Callable[..., Any], args: tuple[Any, ...]) -> Any:
    """A task as a pool worker runs it: ``fn(*args)`` with its units reported."""
    global _TASK
    _TASK = task_id
    try:
        return fn(*args)
    finally:
        _TASK = None


# ---- the parent side ------------------------------------------------------------------------
@dataclass
class _Unit:
    pid: int
    label: str
    seconds: float
    started: float


@dataclass
class _Submitted(Generic[Key]):
    key: Key
    task_id: int


@dataclass
class _State(Generic[Key]):
    """What the parent knows of the work: what is waiting, what is in flight, what runs."""

    queue: list[Key]
    skips: dict[Key, Skip] = field(default_factory=dict)
    running: dict[int, _Unit] = field(default_factory=dict)  # by task id
    finished: set[int] = field(default_factory=set)  # task ids whose result came
    next_id: int = 0


class Workers:
    """Where a command's tasks run, opened by :func:`open_workers`."""

    def __init__(self, settings: ExecutionSettings, dask_executor: Any = None) -> None:
        self.settings = settings
        self._dask = dask_executor

    def run(self, keys: Iterable[Key],
            task: Callable[[Key, Skip], tuple[Callable[..., Result], tuple[Any, ...]]],
            on_result: Callable[[Key, Result], None], margin: float = MIN_MARGIN_S) -> None:
        """Run ``fn(*args)`` for ``(fn, args) = task(key, skip)`` of every key and hand each
        result to ``on_result(key, result)`` as it finishes.

        A bounded number of tasks is kept in flight (twice the workers), so finished work is
        written early and a killed run loses at most what was in flight. ``skip`` holds the
        units of that key which must not run again (see the module docstring); it is empty
        unless a worker was lost. ``margin``: seconds past a unit's deadline before its
        worker is killed (at least MIN_MARGIN_S)."""
        if self._dask is not None:
            _run_plain(self._dask, list(keys), task, on_result,
                       2 * max(self.settings.dask_local or 0, 2))
            return
        _run_supervised(self.settings.workers, list(keys), task, on_result,
                        max(margin, MIN_MARGIN_S))


@contextlib.contextmanager
def open_workers(settings: ExecutionSettings) -> Iterator[Workers]:
    """Open where the tasks run: a Dask scheduler is reached (or a LocalCluster started)
    here, so a command that cannot reach one fails before it writes anything; a local pool
    starts its processes as tasks come, and is replaced when a worker is lost."""
    if settings.scheduler or settings.dask_local:
        with executor(settings) as ex:
            yield Workers(settings, ex)
        return
    yield Workers(settings)


def run_bounded(settings: ExecutionSettings, keys: Iterable[Key],
                task: Callable[[Key, Skip], tuple[Callable[..., Result], tuple[Any, ...]]],
                on_result: Callable[[Key, Result], None], margin: float = MIN_MARGIN_S) -> None:
    """:meth:`Workers.run` on workers opened for this call alone."""
    with open_workers(settings) as workers:
        workers.run(keys, task, on_result, margin)


def _in_submission_order(pending: dict[Future, Any], finished: set[Future]) -> list[Future]:
    """The futures of ``finished`` in the order they were submitted (``pending``'s): ``wait``
    returns a set, so two tasks that end within one poll were written in either order."""
    return [future for future in pending if future in finished]


def _run_plain(ex: Any, keys: list[Key], task: Callable[..., Any],
               on_result: Callable[[Key, Any], None], limit: int) -> None:
    pending: dict[Future, Key] = {}
    while keys or pending:
        while keys and len(pending) < limit:
            key = keys.pop(0)
            fn, args = task(key, {})
            pending[ex.submit(fn, *args)] = key
        finished, _ = wait(list(pending), return_when=FIRST_COMPLETED)
        for future in _in_submission_order(pending, finished):
            on_result(pending.pop(future), future.result())


def _run_supervised(workers: int, keys: list[Key], task: Callable[..., Any],
                    on_result: Callable[[Key, Any], None], margin: float) -> None:
    import multiprocessing

    state: _State[Key] = _State(queue=keys)
    limit = 2 * max(workers, 2)
    unexplained = 0
    while state.queue:
        # A SimpleQueue writes each message before put() returns (a Queue's feeder thread
        # would lose the last ones of a worker that crashes); a fresh one for every pool, as a
        # worker killed while writing may leave its lock held for good.
        heartbeats = multiprocessing.get_context("spawn").SimpleQueue()
        pool = new_pool(workers, attach, (heartbeats,))
        try:
            blamed = _drive(pool, state, task, on_result, limit, margin, heartbeats)
        except BaseException:
            stop_pool(pool)
            raise
        finally:
            heartbeats.close()
        if blamed is None:
            pool.shutdown(wait=True)
            return
        if not blamed:
            unexplained += 1
            if unexplained > MAX_UNEXPLAINED_BREAKS:
                raise BenchError(f"worker processes keep dying ({unexplained} times, with no "
                                 "task running to blame); is memory short?")


def _drive(pool: Any, state: _State[Key], task: Callable[..., Any],
           on_result: Callable[[Key, Any], None], limit: int, margin: float,
           heartbeats: Any) -> list[Key] | None:
    """Run the queue on ``pool`` until it is empty (None) or the pool breaks: then every key
    in flight goes back on the queue, and the keys whose unit was blamed are returned."""
    pending: dict[Future, _Submitted[Key]] = {}
    processes: dict[int, Any] = {}  # every worker seen, by pid, to read exit codes later
    killed: dict[int, tuple[str, str]] = {}  # pid -> (status, message) of its running unit
    while state.queue or pending:
        while state.queue and len(pending) < limit:
            key = state.queue.pop(0)
            fn, args = task(key, dict(state.skips.get(key, {})))
            task_id = state.next_id
            state.next_id += 1
            pending[pool.submit(_supervised_call, task_id, fn, args)] = _Submitted(key, task_id)
        finished, _ = wait(list(pending), timeout=_POLL_S, return_when=FIRST_COMPLETED)
        processes.update(pool_processes(pool))
        _drain(heartbeats, state)
        broken = False
        for future in _in_submission_order(pending, finished):
            if future.exception() is not None and isinstance(future.exception(),
                                                             BrokenProcessPool):
                broken = True
                continue
            submitted = pending.pop(future)
            _finish(state, submitted.task_id)
            on_result(submitted.key, future.result())
        if not broken:
            overdue = _overdue(state, margin)
            if not overdue:
                continue
            for pid, reason in overdue.items():
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
                killed[pid] = reason
            # wait until the pool notices (its futures fail), so no task is submitted again
            # while it might still deliver
            wait(list(pending), timeout=30.0, return_when=FIRST_COMPLETED)
        processes.update(pool_processes(pool))
        return _recover(pool, state, pending, processes, killed, on_result)
    return None


def _finish(state: _State[Any], task_id: int) -> None:
    state.running.pop(task_id, None)
    state.finished.add(task_id)


def _drain(heartbeats: Any, state: _State[Any]) -> None:
    while True:
        try:
            if heartbeats.empty():
                return
            kind, task_id, pid, label, seconds, stamp = heartbeats.get()
        except (OSError, ValueError, EOFError, TypeError):  # a worker killed mid-message
            return
        if task_id in state.finished:  # a message that came after the task's result
            continue
        if kind == "start":
            state.running[task_id] = _Unit(pid=pid, label=label, seconds=seconds,
                                           started=stamp)
        elif task_id in state.running and state.running[task_id].label == label:
            del state.running[task_id]


def _overdue(state: _State[Any], margin: float) -> dict[int, tuple[str, str]]:
    now = time.time()
    out = {}
    for unit in state.running.values():
        allowed = unit.seconds + margin
        if now - unit.started > allowed:
            what = "its set-up" if unit.label == SETUP else "the call"
            out[unit.pid] = ("time_limit", f"{what} was still running {allowed:.1f} s after it "
                             "began, past its time limit, which it did not answer: its worker "
                             "process was stopped and replaced")
    return out


def _recover(pool: Any, state: _State[Key], pending: dict[Future, _Submitted[Key]],
             processes: dict[int, Any], killed: dict[int, tuple[str, str]],
             on_result: Callable[[Key, Any], None]) -> list[Key]:
    """The pool broke: keep what finished, blame the units that ran on dead workers, put
    every other key in flight back on the queue (first, in order), stop what is left."""
    stop_pool(pool, processes)
    for future, submitted in list(pending.items()):
        if future.done() and not future.cancelled() and future.exception() is None:
            del pending[future]
            _finish(state, submitted.task_id)
            on_result(submitted.key, future.result())
    blamed: list[Key] = []
    by_id = {s.task_id: s.key for s in pending.values()}
    for task_id, unit in state.running.items():
        key = by_id.get(task_id)
        if key is None:
            continue
        reason = killed.get(unit.pid)
        if reason is None:
            code = getattr(processes.get(unit.pid), "exitcode", None)
            if code is None or code == -signal.SIGTERM:  # stopped with the pool, not the cause
                continue
            what = "its set-up" if unit.label == SETUP else "the call"
            reason = ("error", f"its worker process died ({_exit_text(code)}) during {what}")
        state.skips.setdefault(key, {})[unit.label] = reason
        blamed.append(key)
    state.running.clear()
    state.queue[:0] = [s.key for s in sorted(pending.values(), key=lambda s: s.task_id)]
    return blamed


def _exit_text(code: int) -> str:
    if code < 0:
        with contextlib.suppress(ValueError):
            return f"signal {signal.Signals(-code).name}"
        return f"signal {-code}"
    return f"exit code {code}"
