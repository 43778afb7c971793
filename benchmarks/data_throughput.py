"""Dataset-generation throughput: solves per second with 1 and 2 local workers and with a
2-worker Dask LocalCluster, measured in one run on the same seeded work.

    python benchmarks/data_throughput.py [--problem tabletop] [--problems 40] [--starts 5]
        [--problems-per-shard 2] [--rounds 2]

Goals (issue 4): 2 workers >= 1.8x one worker; Dask >= 0.9x the process pool.

Two rates per configuration: end to end (process start-up and solver builds inside, as a user
of this size of run sees them) and steady state (solves finished after the first shard came
back, over the time since then: what a long run, such as the paper's 237k solves, sees). The
start-up column is when the first shard came back. Last, the same shards solved by 1 and 2
bare processes (no executor, solver builds excluded, a shared queue of shards): the ceiling this
machine itself allows for this work, against which the pool's ratio is judged. Each
configuration runs once per round (``--rounds``, order reversed every other round) and the
rates are averaged, since a fixed order was seen to bias the ratios on this virtual machine;
the bare processes run after all executor rounds.
"""

from __future__ import annotations

import argparse
import multiprocessing
import time

import numpy as np
from _timing import ipopt_dataset_spec, timed_generation

from bench.running import data
from bench.running.execution import ExecutionSettings


def _rate(spec: data.GenerationSpec, execution: ExecutionSettings) -> tuple[float, float, float]:
    """(end-to-end solves/s, steady-state solves/s, seconds to the first shard)."""
    rows, wall, marks = timed_generation(spec, execution)
    (first_t, first_done), (last_t, last_done) = marks[1], marks[-1]
    steady = (last_done - first_done) / (last_t - first_t) if last_t > first_t else float("nan")
    return rows / wall, steady, first_t


def _bare_worker(spec_json: str, tasks, results, barrier) -> None:
    """Build the solver, wait for the others, then solve shards from the shared queue."""
    from bench.running.execution import worker_objects

    spec = data.GenerationSpec.model_validate_json(spec_json)
    worker_objects(spec.problem, spec.problem_settings, spec.refiner, spec.refiner_settings)
    barrier.wait()
    start, solves = time.perf_counter(), 0
    while (task := tasks.get()) is not None:  # None: no more shards
        first, last = task
        solves += len(data.solve_shard(spec_json, first, last)["status"])
    results.put((solves, time.perf_counter() - start))


def _ceiling(spec: data.GenerationSpec, processes: int) -> float:
    """Solves/s of ``processes`` bare processes on the same shards, start-up excluded: what
    this machine allows for this work, with no executor in the way."""
    import os

    from bench.running.execution import SINGLE_THREAD_ENV

    os.environ.update(SINGLE_THREAD_ENV)
    ctx = multiprocessing.get_context("spawn")
    tasks, results, barrier = ctx.Queue(), ctx.Queue(), ctx.Barrier(processes)
    for r in data.shard_ranges(spec):
        tasks.put(r)
    for _ in range(processes):
        tasks.put(None)
    workers = [ctx.Process(target=_bare_worker,
                           args=(spec.model_dump_json(), tasks, results, barrier))
               for _ in range(processes)]
    for w in workers:
        w.start()
    done = [results.get() for _ in workers]
    for w in workers:
        w.join()
    return sum(n for n, _ in done) / max(t for _, t in done)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problem", default="tabletop")
    parser.add_argument("--problems", type=int, default=40)
    parser.add_argument("--starts", type=int, default=5)
    parser.add_argument("--problems-per-shard", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    spec = ipopt_dataset_spec(args.problem, args.problems, args.starts,
                              args.problems_per_shard)
    runs = [("process pool, 1 worker", ExecutionSettings(workers=1)),
            ("process pool, 2 workers", ExecutionSettings(workers=2)),
            ("dask LocalCluster, 2", ExecutionSettings(dask_local=2))]
    # Every configuration once per round, the order reversed every other round, and the rates
    # averaged: on this virtual machine a configuration measured later in a run was seen to be
    # slower, which a fixed order turns into a bias of the ratios. The bare processes, a
    # reference and not a goal, are measured after all executor rounds: a LocalCluster started
    # right after them in the same parent was seen at 0.89x the pool, against 1.00x otherwise.
    jobs: list[tuple[str, object]] = list(runs)
    bare: list[tuple[str, object]] = [("bare 1", 1), ("bare 2", 2)]
    measured: dict[str, list] = {label: [] for label, _ in jobs + bare}
    for group in (jobs, bare):
        for r in range(args.rounds):
            for label, what in (group if r % 2 == 0 else group[::-1]):
                measured[label].append(_ceiling(spec, what) if isinstance(what, int)
                                       else _rate(spec, what))
    mean = {label: np.mean(np.asarray(values, float), axis=0)
            for label, values in measured.items()}
    print(f"{args.problem}: {args.problems} problems x {args.starts} starts, "
          f"{spec.problems_per_shard} problems per shard; mean of {args.rounds} rounds, "
          "order alternating")
    print(f"{'execution':26s} {'start-up s':>10s} {'end-to-end/s':>12s} {'ratio':>6s} "
          f"{'steady/s':>9s} {'ratio':>6s}")
    goals = ["(baseline)", "(2 workers vs 1, goal >= 1.8)", "(dask vs 2-worker pool, goal >= 0.9)"]
    for i, (label, _) in enumerate(runs):
        total, steady, first = mean[label]
        base_total, base_steady = mean[runs[0][0] if i < 2 else runs[1][0]][:2]
        print(f"{label:26s} {first:10.2f} {total:12.2f} {total / base_total:6.2f} "
              f"{steady:9.2f} {steady / base_steady:6.2f}  {goals[i]}")
    one, two = float(mean["bare 1"]), float(mean["bare 2"])
    print(f"{'bare processes, 1':26s} {'-':>10s} {'-':>12s} {'':6s} {one:9.2f} {1.0:6.2f}  "
          "(no executor, start-up excluded)")
    print(f"{'bare processes, 2':26s} {'-':>10s} {'-':>12s} {'':6s} {two:9.2f} "
          f"{two / one:6.2f}  (the machine's own 2-process ceiling for this work)")
    for (base, _), (other, _), what in ((runs[0], runs[1], "2 workers vs 1"),
                                        (runs[1], runs[2], "dask vs 2-worker pool")):
        per_round = [f"{b[0] / a[0]:.2f}" for a, b in zip(
            measured[base], measured[other], strict=True)]
        print(f"{what}, end to end, per round: {', '.join(per_round)}")

if __name__ == "__main__":
    main()
