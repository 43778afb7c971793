"""Solve success of a `bench data` dataset against the final time of each uniform start.

    python examples/start_time_success.py data/quadrotor-seed0 [--bins 1 2 3 4 5 6 7 8 9 10]

Nothing is solved: each row's start is drawn again from its seed (the dataset's own stream,
``bench.seeds.start_seed``) and its final time (``Problem.final_time``) is binned
with the row's status. It is how the quadrotor's 86.2% uniform-start success at our scale was
traced to the final-time box (docs/measurements/problems.md#the-final-time-box): starts that
last long, with random controls all the way, are where IPOPT ends at points of local infeasibility.
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

import numpy as np

from bench import registry, seeds
from bench.dataset import read_rows
from bench.running import data


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--bins", type=float, nargs="+", default=None,
                        help="bin edges of the start's final time (default: 9 equal bins)")
    args = parser.parse_args()
    meta = data.read_meta(args.dataset)
    spec = meta.spec
    problem = registry.create_problem(spec.problem, spec.problem_settings)
    lower, upper = problem.bounds()
    if problem.final_time(lower) is None or problem.final_time(lower) == problem.final_time(upper):
        raise SystemExit(f"problem '{problem.name}' has no free final time; nothing to bin")
    table = read_rows(args.dataset, meta)
    index = table["problem_index"].to_numpy()
    start = table["start"].to_numpy()
    status = np.array(table["status"].to_pylist())
    t0 = np.array([problem.final_time(np.random.default_rng(
        seeds.start_seed(seeds.TRAIN, spec.seed, int(i), int(s))).uniform(lower, upper))
        for i, s in zip(index, start, strict=True)])
    edges = args.bins or list(np.linspace(lower[0], upper[0], 10))
    print(f"{args.dataset}: {len(status)} solves by {spec.refiner}, final time of the start")
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        inside = (t0 >= a) & ((t0 < b) | (b == edges[-1]))
        counts = Counter(status[inside].tolist())
        share = counts.get("converged", 0) / max(inside.sum(), 1)
        others = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()) if k != "converged")
        print(f"  t0 in [{a:g}, {b:g}): {inside.sum():5d} starts, converged {share:6.1%}"
              + (f"  ({others})" if others else ""))


if __name__ == "__main__":
    main()
