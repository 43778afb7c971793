"""One problem's screened pool, drawn as ``bench run`` draws it, with polish's loop in C
against the same loop stepped from Python (the baseline), measured in one run.

    python benchmarks/pool_speed.py --problem tabletop --checkpoint runs/tabletop-distilled-seed0 \
        --fallback runs/tabletop-constrained-seed0 [--problems 40] [--base distilled]

Each validation problem's pool (``generators.screened.ONE_STEP`` on a ``distilled`` student, or
``RECIPE`` on a vanilla model with ``--base ddpm``: 20 candidates, 100 polish steps, 2 redraw
rounds, the constraint-aware fallback where a pool holds nothing feasible) is drawn once per
mode, one problem at a time, one thread; it prints the median and mean milliseconds per
problem, the ratio of the C loop to the Python loop, and whether both modes returned the same
candidates (they should, to the last bit).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from bench import registry
from bench.seeds import held_out_params


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problem", default="tabletop")
    parser.add_argument("--checkpoint", required=True, help="the base model's run folder")
    parser.add_argument("--fallback", required=True,
                        help="the constraint-aware model's run folder (the fallback)")
    parser.add_argument("--base", choices=["distilled", "ddpm"], default="distilled")
    parser.add_argument("--problems", type=int, default=40)
    args = parser.parse_args()
    torch.set_num_threads(1)
    from generators import polish
    from generators.screened import ONE_STEP, RECIPE

    problem = registry.create_problem(args.problem)
    y = held_out_params(problem, 0, args.problems, "validation")
    recipe = ONE_STEP if args.base == "distilled" else RECIPE
    settings = {"pool": 20,
                "base_settings": {**recipe, "checkpoint": f"{args.checkpoint}/best.safetensors"},
                "fallback_settings": {"checkpoint": f"{args.fallback}/best.safetensors",
                                      "violation_backend": "fast"}}
    generator = registry.create("generator", "screened", settings)
    generator.ready(problem)
    generator.sample(problem, y[:2], 10, 0)  # warm-up: loads the models, builds the kernels
    loop_kernel = polish._loop_kernel
    results = {}
    for mode in ("python", "c"):
        polish._loop_kernel = loop_kernel if mode == "c" else (lambda *a: None)
        times, drawn = [], []
        for i in range(len(y)):
            start = time.perf_counter()
            drawn.append(generator.sample(problem, y[i:i + 1], 10, i))
            times.append(time.perf_counter() - start)
        results[mode] = (1e3 * np.array(times), np.concatenate(drawn))
    polish._loop_kernel = loop_kernel
    print(f"{args.problem}: screened pool of 20 ({args.base} base), {len(y)} validation "
          f"problems, one at a time, one thread")
    for mode, (ms, _) in results.items():
        print(f"  polish loop in {mode:6s}: median {np.median(ms):6.1f} ms, "
              f"mean {ms.mean():6.1f} ms per problem")
    python, c = results["python"][0], results["c"][0]
    print(f"  C / Python: median {np.median(c) / np.median(python):.2f}x, "
          f"mean {c.mean() / python.mean():.2f}x")
    same = np.array_equal(results["python"][1], results["c"][1])
    print(f"  same candidates in both modes: {same}")


if __name__ == "__main__":
    main()
