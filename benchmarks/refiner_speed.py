"""Refiners from uniform and from perturbed optimal starts, with ratios to IPOPT (exact Hessian)
measured in the same run, one process, one BLAS thread.

    python benchmarks/refiner_speed.py [--starts 50] [--problem tabletop twocar cartpole
        quadrotor] [--noise 0.05] [--variants ipopt-exact sqp ...]

For each problem: instance s and uniform start s come from seed s (held-out stream); the
perturbed optimal starts are IPOPT's solutions from those uniform starts with N(0, noise)
added to the controls (clipped to the bounds). Printed per refiner: success rate, median /
p25 / p75 solve time and iterations, and the median time over IPOPT-exact's median.
Goals (issue 3): sqp within 2x of ipopt's median on warm starts at the same success rate;
warm starts at least 5x faster than uniform; ipopt's median warm start without duals at
most 20 ms tabletop and 60 ms two-car.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from bench import (
    registry,  # noqa: E402
    seeds,  # noqa: E402
)

VARIANTS: dict[str, tuple[str, dict]] = {
    "ipopt-exact": ("ipopt", {}),
    "ipopt-exact-default-profile": ("ipopt", {"start_profile": "default"}),
    "ipopt-limited-memory": ("ipopt", {"hessian": "limited-memory"}),
    "ipopt-single-shooting": ("ipopt", {"transcription": "single_shooting"}),
    "sqp": ("sqp", {}),
    "snopt": ("snopt", {}),
}


def controls_block(problem) -> slice:
    """Where the controls sit in x: after t for a free final time, all of x when T is fixed."""
    block = next((b for b in problem.x_layout() if b.name == "u"), None)
    return slice(block.start, block.start + block.size) if block else slice(0, problem.n)


def _starts(problem, count: int, noise: float):
    lower, upper = problem.bounds()
    ipopt = registry.plugin_class("refiner", "ipopt")()
    uniform, warm = [], []
    for s in range(count):
        y = seeds.held_out_params(problem, s, 1)[0]
        rng = np.random.default_rng(seeds.start_seed(seeds.TEST, s, 0, 0))
        x0 = rng.uniform(lower, upper)
        uniform.append((y, x0))
        solved = ipopt.refine(problem, y, x0)
        if solved.success:
            perturbed = solved.x.copy()
            u = controls_block(problem)
            perturbed[u] += noise * rng.standard_normal(u.stop - u.start)
            warm.append((y, np.clip(perturbed, lower, upper)))
    return uniform, warm


def _measure(refiner, problem, starts) -> dict[str, float]:
    results = [refiner.refine(problem, y, x0) for y, x0 in starts]
    times = np.array([r.solve_time_s for r in results])
    its = np.array([r.iterations for r in results])
    return {"success": float(np.mean([r.success for r in results])),
            "median": float(np.median(times)), "p25": float(np.quantile(times, 0.25)),
            "p75": float(np.quantile(times, 0.75)), "iterations": float(np.median(its))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--starts", type=int, default=50)
    parser.add_argument("--problem", nargs="+",
                        default=["tabletop", "twocar", "cartpole", "quadrotor"])
    parser.add_argument("--noise", type=float, default=0.05)
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS))
    args = parser.parse_args()
    import torch

    torch.set_num_threads(1)
    header = (f"{'problem':9s} {'start':8s} {'refiner':28s} {'success':>7s} {'median ms':>9s} "
              f"{'p25 ms':>8s} {'p75 ms':>8s} {'iters':>6s} {'vs ipopt':>8s}")
    print(header)
    for name in args.problem:
        problem = registry.create_problem(name)
        uniform, warm = _starts(problem, args.starts, args.noise)
        for label, starts in (("uniform", uniform), ("warm", warm)):
            baseline = None
            for variant in args.variants:
                refiner_name, settings = VARIANTS[variant]
                cls = registry.plugin_class("refiner", refiner_name)
                if cls.skip():
                    print(f"{name:9s} {label:8s} {variant:28s} skipped: {cls.skip()}")
                    continue
                refiner = cls(settings or None)
                refiner.prepare(problem)
                m = _measure(refiner, problem, starts)
                baseline = baseline or m["median"]
                print(f"{name:9s} {label:8s} {variant:28s} {m['success']:7.0%} "
                      f"{1e3 * m['median']:9.1f} {1e3 * m['p25']:8.1f} {1e3 * m['p75']:8.1f} "
                      f"{m['iterations']:6.0f} {m['median'] / baseline:8.2f}", flush=True)
        print(f"{name:9s} ({len(uniform)} uniform starts, {len(warm)} perturbed optima)")


if __name__ == "__main__":
    main()
