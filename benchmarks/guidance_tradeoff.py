"""The price of feasibility at sampling time: guidance strength x polish steps x sampler.

For each setting of the ``guided`` generator (steering the shipped constraint-aware model, or
``--checkpoint``), candidates are drawn the way ``bench run`` draws them (K per problem, one
problem at a time) for fixed problems of the validation stream (not the test problems the
leaderboards report, so choosing defaults here never looks at them). Printed: feasible per
mille, V quantiles, and wall time per candidate with its ratio to the base model's own DDIM-50
in the same run (the model alone: no steering, no polish). Every setting draws once untimed
first, so one-time costs (building CasADi functions, first allocations) are not timed.

    python benchmarks/guidance_tradeoff.py --problem twocar [--problems 30] [--per-problem 10]
        [--samplers dpm-20] [--steps 0 0.3] [--polish 0 100] [--redraw 0 1 2]
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

SAMPLERS = ["ddim-50", "dpm-20", "dpm-10", "ddpm-50", "ddpm-100", "ddpm-500"]


def sampler_settings(name: str) -> dict[str, Any]:
    """"dpm-20" -> sampler dpm with 20 steps; "ddpm-500" (all K steps) -> steps None."""
    kind, _, steps = name.partition("-")
    if kind not in ("ddpm", "ddim", "dpm") or not steps.isdigit() or int(steps) < 1:
        raise SystemExit(f"unknown sampler '{name}': give KIND-STEPS, KIND one of ddpm, ddim, "
                         "dpm (e.g. dpm-20)")
    return {"sampler": kind, "steps": None if name == "ddpm-500" else int(steps)}


def measure(problem: Any, generator: Any, y: np.ndarray, per_problem: int) -> dict[str, float]:
    from bench.seeds import derived_seed

    # Once untimed: one-time costs (CasADi functions built, first allocations) stay out.
    generator.sample(problem, y[:1], per_problem, derived_seed(0, "tradeoff warm-up"))
    started = time.perf_counter()
    x = np.stack([generator.sample(problem, y[i:i + 1], per_problem,
                                   derived_seed(i, "tradeoff"))[0] for i in range(len(y))])
    seconds = time.perf_counter() - started
    v = problem.violation(x.reshape(-1, problem.n), np.repeat(y, per_problem, axis=0))
    return {"feasible_permille": 1e3 * float(np.mean(v < problem.settings.feasibility_tol)),
            "v_q25": float(np.quantile(v, 0.25)), "v_median": float(np.median(v)),
            "v_q75": float(np.quantile(v, 0.75)),
            "ms_per_candidate": 1e3 * seconds / v.size}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problem", required=True)
    parser.add_argument("--base", default="constrained")
    parser.add_argument("--checkpoint", help="default: the base's shipped checkpoint")
    parser.add_argument("--problems", type=int, default=30, help="validation problems")
    parser.add_argument("--per-problem", type=int, default=10)
    parser.add_argument("--steps", type=float, nargs="+", default=[0.0, 0.02, 0.05, 0.1, 0.2])
    parser.add_argument("--polish", type=int, nargs="+", default=[0, 10, 30])
    parser.add_argument("--redraw", type=int, nargs="+", default=[0],
                        help="rounds of redrawing the candidates still infeasible after polish")
    parser.add_argument("--samplers", nargs="+", default=SAMPLERS,
                        help="KIND-STEPS, e.g. ddim-50 dpm-20 ddpm-500")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=JSON",
                        help="another setting of guided for every steered row (not the base), "
                        "e.g. polish_lr=0.05")
    args = parser.parse_args()
    for name in args.samplers:
        sampler_settings(name)  # a misspelt sampler fails before any sampling

    import torch

    from bench import seeds
    from bench.registry import create_problem, plugin_class
    from generators.diffusion.evaluation import VALIDATION_STREAM

    torch.set_num_threads(args.threads)
    problem = create_problem(args.problem)
    y = seeds.params(problem, VALIDATION_STREAM, 0, range(args.problems))
    import json

    model = {"base": args.base, **({"checkpoint": args.checkpoint} if args.checkpoint else {})}
    common = dict(model)
    for item in args.set:
        key, _, value = item.partition("=")
        common[key] = json.loads(value)
    guided = plugin_class("generator", "guided")
    # The base is the model alone: DDIM-50, no steering, no polish, no --set.
    base = measure(problem, guided({**model, **sampler_settings("ddim-50"), "guidance_step": 0.0,
                                    "polish_steps": 0}), y, args.per_problem)
    print(f"{problem.name}: {args.problems} validation problems x {args.per_problem}; base "
          f"{args.base} DDIM-50 alone: {base['ms_per_candidate']:.2f} ms per candidate, "
          f"feasible {base['feasible_permille']:.1f} per mille"
          + (f"; with {', '.join(args.set)}" if args.set else "") + "\n")
    header = ["sampler", "eta", "polish steps", "redraw", "feasible (per mille)", "V 25%",
              "V median", "V 75%", "ms / candidate", "x base DDIM-50"]
    print("| " + " | ".join(header) + " |\n|" + "---|" * len(header))
    for sampler, step, polish, redraw in itertools.product(args.samplers, args.steps,
                                                           args.polish, args.redraw):
        settings = {**common, **sampler_settings(sampler), "guidance_step": step,
                    "polish_steps": polish, "redraw": redraw}
        got = measure(problem, guided(settings), y, args.per_problem)
        print(f"| {sampler} | {step:g} | {polish} | {redraw} | {got['feasible_permille']:.1f} | "
              f"{got['v_q25']:.3g} | {got['v_median']:.3g} | {got['v_q75']:.3g} | "
              f"{got['ms_per_candidate']:.2f} | "
              f"{got['ms_per_candidate'] / base['ms_per_candidate']:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
