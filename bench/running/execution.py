"""One execution layer for everything that solves many NLPs (datasets, benchmark runs).

Tasks go to a ``concurrent.futures.Executor``: a local process pool by default, or a Dask
distributed cluster (``--scheduler ADDRESS``, or ``--dask-local N`` for a LocalCluster). Each
worker process builds a problem's solver once and reuses it for every task it gets, and runs
with one BLAS thread: processes already use the cores, and with two OpenBLAS threads the same
seeds were seen to reach different local minima.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, ProcessPoolExecutor
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from bench.errors import BenchError

SINGLE_THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
                     "MKL_NUM_THREADS": "1"}


class ExecutionSettings(BaseModel):
    """Where tasks run. At most one of ``scheduler`` and ``dask_local`` is set."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    workers: int = Field(default_factory=lambda: os.cpu_count() or 1, ge=1,
                         description="Processes of the local pool.")
    scheduler: str | None = Field(None, description="Address of a running Dask scheduler.")
    dask_local: int | None = Field(None, ge=1, description="Start a Dask LocalCluster of N.")

    @field_validator("scheduler")
    @classmethod
    def _an_address(cls, value: str | None) -> str | None:
        """A scheduler address Dask can parse (scheme, host and port), checked before any
        work starts; whether something listens there is checked when the run connects."""
        if value is None:
            return value
        try:
            from distributed.comm.addressing import parse_address, parse_host_port
            from distributed.comm.registry import get_backend
        except ModuleNotFoundError:  # the executor says that Dask is missing
            return value
        try:
            scheme, location = parse_address(value)
            get_backend(scheme)
            if scheme in ("tcp", "tls", "ws", "wss"):
                parse_host_port(location)
        except ValueError as err:
            raise ValueError(f"'{value}' is not a Dask scheduler address ({err}); e.g. "
                             "tcp://HOST:8786") from None
        return value

    @model_validator(mode="after")
    def _one_backend(self) -> ExecutionSettings:
        if self.scheduler and self.dask_local:
            raise ValueError("give either scheduler or dask_local, not both")
        if (self.scheduler or self.dask_local) and "workers" in self.model_fields_set:
            raise ValueError("workers sizes the local process pool; a Dask cluster has its "
                             "own (dask_local N starts N), so give one of them")
        return self

    @model_validator(mode="after")
    def _processes_fit(self) -> ExecutionSettings:
        """Local worker processes (the pool's, or a LocalCluster's) that cannot all fit in
        memory are refused: --workers 100000 went on to start a process per task."""
        from bench.running.limits import WORKER_BYTES, memory_shortfall, size_text

        processes = self.dask_local or (None if self.scheduler else self.workers)
        flag = "--dask-local" if self.dask_local else "--workers"
        what = f"{flag} {processes} (worker processes of about {size_text(WORKER_BYTES)} each)"
        if processes and (shortfall := memory_shortfall(processes * WORKER_BYTES, what)):
            raise ValueError(shortfall)
        return self

    @property
    def label(self) -> str:
        if self.scheduler:
            return f"dask scheduler {self.scheduler}"
        if self.dask_local:
            return f"dask LocalCluster of {self.dask_local}"
        return f"process pool of {self.workers}"


def _init_worker() -> None:
    """One thread per worker. The environment is set before the process starts (the pool's
    children inherit it; Dask's nannies set the same variables before spawning), so BLAS and
    torch read it when first imported; torch is not imported here for nothing (its import
    is seconds of every worker's start-up, and IPOPT solves never need it)."""
    os.environ.update(SINGLE_THREAD_ENV)
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)
    _undo_fixed_malloc_thresholds()


