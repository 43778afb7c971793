"""Uniform candidates' violation V on held-out problems, next to the paper's Table 1 row.

A check of units rather than a speed goal: if our V is the authors' (squared distances,
1e-3 relaxation, goal as a 0.2 disc), uniform samples score about what their Table 1 reports.

    python benchmarks/uniform_violation.py [--problems 200] [--per-problem 10] [--seed 5000]
"""

from __future__ import annotations

import argparse

import numpy as np

from bench.registry import create_problem

# Li et al., Table 1, row "Uniform": mean, std, 25% quantile, feasible ratio (per mille).
PAPER_UNIFORM = {"tabletop": (32.20, 3.73, 29.66, 0.0), "twocar": (545.66, 294.71, 353.96, 0.0)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", type=int, default=200)
    parser.add_argument("--per-problem", type=int, default=10)
    parser.add_argument("--seed", type=int, default=5000)
    args = parser.parse_args()
    print(f"{'problem':10s} {'source':6s} {'mean':>9s} {'std':>9s} {'q25':>9s} {'feas/1000':>9s}")
    for name, paper in PAPER_UNIFORM.items():
        problem = create_problem(name)
        rng = np.random.default_rng(args.seed)
        y = np.repeat(problem.sample_params(rng, args.problems), args.per_problem, axis=0)
        lower, upper = problem.bounds()
        x = rng.uniform(lower, upper, size=(len(y), problem.n))
        v = problem.violation(x, y)
        ours = (v.mean(), v.std(), np.quantile(v, 0.25), 1000 * np.mean(v < 1e-3))
        for source, row in (("ours", ours), ("paper", paper)):
            print(f"{name:10s} {source:6s} " + " ".join(f"{value:9.2f}" for value in row))


if __name__ == "__main__":
    main()
