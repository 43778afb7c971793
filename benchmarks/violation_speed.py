"""Batched torch V against CasADi evaluated one candidate at a time, measured in one run.

    python benchmarks/violation_speed.py [--batch 1024] [--repeats 20] [--compiled]

Prints milliseconds per batch and the speed-up of torch over the CasADi loop (the baseline),
forward and forward+backward, float32 and float64, one thread. Where a shipped diffusion
checkpoint exists, it also times one reverse step of that network (its forward pass over the
batch's rows: the default guidance weight 0 needs no null pass) and prints the cost of
steering (``guided``) per step as a share of it: V with the gradient of V_margin from each
backend of :mod:`generators.violation_gradient` (torch autograd, CasADi's mapped graph, the
native kernel: its first call, timed apart, builds it unless the disk cache has it), at
``--batch`` rows and at ``--small-batch`` rows (what ``bench run`` samples at once: K
candidates of one problem). ``--compiled`` adds the ``compiled`` backend (torch.compile; its
first call, timed apart, compiles for minutes with a cold cache).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from _timing import median_ms

from bench import registry


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=1024)
    parser.add_argument("--small-batch", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--compiled", action="store_true",
                        help="also time the compiled backend (minutes to compile)")
    parser.add_argument("--problems", nargs="*", default=None,
                        help="problems to time (default: every registered one)")
    args = parser.parse_args()
    names = args.problems or registry.names("problem")
    torch.set_num_threads(1)
    print(f"{'problem':10s} {'what':28s} {'ms/batch':>9s} {'vs casadi':>9s}")
    for name in names:
        _report(name, args.batch, args.repeats)
    backends = ("torch", "casadi", "native", *(("compiled",) if args.compiled else ()))
    print(f"\n{'problem':10s} {'rows':>5s} {'network ms':>10s} "
          + " ".join(f"{b + ' V+grad':>15s}" for b in backends)
          + "   (ms, and % of the network step)")
    for name in names:
        for batch in (args.small_batch, args.batch):
            _steering_cost(name, batch, args.repeats, backends)


def _report(name: str, batch: int, repeats: int) -> None:
    problem = registry.create_problem(name)
    rng = np.random.default_rng(0)
    y = problem.sample_params(rng, batch)
    lower, upper = problem.bounds()
    x = rng.uniform(lower, upper, size=(batch, problem.n))
    fn = problem._casadi_jgh  # the compiled CasADi J, g, h themselves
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


def _steering_cost(name: str, batch: int, repeats: int, backends: tuple[str, ...]) -> None:
    from generators.violation_gradient import value_and_gradient

    problem = registry.create_problem(name)
    step = _network_step_ms(problem, batch, repeats)
    if step is None:
        return
    rng = np.random.default_rng(0)
    y = torch.as_tensor(problem.sample_params(rng, batch), dtype=torch.float32)
    x = torch.as_tensor(rng.uniform(*problem.bounds(), size=(batch, problem.n)),
                        dtype=torch.float32)
    cells = []
    for backend in backends:
        if backend in ("compiled", "native"):
            started = time.perf_counter()
            value_and_gradient(problem, x, y, 1e-3, backend)
            print(f"{name:10s} {batch:5d} ({backend} backend: first call "
                  f"{time.perf_counter() - started:.1f} s)")
        ms = median_ms(lambda b=backend: value_and_gradient(problem, x, y, 1e-3, b), repeats)
        cells.append(f"{ms:7.2f} {100 * ms / step:4.0f}%")
    print(f"{name:10s} {batch:5d} {step:10.2f} " + " ".join(f"{c:>15s}" for c in cells))


def _network_step_ms(problem, batch: int, repeats: int) -> float | None:
    """One reverse step's forward pass of the shipped model, or None without one."""
    from generators.ddpm import shipped_checkpoint
    from generators.diffusion.model import DiffusionModel

    path = shipped_checkpoint(problem, "constrained")
    if not path.is_file():
        return None
    model = DiffusionModel.from_checkpoint(path, torch.device("cpu"))
    x = torch.randn(batch, problem.n)
    y = torch.rand(batch, problem.k)
    k = torch.full((batch,), 250)
    with torch.no_grad():
        return median_ms(lambda: model.network(x, k, y), repeats)


if __name__ == "__main__":
    main()
