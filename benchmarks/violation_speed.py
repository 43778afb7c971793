"""Batched torch V against CasADi evaluated one candidate at a time, measured in one run.

    python benchmarks/violation_speed.py [--batch 1024] [--repeats 20]

Prints milliseconds per batch and the speed-up of torch over the CasADi loop (the baseline),
forward and forward+backward, float32 and float64, one thread.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from _timing import median_ms

from bench.running import registry


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=1024)
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"{'problem':10s} {'what':28s} {'ms/batch':>9s} {'vs casadi':>9s}")
    for name in registry.names("problem"):
        _report(name, args.batch, args.repeats)


def _report(name: str, batch: int, repeats: int) -> None:
    problem = registry.create_problem(name)
    rng = np.random.default_rng(0)
    y = problem.sample_params(rng, batch)
    lower, upper = problem.bounds()
    x = rng.uniform(lower, upper, size=(batch, problem.n))
    fn = problem._casadi_violation  # the compiled CasADi V itself
    baseline = median_ms(lambda: [fn(x[i], y[i]) for i in range(batch)],
                        max(3, repeats // 5))
    print(f"{name:10s} {'casadi loop (baseline)':28s} {baseline:9.2f} {1.0:9.2f}")
    for dtype in (torch.float32, torch.float64):
        xt, yt = torch.tensor(x, dtype=dtype), torch.tensor(y, dtype=dtype)
        forward = median_ms(lambda xt=xt, yt=yt: problem.violation(xt, yt), repeats)
        xg = xt.clone().requires_grad_(True)
        backward = median_ms(lambda xg=xg, yt=yt: problem.violation(xg, yt).sum().backward(),
                            repeats)
        label = str(dtype).removeprefix("torch.")
        for what, ms in ((f"torch {label} forward", forward),
                         (f"torch {label} forward+backward", backward)):
            print(f"{name:10s} {what:28s} {ms:9.2f} {baseline / ms:9.2f}")


if __name__ == "__main__":
    main()
