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

From uniform starts each refiner after the first is also compared with the first (IPOPT) start
by start: the starts only the first solves and only this one solves, and the difference in
success in points with a 95% interval (bootstrap over the starts, paired). With
--endpoint-check, IPOPT is started from every end point of a failed solve that did not hit the
time limit: an end point IPOPT cannot leave either is a local minimum of the violation that the
refiner's path reached, not a failure of the refiner at that point (issue 41).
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
    "snopt-stop": ("snopt", {"on_infeasible": "stop"}),
    "snopt-30s": ("snopt", {"time_limit_s": 30.0}),
}
BOOTSTRAP = 10_000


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


def _measure(refiner, problem, starts) -> tuple[dict[str, float], list]:
    results = [refiner.refine(problem, y, x0) for y, x0 in starts]
    times = np.array([r.solve_time_s for r in results])
    its = np.array([r.iterations for r in results])
    return ({"success": float(np.mean([r.success for r in results])),
             "median": float(np.median(times)), "p25": float(np.quantile(times, 0.25)),
             "p75": float(np.quantile(times, 0.75)), "iterations": float(np.median(its))},
            results)


def paired_difference(base: np.ndarray, other: np.ndarray) -> tuple[int, int, float, float,
                                                                       float]:
    """(starts only base solves, starts only other solves, other - base in points, and its 95%
    percentile interval over BOOTSTRAP resamples of the starts, paired)."""
    base, other = np.asarray(base, float), np.asarray(other, float)
    diff = other - base
    rng = np.random.default_rng(0)
    draws = rng.integers(0, diff.size, size=(BOOTSTRAP, diff.size))
    means = diff[draws].mean(axis=1)
    low, high = np.quantile(means, [0.025, 0.975])
    return (int(np.sum((base == 1) & (other == 0))), int(np.sum((base == 0) & (other == 1))),
            100.0 * diff.mean(), 100.0 * low, 100.0 * high)


def endpoint_check(ipopt, problem, starts, results) -> tuple[int, int]:
    """(failed solves that ended before the time limit, of them the end points IPOPT solves
    from)."""
    ended = [(y, r.x) for (y, _), r in zip(starts, results, strict=True)
             if not r.success and r.status != "time_limit"]
    return len(ended), sum(ipopt.refine(problem, y, x).success for y, x in ended)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--starts", type=int, default=50)
    parser.add_argument("--problem", nargs="+",
                        default=["tabletop", "twocar", "cartpole", "quadrotor"])
    parser.add_argument("--noise", type=float, default=0.05)
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS))
    parser.add_argument("--endpoint-check", action="store_true",
                        help="start IPOPT from the end point of every failed uniform-start "
                             "solve that did not hit the time limit")
    args = parser.parse_args()
    import torch

    torch.set_num_threads(1)
    header = (f"{'problem':9s} {'start':8s} {'refiner':28s} {'success':>7s} {'median ms':>9s} "
              f"{'p25 ms':>8s} {'p75 ms':>8s} {'iters':>6s} {'vs ipopt':>8s}")
    print(header)
    for name in args.problem:
        problem = registry.create_problem(name)
        ipopt = registry.plugin_class("refiner", "ipopt")()
        uniform, warm = _starts(problem, args.starts, args.noise)
        paired, first = [], None  # first: the first variant's successes from uniform starts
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
                m, results = _measure(refiner, problem, starts)
                baseline = baseline or m["median"]
                print(f"{name:9s} {label:8s} {variant:28s} {m['success']:7.0%} "
                      f"{1e3 * m['median']:9.1f} {1e3 * m['p25']:8.1f} {1e3 * m['p75']:8.1f} "
                      f"{m['iterations']:6.0f} {m['median'] / baseline:8.2f}", flush=True)
                if label != "uniform":
                    continue
                solved = np.array([r.success for r in results])
                if first is None:
                    first = (variant, solved)
                    continue
                ended = endpoint_check(ipopt, problem, starts, results) if (
                    args.endpoint_check) else None
                paired.append((variant, paired_difference(first[1], solved), ended))
        print(f"{name:9s} ({len(uniform)} uniform starts, {len(warm)} perturbed optima)")
        for variant, (only_base, only_other, diff, low, high), ended in paired:
            line = (f"{name:9s} uniform  {variant} against {first[0]}: {diff:+.1f} points "
                    f"[{low:+.1f}, {high:+.1f}]; only {first[0]} solves {only_base}, "
                    f"only {variant} {only_other}")
            if ended is not None:
                line += (f"; IPOPT solves from {ended[1]} of its {ended[0]} failed end points "
                         "(time limits left out)")
            print(line, flush=True)


if __name__ == "__main__":
    main()