def _init_pool_worker(parent_pid: int, then: Callable[..., None] | None = None,
                      then_args: tuple[Any, ...] = ()) -> None:
    """A pool worker: as :func:`_init_worker`; deaf to Ctrl-C, which the terminal sends to
    the whole process group (the parent catches it and stops its workers itself, so a user
    sees one line, not a traceback from every worker); dead when its parent dies; then
    ``then(*then_args)`` (the supervisor's hook, :mod:`bench.running.supervision`)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent(parent_pid, deathsig=True)
    _init_worker()
    if then is not None:
        then(*then_args)


_PR_SET_PDEATHSIG = 1  # linux/prctl.h
_WATCH_PARENT_EVERY_S = 1.0


def die_with_parent(parent_pid: int | None = None, deathsig: bool = False) -> None:
    """End this worker process when its parent does, so a ``kill -9`` of ``bench data`` or
    ``bench run`` leaves no worker (and so no resource tracker, which lives until the last
    worker holding its pipe is gone) running for good.

    ``deathsig``: on Linux the kernel sends SIGKILL when the parent dies (prctl
    PR_SET_PDEATHSIG), which also ends a worker stuck in C code; that signal comes when the
    parent *thread* that started the process ends, so only a caller that knows its workers
    were started by a long-lived thread asks for it (the pool: the main thread). Otherwise,
    and where prctl is missing, a daemon thread polls the parent's pid each second."""
    import signal
    import threading

    parent = os.getppid() if parent_pid is None else parent_pid
    armed = False
    if deathsig and sys.platform.startswith("linux"):
        try:
            import ctypes

            armed = ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG,
                                                             signal.SIGKILL) == 0
        except (OSError, AttributeError):
            armed = False
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)
    if armed:
        return

    def watch() -> None:
        while True:
            time.sleep(_WATCH_PARENT_EVERY_S)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="trajbench-watch-parent", daemon=True).start()


# glibc mallopt parameters
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3


def _undo_fixed_malloc_thresholds() -> None:
    """Dask's nannies start workers with MALLOC_TRIM_THRESHOLD_=65536 (to hand memory back to
    the OS). Setting any such variable switches off glibc's adaptive mmap threshold, so every
    block over 128 KiB is mmapped and unmapped again, and the heap is trimmed at 64 KiB: IPOPT
    solves measured 1.35x slower in CPU time that way (benchmarks/data_throughput.py). Fixed
    but large thresholds give the speed back; a solver worker's heap stays small anyway."""
    if not any(key in os.environ for key in ("MALLOC_TRIM_THRESHOLD_", "MALLOC_MMAP_THRESHOLD_",
                                            "MALLOC_TOP_PAD_")):
        return
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(_M_MMAP_THRESHOLD, 32 << 20)
        libc.mallopt(_M_TRIM_THRESHOLD, 64 << 20)
    except (OSError, AttributeError):  # not glibc: nothing to undo
        pass


@contextlib.contextmanager
def executor(settings: ExecutionSettings) -> Iterator[Executor]:
    """An executor for ``settings``; shut down (and any cluster closed) on exit."""
    if settings.scheduler or settings.dask_local:
        with _dask_executor(settings) as ex:
            yield ex
        return
    pool = new_pool(settings.workers)
    try:
        yield pool
    except BaseException:
        # Interrupted (Ctrl-C, SIGTERM) or a task failed: what is in flight is lost anyway (a
        # task's result is kept only once written), so stop the workers now rather than wait
        # minutes for their current tasks.
        stop_pool(pool)
        raise
    pool.shutdown(wait=True, cancel_futures=True)


def new_pool(workers: int, then: Callable[..., None] | None = None,
             then_args: tuple[Any, ...] = ()) -> ProcessPoolExecutor:
    """A process pool of ``workers`` spawned processes (started as tasks come); each worker
    calls ``then(*then_args)`` once it is set up."""
    import multiprocessing

    # Children inherit the environment, so BLAS reads one thread before numpy is imported.
    saved = {key: os.environ.get(key) for key in SINGLE_THREAD_ENV}
    os.environ.update(SINGLE_THREAD_ENV)
    try:
        return ProcessPoolExecutor(max_workers=workers, initializer=_init_pool_worker,
                                   initargs=(os.getpid(), then, then_args),
                                   mp_context=multiprocessing.get_context("spawn"))
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def pool_processes(pool: ProcessPoolExecutor) -> dict[int, Any]:
    """The pool's worker processes by pid (no public API before Python 3.14)."""
    return dict(getattr(pool, "_processes", None) or {})


def stop_pool(pool: ProcessPoolExecutor, processes: dict[int, Any] | None = None) -> None:
    """Stop the pool's workers now: SIGTERM, then SIGKILL for any that lives on (a plugin
    stuck in C code with its signals blocked); then wait for the pool's manager thread
    (:func:`_join_manager`)."""
    processes = pool_processes(pool) if processes is None else processes
    manager = manager_thread(pool)  # before shutdown(wait=False), which forgets it
    for process in processes.values():
        with contextlib.suppress(Exception):
            process.terminate()
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes.values():
        with contextlib.suppress(Exception):
            process.join(2)
            if process.is_alive():
                process.kill()
                process.join(5)
    _join_manager(manager)


