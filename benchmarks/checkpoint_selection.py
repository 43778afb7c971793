"""Which checkpoint of a training run to keep: the lowest validation loss, or the last one.

Scores each run's ``best.safetensors`` and ``last.safetensors`` on fixed problems of the
*validation* stream (as ``recipe_ablation.py`` does: disjoint from training and test problems)
and prints per seed and the mean paired difference, last minus best, with its 95% t-interval.
Run it on runs trained with ``--train-set select_best_by=val_loss`` (the default keeps the last
checkpoint, so its best and last are the same weights):

    python benchmarks/checkpoint_selection.py --problem tabletop --generator constrained \\
        --runs 'runs/tabletop-constrained-seed{seed}' --seeds 0 1 2
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

FIGURES = (("v_mean", "V mean", 1.0, 2), ("v_q25", "V 25% q", 1.0, 2),
           ("feasible_permille", "feasible per mille", 1.0, 1),
           ("goal_satisfied", "goal holds %", 100.0, 1))


def score_run(job: dict[str, Any]) -> dict[str, Any]:
    """Both checkpoints of one run, DDPM-500 (the default sampler), one thread."""
    import torch
    from recipe_ablation import score

    from bench.registry import create_problem, plugin_class
    from generators.diffusion import checkpoint

    torch.set_num_threads(1)
    problem = create_problem(job["problem"])
    out: dict[str, Any] = {"seed": job["seed"]}
    for role in ("best", "last"):
        path = Path(job["run"]) / f"{role}.safetensors"
        generator = plugin_class("generator", job["generator"])()
        generator.use_checkpoint(path, problem)
        out[role] = score(problem, generator.model(problem), job["sampling"], job["problems"],
                          job["per_problem"])
        out[f"{role}_epoch"] = checkpoint.read_meta(path).epochs_done
        out["criterion"] = checkpoint.read_meta(path).training.get("select_best_by", "val_loss")
    return out


def markdown(results: list[dict[str, Any]]) -> str:
    head = "| seed | kept | epoch | " + " | ".join(label for _, label, _, _ in FIGURES) + " |"
    lines = [head, "|" + " --- |" * (3 + len(FIGURES))]
    for r in results:
        for role in ("best", "last"):
            cells = [f"{r[role][key] * scale:.{digits}f}" for key, _, scale, digits in FIGURES]
            name = "lowest validation loss" if role == "best" else "last"
            lines.append(f"| {r['seed']} | {name} | {r[f'{role}_epoch']} | "
                         + " | ".join(cells) + " |")
    from knn_orbit import paired  # mean of b - a over rows, 95% t-interval

    cells = []
    for key, _, scale, digits in FIGURES:
        best, last = (np.array([[r[role][key] * scale] for r in results])
                      for role in ("best", "last"))
        mean, low, high = paired(best, last) if len(results) > 1 else (
            float(last.mean() - best.mean()), float("nan"), float("nan"))
        cells.append(f"{mean:+.{digits}f} [{low:+.{digits}f}, {high:+.{digits}f}]")
    lines.append("| all | last minus best (95% t) | | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problem", required=True)
    parser.add_argument("--generator", required=True)
    parser.add_argument("--runs", required=True, help="run folder pattern with {seed}")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--problems", type=int, default=50, help="validation problems")
    parser.add_argument("--per-problem", type=int, default=10)
    parser.add_argument("--sampling", default="{}", help="JSON of sampling settings")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", help="write every result here")
    args = parser.parse_args()
    jobs = [{"problem": args.problem, "generator": args.generator, "seed": seed,
             "run": args.runs.format(seed=seed), "problems": args.problems,
             "per_problem": args.per_problem, "sampling": json.loads(args.sampling)}
            for seed in args.seeds]
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(score_run, jobs))
    for r in results:
        if r["criterion"] != "val_loss":
            print(f"note: seed {r['seed']} kept its checkpoint by {r['criterion']}, so best "
                  "and last may be the same weights", file=sys.stderr)
    print(f"{args.problem} {args.generator}: {args.problems} validation problems x "
          f"{args.per_problem}, sampling {args.sampling}")
    print(markdown(results))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
