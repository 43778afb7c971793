"""Batched torch V against CasADi evaluated one candidate at a time, measured in one run.

    python benchmarks/violation_speed.py [--batch 1024] [--repeats 20]

Prints milliseconds per batch and the speed-up of torch over the CasADi loop (the baseline),
forward and forward+backward, float32 and float64, one thread. Where a shipped diffusion
checkpoint exists, it also times one reverse step of that network at the same batch (its
forward pass over 2 x batch rows: conditional and null, as classifier-free guidance runs it)
and prints V forward+backward as a share of it: the cost of steering (``guided``) per step.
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
        if dtype == torch.float32:
            step = _network_step_ms(problem, batch, repeats)
            if step is not None:
                print(f"{name:10s} {'network step (2 x batch rows)':28s} {step:9.2f}   "
                      f"V fwd+bwd = {100 * backward / step:.0f}% of it")


def _network_step_ms(problem, batch: int, repeats: int) -> float | None:
    """One reverse step's forward pass of the shipped model, or None without one."""
    from generators.ddpm import shipped_checkpoint
    from generators.diffusion.model import DiffusionModel

    path = shipped_checkpoint(problem, "constrained")
    if not path.is_file():
        return None
    model = DiffusionModel.from_checkpoint(path, torch.device("cpu"))
    x = torch.randn(2 * batch, problem.n)
    y = torch.rand(2 * batch, problem.k)
    k = torch.full((2 * batch,), 250)
    with torch.no_grad():
        return median_ms(lambda: model.network(x, k, y), repeats)


if __name__ == "__main__":
    main()