def manager_thread(pool: ProcessPoolExecutor) -> Any:
    """The pool's manager thread, if it has started one (no public API)."""
    return getattr(pool, "_executor_manager_thread", None)


def _join_manager(thread: Any) -> None:
    """Wait for the pool's manager thread, which notices its dead workers and closes its
    wake-up pipe. Left running, it races the interpreter's exit hook
    (``concurrent.futures.process._python_exit``), which writes to that pipe: an ``OSError:
    Bad file descriptor`` traceback after the user's one-line message. The thread must be
    taken before ``shutdown(wait=False)``, which drops the pool's reference to it (taken
    after, this wait did nothing, and a loaded CI machine showed that traceback)."""
    if thread is not None:
        with contextlib.suppress(Exception):
            thread.join(10)


@contextlib.contextmanager
def _dask_executor(settings: ExecutionSettings) -> Iterator[Executor]:
    try:
        from distributed import Client, LocalCluster
    except ModuleNotFoundError:
        raise BenchError("Dask is not installed: pip install 'dask[distributed]'") from None
    cluster: Any = None
    try:
        if settings.dask_local:
            # A LocalCluster's nannies live in this process and write their pre-spawn
            # environment (MALLOC_TRIM_THRESHOLD_, one thread) into it; put it back after, so
            # process pools started later by this process are not slowed down.
            saved = dict(os.environ)
            try:
                cluster = LocalCluster(n_workers=settings.dask_local, threads_per_worker=1,
                                       processes=True, dashboard_address=None)
            finally:
                os.environ.clear()
                os.environ.update(saved)
            client = Client(cluster)
        else:
            client = Client(settings.scheduler, timeout=10)
    except OSError as err:
        raise BenchError(f"cannot reach the Dask scheduler {settings.scheduler}: {err}") from None
    try:
        client.run(_init_worker)
        if cluster is not None:  # workers this process started end with it
            client.run(die_with_parent)
        client.run(_pause_profiler)
        try:
            yield client.get_executor(pure=False)
        finally:
            with contextlib.suppress(Exception):  # a worker that died cannot be resumed
                client.run(_resume_profiler)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


# A Dask worker's statistical profiler samples the running task's stack every 10 ms
# (distributed.worker.profile). On a LocalCluster of 2 on 2 cores it cost about 9% of the
# solves per second (benchmarks/data_throughput.py), so it is paused while a run uses the
# workers and resumed after, which leaves a shared cluster as it was found.
_PROFILER_CALLBACKS = ("profile", "profile-cycle")


def _pause_profiler(dask_worker: Any) -> list[str]:
    """Stop the worker's profiler callbacks (run in its event loop by ``client.run``)."""
    paused = []
    for name in _PROFILER_CALLBACKS:
        callback = dask_worker.periodic_callbacks.get(name)
        if callback is not None and callback.is_running():
            callback.stop()
            paused.append(name)
    dask_worker._trajbench_paused_profiler = paused
    return paused


def _resume_profiler(dask_worker: Any) -> list[str]:
    """Restart what :func:`_pause_profiler` stopped on this worker."""
    paused = getattr(dask_worker, "_trajbench_paused_profiler", [])
    for name in paused:
        dask_worker.periodic_callbacks[name].start()
    dask_worker._trajbench_paused_profiler = []
    return paused


_WORKER_CACHE: dict[str, tuple[Any, Any]] = {}


def worker_objects(problem: str, problem_settings: dict[str, Any], refiner: str,
                   refiner_settings: dict[str, Any]) -> tuple[Any, Any]:
    """(problem, refiner) for this worker process, built once and reused by every task."""
    import json

    key = json.dumps([problem, problem_settings, refiner, refiner_settings], sort_keys=True)
    if key not in _WORKER_CACHE:
        from bench.registry import create_problem, plugin_class
        from bench.running.config import variant_base

        instance = create_problem(problem, problem_settings)
        solver = plugin_class("refiner", variant_base(refiner))(refiner_settings or None)
        solver.prepare(instance)
        _WORKER_CACHE[key] = (instance, solver)
    return _WORKER_CACHE[key]
