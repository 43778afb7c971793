"""Dask LocalCluster against the process pool, paired: the two alternate (pool, dask, dask,
pool, ...) on the same seeded work, and the ratio of their mean rates is printed.

    python benchmarks/dask_vs_pool.py [--problem twocar] [--rounds 4] [--workers 2]
        [--bare-before] [--keep-profiler]

A narrower tool than data_throughput.py, for finding where a cluster loses throughput:
``--keep-profiler`` leaves the Dask workers' statistical profiler running (trajbench pauses it
for a run), and ``--bare-before`` runs bare processes (data_throughput's ceiling) in the same
parent before every measurement, the interaction that made data_throughput measure them last.
Rates: end to end, and mid-run (solves finished between 20% and 90% of the work, over that
time), which leaves start-up and the last shards out.
"""

from __future__ import annotations

import argparse

import numpy as np
from _timing import ipopt_dataset_spec, timed_generation

from bench.running import data, execution
from bench.running.execution import ExecutionSettings


def _rates(spec: data.GenerationSpec, settings: ExecutionSettings) -> tuple[float, float]:
    rows, wall, marks = timed_generation(spec, settings)
    m = np.asarray(marks[1:], float)
    lo, hi = (m[np.searchsorted(m[:, 1], share * m[-1, 1])] for share in (0.2, 0.9))
    return rows / wall, (hi[1] - lo[1]) / (hi[0] - lo[0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problem", default="twocar")
    parser.add_argument("--problems", type=int, default=40)
    parser.add_argument("--starts", type=int, default=5)
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--bare-before", action="store_true")
    parser.add_argument("--keep-profiler", action="store_true")
    args = parser.parse_args()
    if args.keep_profiler:
        execution._pause_profiler = lambda dask_worker: []  # noqa: SLF001 (an experiment's knob)
    spec = ipopt_dataset_spec(args.problem, args.problems, args.starts, 2)
    configs = {"pool": ExecutionSettings(workers=args.workers),
               "dask": ExecutionSettings(dask_local=args.workers)}
    measured: dict[str, list[tuple[float, float]]] = {name: [] for name in configs}
    for r in range(args.rounds):
        for name in (["pool", "dask"] if r % 2 == 0 else ["dask", "pool"]):
            if args.bare_before:
                from data_throughput import _ceiling

                _ceiling(spec, args.workers)
            measured[name].append(_rates(spec, configs[name]))
            print(f"round {r}: {name} {measured[name][-1][0]:.2f} solves/s end to end, "
                  f"{measured[name][-1][1]:.2f} mid-run", flush=True)
    pool, dask = (np.mean(measured[name], axis=0) for name in ("pool", "dask"))
    print(f"{args.problem}, {args.rounds} rounds, profiler "
          f"{'kept' if args.keep_profiler else 'paused'}, bare processes before each: "
          f"{'yes' if args.bare_before else 'no'}")
    print(f"dask vs pool: {dask[0] / pool[0]:.3f} end to end ({dask[0]:.2f} / {pool[0]:.2f}), "
          f"{dask[1] / pool[1]:.3f} mid-run ({dask[1]:.2f} / {pool[1]:.2f})")


if __name__ == "__main__":
    main()
